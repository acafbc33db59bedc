"""Validation: before/after accuracy in-sample and held-out (SPEC §7.5).

Errors are model prediction minus measurement. Per platform and axis: the
absolute maximum and absolute mean of the Euler-angle errors (the paper's
Table V) and their RMS; plus the geodesic angle between the two rotations.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hipcal.data import Dataset
from hipcal.errors import InputError
from hipcal.estimators import Estimate, estimate, estimator
from hipcal.identify import DEFAULT_NOISE_DEG, attitude_residuals, residuals_match
from hipcal.kinematics import forward_kinematics
from hipcal.latency import euler_rates
from hipcal.machine import Machine
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import PlatformRows, SensorModel, sensor_layout
from hipcal.transforms import euler_from_matrices, rotation_log, rotations_from_euler, wrap_angle

log = logging.getLogger(__name__)

__all__ = ["AttitudeMetrics", "attitude_metrics", "predict_attitudes", "Validation", "validate",
           "leave_one_group_out", "LOO_MODES"]

#: Leave-one-group-out modes: ``linear`` (one Gauss-Newton step from the full-data
#: estimate per fold, a rank-k downdate of its normal matrix), ``exact`` (a full refit
#: per fold) and ``auto`` (linear where the method allows it, else exact).
LOO_MODES = ("auto", "linear", "exact")


@dataclass(frozen=True)
class AttitudeMetrics:
    """Attitude error statistics per platform, degrees.

    Attributes
    ----------
    abs_max, abs_mean, rms : ndarray, shape (P, 3)
        Over the measured groups, per platform and Euler angle (alpha, beta, gamma).
    geodesic_max, geodesic_mean, geodesic_rms : ndarray, shape (P,)
        Angle of R_measured^T R_predicted.
    n : ndarray of int, shape (P,)
        Groups that entered each platform's statistics.
    """

    abs_max: np.ndarray
    abs_mean: np.ndarray
    rms: np.ndarray
    geodesic_max: np.ndarray
    geodesic_mean: np.ndarray
    geodesic_rms: np.ndarray
    n: np.ndarray

    def as_dict(self) -> dict:
        """JSON-ready: per platform, per axis (deg)."""
        out = {}
        for j in range(self.n.size):
            out[f"platform{j + 1}"] = {
                "n": int(self.n[j]),
                **{f"{stat}_deg": dict(zip(("alpha", "beta", "gamma"),
                                           map(float, getattr(self, stat)[j]), strict=True))
                   for stat in ("abs_max", "abs_mean", "rms")},
                "geodesic_max_deg": float(self.geodesic_max[j]),
                "geodesic_mean_deg": float(self.geodesic_mean[j]),
                "geodesic_rms_deg": float(self.geodesic_rms[j]),
            }
        return out


def attitude_metrics(predicted: np.ndarray, measured: np.ndarray) -> AttitudeMetrics:
    """Error statistics of predicted vs measured attitudes, both (K, P, 3) rad, NaN = absent."""
    P = measured.shape[1]
    stats = {k: np.full((P, 3), np.nan) for k in ("abs_max", "abs_mean", "rms")}
    geo = {k: np.full(P, np.nan) for k in ("max", "mean", "rms")}
    n = np.zeros(P, dtype=int)
    for j in range(P):
        ok = np.isfinite(measured[:, j]).all(axis=1) & np.isfinite(predicted[:, j]).all(axis=1)
        n[j] = int(ok.sum())
        if not n[j]:
            continue
        d = np.rad2deg(wrap_angle(predicted[ok, j] - measured[ok, j]))
        stats["abs_max"][j] = np.abs(d).max(axis=0)
        stats["abs_mean"][j] = np.abs(d).mean(axis=0)
        stats["rms"][j] = np.sqrt((d**2).mean(axis=0))
        g = np.rad2deg(np.linalg.norm(rotation_log(measured[ok, j], predicted[ok, j]), axis=1))
        geo["max"][j], geo["mean"][j], geo["rms"][j] = g.max(), g.mean(), np.sqrt((g**2).mean())
    return AttitudeMetrics(stats["abs_max"], stats["abs_mean"], stats["rms"], geo["max"],
                           geo["mean"], geo["rms"], n)


def predict_attitudes(machine: Machine, errors: ErrorParameters | None, dataset: Dataset, *,
                      sensor: str | SensorModel = "ideal",
                      sensor_values: dict[str, float] | None = None,
                      on_failure: str = "raise") -> np.ndarray:
    """Predicted measurements of every measured (group, platform), (K, P, 3) rad.

    With ideal sensors these are the FK attitudes. With a sensor model (SPEC §7.7)
    they are what the IMUs would read (mount, heading, drift, tilt applied; reference
    rows stay absolute); a sensor parameter missing from ``sensor_values`` (a run
    seen only in held-out data) leaves the rows that use it NaN. A group the model
    cannot reach raises :class:`InputError`, or is left NaN with ``on_failure="nan"``.
    """
    K, P = dataset.n_groups, dataset.n_platforms
    out = np.full((K, P, 3), np.nan)
    layout = sensor_layout(sensor, dataset)
    values = np.array([(sensor_values or {}).get(n, np.nan) for n in layout.names])
    for j in range(P):
        sel = dataset.measured[:, j]
        if not sel.any():
            continue
        # check_sizes=False: an estimate (a fold's refit) may exceed the file bounds.
        fk = forward_kinematics(machine, errors, dataset.modules_mm[sel], platform=j + 1,
                                guess=None if layout.size else dataset.attitudes[sel, j],
                                check_sizes=False)
        if not fk.success and on_failure != "nan":
            k = int(np.flatnonzero(sel)[np.flatnonzero(fk.status != 0)[0]])
            raise InputError(f"group {dataset.group[k]}: the model cannot reach the measured "
                             f"module displacements (platform {j + 1})", file=dataset.source)
        att = fk.attitudes
        if layout.size:
            th = np.nan_to_num(att)
            rates = None
            if layout.model.needs_rates:       # a latency (SPEC §12)
                ok = fk.status == 0
                rates = np.zeros_like(th)
                rates[ok] = euler_rates(machine, errors, th[ok], fk.q[ok],
                                        dataset.velocities_mm_s[sel][ok], platform=j + 1)
            reading = layout.model.reading(
                layout, values, PlatformRows(j, np.flatnonzero(sel), th,
                                             rotations_from_euler(th).as_matrix(), rates),
                jacobian=False)
            # NaN parameters (missing from sensor_values) give NaN readings.
            ok = np.isfinite(reading.rotations).all(axis=(1, 2)) & np.isfinite(att).all(axis=1)
            att = np.full_like(att, np.nan)
            att[ok] = euler_from_matrices(reading.rotations[ok])
        out[sel, j] = att
    return out


def _linear_ok(full: Estimate) -> bool:
    """Whether ``full``'s folds have a linearised form: ``map`` (the MAP normal equations,
    with the sensor parameters of its sensor model) and ``paper`` (its damped
    Gauss-Newton step, ideal sensors)."""
    return full.method == "map" or (full.method == "paper" and not _sensor_size(full))


def _sensor_size(full: Estimate) -> int:
    return full.sensor.size if full.sensor is not None else 0


def _fold_jacobian(machine: Machine, dataset: Dataset, full: Estimate,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The estimation's scaled problem at ``full``: whitened residuals r (M,), Jacobian J
    (M, n) in the variables x (n,) of :class:`hipcal.estimators.ScaledProblem` (free
    machine errors / prior std, then the sensor parameters / their scale), the prior
    weight of each variable (1, or 0 for a flat sensor prior) and the rows (M, 3)."""
    sp = prior_std(machine, full.names)
    free = full.estimated
    q = _sensor_size(full)
    res = full.residuals        # evaluated at the estimate (FitSetup.result)
    if q:
        if res is None or res.jac is None or res.jac_sensor is None \
                or res.jac_sensor.shape != (res.r.size, q):
            res = attitude_residuals(machine, full.errors, dataset, noise=full.noise,
                                     sensor=full.sensor, sensor_values=full.sensor_values)
    elif res is None or res.jac is None or not residuals_match(res, dataset, full.noise):
        try:
            res = attitude_residuals(machine, full.errors, dataset, noise=full.noise)
        except InputError:      # FK from measurements far from the model (e.g. a heading)
            res = attitude_residuals(machine, full.errors, dataset, noise=full.noise,
                                     guess=np.zeros_like(dataset.attitudes))
    j = res.jac[:, free] * sp[free]
    x = full.errors.values[free] / sp[free]
    weight = np.ones(x.size)
    if q:
        scale = full.sensor.scale
        j = np.hstack([j, res.jac_sensor * scale])
        x = np.concatenate([x, full.sensor_values / scale])
        weight = np.concatenate([weight, np.isfinite(full.sensor.prior).astype(float)])
    return res.r, j, x, weight, res.rows


#: Smallest eigenvalue of I - J_k N^-1 J_k^T below which fold k has lost a flat-prior
#: sensor parameter its group's rows use (1e-8: measured 2e-10..1e-9 for a run's heading
#: and drift left with one time; >= 0.04 for every determined fold).
_FOLD_LOSS = 1e-8


def _lost_parameters(jk: np.ndarray, inner: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """The flat-prior parameters (columns of ``flat``) that group k's rows ``jk`` use, if
    the fold without them does not determine them, else none.

    ``inner`` = I - J_k N^-1 J_k^T: its eigenvalues are in (0, 1], the share of N left
    without group k in each direction of its rows; ~0 where the fold loses a flat
    parameter, or a combination of them, that the group's rows use.
    """
    touched = flat[np.any(jk[:, flat] != 0.0, axis=0)] if flat.size else flat
    if touched.size and np.linalg.eigvalsh(inner)[0] < _FOLD_LOSS:
        return touched
    return touched[:0]


@dataclass(frozen=True)
class _Folds:
    """The estimation's problem linearised at the full estimate, as every fold shares it
    (:func:`_folds`): whitened residuals r, Jacobian j, variables x (:func:`_fold_jacobian`),
    the diagonal ``prior`` D of the normal matrix, nm = J^T J, a = (nm + D)^-1, the
    ``flat`` columns a fold can lose, and each group's rows by one stable sort (``order``,
    ``bounds``: O(M log M) once, not a mask over all M rows per fold)."""

    r: np.ndarray
    j: np.ndarray
    x: np.ndarray
    prior: np.ndarray
    nm: np.ndarray
    a: np.ndarray
    flat: np.ndarray
    order: np.ndarray
    bounds: np.ndarray

    def fold(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                    np.ndarray]:
        """Group k's rows, their Jacobian J_k, w = J_k a, inner = I - w J_k^T and the
        flat parameters the fold without them loses (:func:`_lost_parameters`)."""
        rows = self.order[self.bounds[k]:self.bounds[k + 1]]
        jk = self.j[rows]
        w = jk @ self.a                                                # (m_k, n)
        inner = np.eye(jk.shape[0]) - w @ jk.T
        return rows, jk, w, inner, _lost_parameters(jk, inner, self.flat)


def _folds(machine: Machine, dataset: Dataset, full: Estimate,
           damp: float | None = None) -> _Folds:
    """:class:`_Folds` of ``full``: D = the MAP prior weights (``damp`` None; the flat
    sensor parameters are the columns a fold can lose), or ``damp`` I (the paper's
    damping). Raises :class:`InputError` where nm + D is singular."""
    r, j, x, weight, rows_of = _fold_jacobian(machine, dataset, full)
    nf = int(full.estimated.sum())
    if damp is None:
        prior, flat = weight, nf + np.flatnonzero(weight[nf:] == 0.0)
    else:
        prior, flat = damp * np.ones(x.size), np.zeros(0, int)
    nm = j.T @ j
    try:
        a = np.linalg.inv(nm + np.diag(prior))
    except np.linalg.LinAlgError:
        raise InputError("the estimate's normal matrix is singular: the data do not "
                         "determine every parameter of the linearised folds",
                         option="loo") from None
    order = np.argsort(rows_of[:, 0], kind="stable")
    bounds = np.searchsorted(rows_of[order, 0], np.arange(dataset.n_groups + 1))
    return _Folds(r, j, x, prior, nm, a, flat, order, bounds)


def _lost_folds(machine: Machine, dataset: Dataset, full: Estimate,
                held: np.ndarray) -> set[int]:
    """The held-out groups whose fold loses a flat-prior sensor parameter their rows use
    (:func:`_lost_parameters`, at the full estimate): an exact refit there returns an
    arbitrary split of it (seen: -155 deg of yaw), so those groups are not predicted."""
    if not _sensor_size(full):
        return set()
    try:
        folds = _folds(machine, dataset, full)
    except InputError:
        return set()
    if not folds.flat.size:
        return set()
    return {int(k) for k in held if folds.fold(k)[4].size}


def _linear_folds(machine: Machine, dataset: Dataset, full: Estimate, held: np.ndarray,
                  options: dict) -> np.ndarray:
    """Linearised leave-one-group-out (:func:`leave_one_group_out`, ``loo="linear"``).

    At the full-data estimate x (prior-scaled, :func:`_fold_jacobian`), with whitened
    residuals r, data Jacobian J and normal matrix N = J^T J + D (D = the prior weights
    for MAP, 1 on the machine errors and on the sensor parameters with a prior; lambda
    I for the paper's damping), fold k drops the rows J_k, r_k of group k and takes one
    Gauss-Newton step dx = -(N - J_k^T J_k)^-1 (g - J_k^T r_k), g = J^T r + D (x - mu)
    for MAP: by the Woodbury identity one (3 P_k x 3 P_k) solve per fold on N^-1. The
    group is then predicted by FK of the fold model x + dx (and the fold's sensor
    parameters). For MAP the step is the exact minimiser of the fold's quadratic
    model; the neglected curvature is second order in dx (one group's pull on 123
    parameters). Where the fold does not determine the flat-prior sensor parameters
    group k's rows use (a run measured in that group alone: its heading; or jointly,
    a run's heading and drift from a single other time), they do not exist in that
    fold, and the rows that use them are predicted NaN, not an arbitrary split.
    """
    K, P = dataset.n_groups, dataset.n_platforms
    out = np.full((K, P, 3), np.nan)
    names = full.names
    sp = prior_std(machine, names)
    free = full.estimated
    nf = int(free.sum())
    paper = full.method != "map"
    folds = _folds(machine, dataset, full,
                   float(options.get("paper_lambda", 1.0)) if paper else None)
    r, j, x, nm, a, prior = folds.r, folds.j, folds.x, folds.nm, folds.a, folds.prior
    n = j.shape[1]
    if paper:
        g = j.T @ r
        steps = int(options.get("paper_iterations", 7))
    else:
        # MAP: the prior pulls towards its mean (0, or the --prior-model errors)
        mean = options.get("prior_mean")
        mu = np.zeros(n)
        if mean is not None:
            mu[:nf] = np.asarray(mean.values, dtype=float)[free] / sp[free]
        g = j.T @ r + prior * (x - mu)
    base = full.errors.values.copy()
    q = _sensor_size(full)

    def damped_path(jk: np.ndarray, rk: np.ndarray, w: np.ndarray, inner: np.ndarray,
                    ) -> np.ndarray:
        # The paper's steps from 0 on the residuals linearised at x, without rows k.
        xi = np.zeros(n)
        for _ in range(steps):
            d = xi - x
            b = g + nm @ d - jk.T @ (rk + jk @ d)
            xi = xi - (a @ b + w.T @ np.linalg.solve(inner, w @ b))
        return xi

    if paper:       # the same linearised path on all data: its error cancels
        e0 = np.zeros((0, n))
        x_lin = damped_path(e0, np.zeros(0), e0, np.eye(0))
    for k in held:
        rows, jk, w, inner, touched = folds.fold(k)
        if not rows.size:
            continue
        rk = r[rows]
        b = g - jk.T @ rk
        try:
            if touched.size:
                # a dense solve without them: the rows that use them get NaN
                dx = np.full(n, np.nan)
                keep = np.setdiff1d(np.arange(n), touched)
                nk = (nm - jk.T @ jk + np.diag(prior))[np.ix_(keep, keep)]
                dx[keep] = -np.linalg.solve(nk, b[keep])
            elif paper:
                dx = damped_path(jk, rk, w, inner) - x_lin
            else:
                dx = -(a @ b + w.T @ np.linalg.solve(inner, w @ b))
        except np.linalg.LinAlgError:      # the fold determines nothing without k
            continue
        xk = x + dx
        eps = base.copy()
        eps[free] = xk[:nf] * sp[free]
        sensor = None
        if q:
            sensor = dict(zip(full.sensor.names, map(float, xk[nf:] * full.sensor.scale),
                              strict=True))
        out[k] = predict_attitudes(machine, ErrorParameters(names, eps), dataset.subset([k]),
                                   sensor=full.sensor_model, sensor_values=sensor,
                                   on_failure="nan")[0]
    return out


def leave_one_group_out(machine: Machine, dataset: Dataset, full: Estimate, *,
                        noise_deg: float = DEFAULT_NOISE_DEG,
                        progress: Callable[[int, int], None] | None = None,
                        loo: str = "exact", **options: object) -> np.ndarray:
    """Held-out predictions by leave-one-group-out cross-validation, (K, P, 3) rad.

    With ``loo="exact"`` each group is predicted by a model estimated on all other
    groups by the same method (:meth:`hipcal.estimators.Method.refit`: started from
    the full-data estimate unless the method restarts); a refit that fails or does
    not converge leaves its group NaN. With ``loo="linear"`` (``map`` with any sensor
    model, ``paper`` with ideal sensors) each fold is one Gauss-Newton step from the full-data
    estimate on the downdated normal matrix (one small solve per fold instead of a
    refit: O(K) instead of O(K^2)); ``auto`` is linear where available, else exact.
    Reference rows are never held out (they stay NaN here): they fix the absolute
    frame in every fold.
    """
    if loo not in LOO_MODES:
        raise InputError(f"must be one of {', '.join(LOO_MODES)}, got {loo!r}", option="loo")
    K = dataset.n_groups
    out = np.full((K, dataset.n_platforms, 3), np.nan)
    # Reference rows fix the absolute frame (SPEC §7.7): a fold without its platform's only
    # reference would measure the frame uncertainty, not the model, so they stay in every
    # fold and are not held out themselves.
    held = np.flatnonzero(~dataset.reference)
    if loo == "linear" and not _linear_ok(full):
        raise InputError(f"linearised leave-one-group-out needs the map method, or paper with "
                         f"ideal sensors (got {full.method}, {full.sensor_kind})", option="loo")
    if loo != "exact" and _linear_ok(full):
        try:
            out = _linear_folds(machine, dataset, full, held, options)
        except InputError as exc:   # the full estimate cannot be evaluated: refit instead
            if loo == "linear":
                raise
            log.info("leave-one-group-out: linearised folds impossible (%s); exact refits",
                     exc.reason)
        else:
            if progress is not None:
                progress(held.size, held.size)
            return out
    method = estimator(full.method)
    lost = _lost_folds(machine, dataset, full, held) if full.method == "map" else set()
    for n_done, k in enumerate(held):
        if k in lost:
            log.info("leave-one-group-out: without group %s its sensor parameters are not "
                     "determined; it is not predicted", dataset.group[k])
            if progress is not None:
                progress(n_done + 1, held.size)
            continue
        keep = np.ones(K, dtype=bool)
        keep[k] = False
        train = dataset.subset(keep)
        # Predictions need ~1e-6 deg, not the full fit's tolerance; no covariance needed.
        try:
            est = method.refit(machine, train, full, noise_deg=noise_deg, tol=1e-8,
                               covariance=False, **options)
        except InputError as exc:
            # The refit itself failed (e.g. `base` on too few groups): that group has no
            # held-out prediction; the calibration notes count such groups.
            log.info("leave-one-group-out: refit without group %s failed: %s",
                     dataset.group[k], exc)
            continue
        if not est.success:
            log.info("leave-one-group-out: refit without group %s: %s", dataset.group[k],
                     est.message)
            continue
        # A refit that cannot reach the held-out group leaves it NaN: the metrics count
        # only predicted groups (AttitudeMetrics.n) and the report says how many.
        out[k] = predict_attitudes(machine, est.errors, dataset.subset([k]),
                                   sensor=full.sensor_model, sensor_values=est.sensor_dict(),
                                   on_failure="nan")[0]
        if progress is not None:
            progress(n_done + 1, held.size)
    return out


@dataclass(frozen=True)
class Validation:
    """Before/after metrics in-sample and held-out (SPEC §7.5).

    Attributes
    ----------
    in_before, in_after : AttitudeMetrics
        On the calibration groups: nominal model, identified model.
    out_before, out_after : AttitudeMetrics
        On held-out groups.
    heldout : str
        "validation set <file>" or "leave-one-group-out".
    predicted_nominal, predicted_in : ndarray, shape (K, P, 3)
        FK predictions on the calibration groups (nominal, identified), rad.
    predicted_out_nominal, predicted_out : ndarray, shape (Kv, P, 3)
        Held-out predictions (nominal, identified), rad.
    heldout_measured : ndarray, shape (Kv, P, 3)
        The held-out measurements, rad.
    """

    in_before: AttitudeMetrics
    in_after: AttitudeMetrics
    out_before: AttitudeMetrics
    out_after: AttitudeMetrics
    heldout: str
    predicted_nominal: np.ndarray
    predicted_in: np.ndarray
    predicted_out_nominal: np.ndarray
    predicted_out: np.ndarray
    heldout_measured: np.ndarray

    def as_dict(self) -> dict:
        return {"heldout": self.heldout,
                "in_sample": {"before": self.in_before.as_dict(),
                              "after": self.in_after.as_dict()},
                "held_out": {"before": self.out_before.as_dict(),
                             "after": self.out_after.as_dict()}}


def validate(machine: Machine, dataset: Dataset, est: Estimate, *,
             validation: Dataset | None = None, noise_deg: float = DEFAULT_NOISE_DEG,
             progress: Callable[[int, int], None] | None = None, loo: str = "auto",
             **options: object) -> Validation:
    """Before/after accuracy of ``est`` on its data and on held-out data (SPEC §7.5).

    With a sensor model the comparison is in measurement space: predicted IMU
    readings against measured ones. "Before" is then the nominal machine with the
    sensor parameters fitted to it (on all calibration data), so that a heading
    offset is not counted as machine error. Groups a model cannot reach are left NaN
    (the metrics count only predicted groups; see ``AttitudeMetrics.n``). ``loo`` is the
    leave-one-group-out mode (:data:`LOO_MODES`, see :func:`leave_one_group_out`).
    """
    kind = est.sensor_model
    nominal_sensor: dict[str, float] = {}
    if est.sensor is not None and est.sensor.size:
        # The sensor parameters of the nominal machine, by the method that estimated them.
        fit = estimate(machine, dataset, est.method, noise_deg=noise_deg,
                       ident=est.identifiability, sensor=kind, fix_machine=True,
                       covariance=False)
        if not fit.success:
            log.info("validation: sensor fit of the nominal machine: %s", fit.message)
        nominal_sensor = fit.sensor_dict()
    nominal = predict_attitudes(machine, None, dataset, sensor=kind,
                                sensor_values=nominal_sensor, on_failure="nan")
    after = predict_attitudes(machine, est.errors, dataset, sensor=kind,
                              sensor_values=est.sensor_dict(), on_failure="nan")
    if validation is not None:
        heldout = f"validation set {validation.source}"
        out_meas = validation.attitudes
        out_nom = predict_attitudes(machine, None, validation, sensor=kind,
                                    sensor_values=nominal_sensor, on_failure="nan")
        out_after = predict_attitudes(machine, est.errors, validation, sensor=kind,
                                      sensor_values=est.sensor_dict(), on_failure="nan")
    else:
        heldout = "leave-one-group-out"
        out_meas = dataset.attitudes
        out_nom = nominal
        out_after = leave_one_group_out(machine, dataset, est, noise_deg=noise_deg,
                                        progress=progress, loo=loo, **options)
    return Validation(
        attitude_metrics(nominal, dataset.attitudes), attitude_metrics(after, dataset.attitudes),
        attitude_metrics(out_nom, out_meas), attitude_metrics(out_after, out_meas), heldout,
        nominal, after, out_nom, out_after, out_meas)


