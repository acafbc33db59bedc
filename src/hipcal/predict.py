"""Posterior and predicted accuracy of a calibration design (issue 4; SPEC §7.3, §7.4, §7.7).

Everything here is computed from one Jacobian per design (:func:`design_jacobian`):
the whitened, prior-scaled attitude Jacobian of the design's noise-free dataset
(:func:`hipcal.design.design_dataset`) at the nominal machine
(:func:`hipcal.identify.attitude_residuals`; columns times the prior std, sensor
columns times :attr:`hipcal.sensor.SensorLayout.scale`). The posterior, the rank and
condition number, and the leave-one-group-out prediction all read it.

Posterior
    In prior-scaled units the ``map`` posterior information is ``I + J^T J`` and
    its covariance ``Sigma = (I + J^T J)^-1`` (linearised at the nominal machine).
    With a sensor model (SPEC §7.7) the sensor parameters are nuisance
    parameters: unit prior where they have one, none for headings; the machine
    block of ``Sigma`` is their marginal.

Predicted accuracy
    After calibration by ``map`` the remaining model error is the posterior
    uncertainty, prior part included. At an evaluation pose the attitude the model
    predicts for given module displacements is wrong by ``G (eps - eps_hat)``,
    ``G = dtheta/deps = -(dL/dtheta)^-1 dL/deps``, with covariance
    ``G Sigma_eps G^T``. Compensated commands for platform 1 (IK of the
    identified model) put the true platform at the target plus, to first order,
    the same error. Reported per platform and Euler angle: the RMS over the
    evaluation poses (the root of the mean variance) and the 95th percentile of
    the absolute error (of the Gaussian mixture over the poses), separately for
    workspace poses (``random:500``) and the gait (``gait:100``).

    Limitation: the linearisation takes the measured poses at their targets, but
    they are where the *uncalibrated* machine goes (up to ~1 deg away). A design
    badly conditioned off its own poses feels that: for the paper's ``gait:10``
    the compensated accuracy along the gait comes out 1.3-2x worse in Monte Carlo
    (:func:`hipcal.plan.monte_carlo_accuracy`) than predicted; for well-spread
    (D-optimal) designs prediction and simulation agree within ~10 %.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.special import erf

from hipcal.data import Dataset
from hipcal.design import (
    Design,
    check_settings,
    design_dataset,
    design_from_dataset,
    design_from_poses,
    home_pose,
    sensor_part,
)
from hipcal.errors import InputError
from hipcal.identify import (
    DEFAULT_NOISE_DEG,
    attitude_residuals,
    attitude_sensitivity,
    group_sigma,
    identifiability_from_jacobian,
)
from hipcal.kinematics import ik_jacobians
from hipcal.latency import gait_velocities
from hipcal.machine import Machine
from hipcal.motion import gait_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.plan.pool import PAPER_LAW, Pool, candidate_pool
from hipcal.transforms import body_rates

__all__ = ["DEFAULT_EVALUATION", "EVALUATION_SEED", "DesignJacobian", "design_jacobian",
           "PoseSetAccuracy", "Prediction", "resolve_design", "predict_accuracy",
           "predicted_for_dataset", "evaluation_pools", "DynamicCost", "predict_dynamic"]

#: Evaluation pose sets of a prediction: the workspace box and the gait.
DEFAULT_EVALUATION: tuple[str, ...] = ("random:500", "gait:100")
#: Seed of the random evaluation poses (apart from the pool's default seed 0).
EVALUATION_SEED = 7919
#: Relative rank threshold on singular values (as :func:`hipcal.identify.identifiability`).
_RTOL = 1e-7
#: Groups per chunk of a design Jacobian with ideal sensors (bounded temporaries).
JACOBIAN_CHUNK = 10_000
#: Jacobian entries per block of groups in the leave-one-group-out prediction (memory).
_HELDOUT_BLOCK = 2_000_000


# ----------------------------------------------------------------------------------------
# the Jacobian of a design


@dataclass(frozen=True, eq=False)
class DesignJacobian:
    """Whitened, prior-scaled attitude Jacobian of a design's dataset (:func:`design_jacobian`).

    Attributes
    ----------
    rows : ndarray, shape (M, n_params)
        d(residual / sigma)/d(eps / sigma_prior) of every measured scalar, in the
        order of :func:`hipcal.identify.attitude_residuals`.
    sensor_rows : ndarray, shape (M, Q)
        The same with respect to the sensor parameters (times
        :attr:`hipcal.sensor.SensorLayout.scale`); Q = 0 for ideal sensors.
    index : ndarray of int, shape (M, 3)
        (group, platform, rotation-vector axis) of every row.
    blocks : ndarray, shape (K, 3P, n_params)
        The rows by group, platform-major (platform 1 alpha-, beta-, gamma-axis of the
        rotation vector, then platform 2); zero where a platform is not measured.
    sensor_blocks : ndarray, shape (K, 3P, Q)
    sensor_names : tuple of str
        The sensor parameters.
    sensor_prior : ndarray of bool, shape (Q,)
        True where the sensor parameter has a finite prior (unit std in scaled units),
        False for a flat prior (headings).
    noise : float
        Attitude std of one row where the dataset gives none, rad.
    """

    rows: np.ndarray
    sensor_rows: np.ndarray
    index: np.ndarray
    blocks: np.ndarray
    sensor_blocks: np.ndarray
    sensor_names: tuple[str, ...]
    sensor_prior: np.ndarray
    noise: float


def design_jacobian(machine: Machine, dataset: Dataset, noise: float, sensor: str
                    ) -> DesignJacobian:
    """The whitened, prior-scaled attitude Jacobian of ``dataset`` at the nominal machine.

    Parameters
    ----------
    machine : Machine
    dataset : Dataset
        A design's dataset (:func:`hipcal.design.design_dataset`).
    noise : float
        Attitude std of one row where the dataset gives none, rad.
    sensor : str
        Sensor model (SPEC §7.7).
    """
    names = parameter_names(machine.n_platforms)
    layout = sensor_part(sensor, dataset)
    zero = ErrorParameters.zeros(machine.n_platforms)
    K, P = dataset.n_groups, dataset.n_platforms
    q = layout.size
    if q or K <= JACOBIAN_CHUNK:
        res = attitude_residuals(machine, zero, dataset, noise=noise, sensor=layout)
        je, index = res.jac * prior_std(machine, names), res.rows
    else:       # ideal sensors, many groups: the same rows, a chunk of groups at a time
        parts = []
        for lo in range(0, K, JACOBIAN_CHUNK):
            part = dataset.subset(np.arange(lo, min(lo + JACOBIAN_CHUNK, K)))
            if part.measured.any():
                r = attitude_residuals(machine, zero, part, noise=noise)
                parts.append((r.jac * prior_std(machine, names), r.rows + [lo, 0, 0]))
        if not parts:
            raise InputError("the dataset has no measured attitude", file=dataset.source)
        index = np.concatenate([p[1] for p in parts])
        # attitude_residuals' order: platform-major, then group, then axis
        order = np.lexsort((index[:, 2], index[:, 0], index[:, 1]))
        je = np.concatenate([p[0] for p in parts])[order]
        index = index[order]
        parts.clear()
    js = res.jac_sensor * layout.scale if q else np.zeros((je.shape[0], 0))
    b = np.zeros((K, 3 * P, len(names)))
    bs = np.zeros((K, 3 * P, q))
    g, j, a = index.T
    b[g, 3 * j + a] = je
    if q:
        bs[g, 3 * j + a] = js
    return DesignJacobian(rows=je, sensor_rows=js, index=index, blocks=b, sensor_blocks=bs,
                          sensor_names=layout.names, sensor_prior=np.isfinite(layout.prior),
                          noise=float(noise))


def logdet(a: np.ndarray) -> np.ndarray:
    """log det of (a batch of) matrices, -inf where the determinant is not positive."""
    sign, val = np.linalg.slogdet(a)
    return np.where(sign > 0, val, -np.inf)


def sym_inv(a: np.ndarray) -> np.ndarray:
    """Inverse of (a batch of) symmetric matrices, symmetrised."""
    out = np.linalg.inv(a)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def _posterior(machine: Machine, jac: DesignJacobian) -> tuple[np.ndarray, float, int]:
    """Posterior covariance (mm, rad) of the machine parameters after map, log det, rows."""
    b, bs, sprior = jac.blocks, jac.sensor_blocks, jac.sensor_prior
    p = b.shape[2]
    j = np.concatenate([b, bs], axis=2).reshape(-1, p + bs.shape[2])
    info = j.T @ j + np.diag(np.concatenate([np.ones(p), sprior.astype(float)]))
    sig = sym_inv(info)
    log_det = float(logdet(info))
    if bs.shape[2]:
        log_det -= float(logdet(info[p:, p:]))
    sp = prior_std(machine, parameter_names(machine.n_platforms))
    return sig[:p, :p] * np.outer(sp, sp), log_det, int(jac.index.shape[0])


def _rank_condition(machine: Machine, jac: DesignJacobian) -> tuple[int, float]:
    """Rank and condition number as :func:`hipcal.identify.identifiability` reports them:
    with a sensor model, of the machine columns projected off the sensor columns."""
    names = parameter_names(machine.n_platforms)
    j_eps = jac.rows
    if jac.sensor_rows.shape[1]:
        u, sv, _ = np.linalg.svd(jac.sensor_rows, full_matrices=False)
        basis = u[:, sv > _RTOL * sv[0]]
        j_eps = j_eps - basis @ (basis.T @ j_eps)
    idn = identifiability_from_jacobian(j_eps, names, _RTOL)
    return idn.rank, idn.condition


# ----------------------------------------------------------------------------------------
# predicted accuracy


@dataclass(frozen=True, eq=False)
class PoseSetAccuracy:
    """Predicted (or Monte-Carlo) attitude error after calibration on one pose set, deg.

    Attributes
    ----------
    name : str
        ``workspace random:500``, ``gait gait:100``, a file name, ...
    attitudes : ndarray, shape (N, 3)
        The evaluation poses (platform-1 targets), rad.
    std_deg : ndarray, shape (N, P, 3) or None
        Per pose, the posterior std of each platform's model attitude (prediction
        only).
    rms_deg : ndarray, shape (P, 3)
        RMS over the poses of the error of each platform's model attitude at given
        module displacements (alpha, beta, gamma).
    p95_deg : ndarray, shape (P, 3)
        95th percentile of the absolute error.
    compensated_rms_deg, compensated_p95_deg : ndarray, shape (3,)
        Platform 1 under compensated commands (the identified model's IK): the
        target-attitude error of the true machine. In a prediction, to first
        order the platform-1 row of ``rms_deg`` / ``p95_deg``.
    n : int
        Evaluation poses (feasible ones of the set).
    """

    name: str
    attitudes: np.ndarray
    std_deg: np.ndarray | None
    rms_deg: np.ndarray
    p95_deg: np.ndarray
    compensated_rms_deg: np.ndarray
    compensated_p95_deg: np.ndarray
    n: int


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted accuracy of a calibration design (:func:`predict_accuracy`).

    Attributes
    ----------
    evaluations : tuple of PoseSetAccuracy
        One per evaluation pose set (default: workspace ``random:500``, gait ``gait:100``).
    covariance : ndarray, shape (n_params, n_params)
        Linearised posterior covariance of the machine parameters after ``map``
        (mm, rad): the remaining model error, prior part included.
    posterior_std : ndarray, shape (n_params,)
        Its diagonal's root (mm, rad).
    names : tuple of str
    home_std_deg : ndarray, shape (P, 3)
        Posterior std of each platform's absolute attitude at home, deg (the frame
        uncertainty, SPEC §7.7).
    log_det : float
        log det of the (marginal) posterior information, prior-scaled units.
    rank, condition : int, float
        Of the design, as :func:`hipcal.identify.identifiability` reports them
        (with the sensor model, after projecting out the sensor parameters).
    n_groups : int
        Groups (poses) of the design, reference rows included.
    n_measurements : int
        Scalar attitude measurements.
    noise_deg : float
    repeats : int
    sensor : str
    reference : str or None
    heldout : PoseSetAccuracy or None
        :func:`predicted_for_dataset` only: leave-one-group-out prediction of the
        held-out measurements (model error plus measurement noise), comparable to
        the held-out metrics of ``hipcal calibrate``.
    """

    evaluations: tuple[PoseSetAccuracy, ...]
    covariance: np.ndarray
    posterior_std: np.ndarray
    names: tuple[str, ...]
    home_std_deg: np.ndarray
    log_det: float
    rank: int
    condition: float
    n_groups: int
    n_measurements: int
    noise_deg: float
    repeats: int
    sensor: str
    reference: str | None
    heldout: PoseSetAccuracy | None = None

    def __getitem__(self, name: str) -> PoseSetAccuracy:
        """The evaluation whose name or pose-set spec is ``name``."""
        for e in self.evaluations:
            if name in (e.name, e.name.split(" ", 1)[-1]):
                return e
        raise KeyError(name)

    def summary_lines(self) -> list[str]:
        """Plain-text lines: per evaluation set, platform: RMS and p95 per axis."""
        lines = [f"rank {self.rank}, condition number {self.condition:.3g}, log det "
                 f"{self.log_det:.2f} ({self.n_measurements} scalar measurements, noise "
                 f"{self.noise_deg:g} deg x {self.repeats} repeat(s), sensor {self.sensor})"]
        for e in self.evaluations + ((self.heldout,) if self.heldout is not None else ()):
            for j in range(e.rms_deg.shape[0]):
                lines.append(f"{e.name} ({e.n} poses), platform {j + 1}: RMS "
                             + " / ".join(f"{x:.4f}" for x in e.rms_deg[j]) + ", p95 "
                             + " / ".join(f"{x:.4f}" for x in e.p95_deg[j]) + " deg")
        return lines


def _abs_quantile(std: np.ndarray, q: float = 0.95) -> np.ndarray:
    """q-quantile of |x| for x drawn from the mixture over axis 0 of N(0, std^2)."""
    s = np.maximum(np.asarray(std, dtype=float), 1e-300)
    lo = np.zeros(s.shape[1:])
    hi = 3.0 * s.max(axis=0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        frac = erf(mid[None] / (s * math.sqrt(2.0))).mean(axis=0)
        below = frac < q
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def _sensitivities(machine: Machine, platform_attitudes: np.ndarray) -> np.ndarray:
    """G = dtheta_j/deps of every platform at the nominal machine, (N, P, 3, n_params)."""
    out = np.zeros((platform_attitudes.shape[0], machine.n_platforms, 3,
                    len(parameter_names(machine.n_platforms))))
    for j in range(machine.n_platforms):
        _, dl_dth, dl_deps = ik_jacobians(machine, None, platform_attitudes[:, j],
                                          platform=j + 1)
        out[:, j] = attitude_sensitivity(dl_dth, dl_deps)
    return out


def _std_deg(g: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Posterior std of each platform's model attitude, (N, P, 3), deg: the root of the
    diagonal of ``G cov G^T`` for the sensitivities ``g`` (:func:`_sensitivities`)."""
    flat = g.reshape(-1, g.shape[-1])
    var = np.einsum("ip,ip->i", flat @ cov, flat).reshape(g.shape[:-1])
    return np.rad2deg(np.sqrt(np.clip(var, 0.0, None)))


@functools.lru_cache(maxsize=4)
def _evaluation_set(machine: Machine, specs: tuple[str, ...], seed: int, law: str
                    ) -> tuple[tuple[tuple[str, np.ndarray, np.ndarray], ...], np.ndarray | None]:
    """The evaluation poses of a prediction and their nominal sensitivities, and those of
    home (None when unreachable): they depend on the machine and the sets only, so one
    process computes them once (a memo of a pure function; arrays read-only)."""
    sets = []
    for name, pool in evaluation_pools(machine, specs, seed, law):
        att, g = pool.attitudes.copy(), _sensitivities(machine, pool.platform_attitudes)
        att.setflags(write=False)
        g.setflags(write=False)
        sets.append((name, att, g))
    _, home, ok = home_pose(machine)
    g_home = _sensitivities(machine, home) if ok else None
    if g_home is not None:
        g_home.setflags(write=False)
    return tuple(sets), g_home


def evaluation_pools(machine: Machine, evaluation: str | Sequence[str], seed: int,
                     law: str) -> list[tuple[str, Pool]]:
    """The feasible poses of each evaluation set, named ``workspace random:500`` etc."""
    specs = (evaluation,) if isinstance(evaluation, str) else tuple(evaluation)
    if not specs:
        raise InputError("no evaluation pose set given")
    out = []
    for spec in specs:
        kind = str(spec).split(":", 1)[0].strip().lower()
        label = {"random": "workspace", "gait": "gait"}.get(kind, "poses")
        out.append((f"{label} {spec}", candidate_pool(machine, spec, seed=seed, law=law)))
    return out


def _accuracy_from_std(name: str, attitudes: np.ndarray, std: np.ndarray) -> PoseSetAccuracy:
    rms = np.sqrt((std**2).mean(axis=0))
    p95 = _abs_quantile(std)
    return PoseSetAccuracy(name=name, attitudes=attitudes, std_deg=std, rms_deg=rms,
                           p95_deg=p95, compensated_rms_deg=rms[0].copy(),
                           compensated_p95_deg=p95[0].copy(), n=int(std.shape[0]))


def _prediction(machine: Machine, design: Design, ds: Dataset, jac: DesignJacobian, *,
                evaluation: str | Sequence[str], evaluation_seed: int, law: str) -> Prediction:
    """The prediction of ``design`` from its dataset ``ds`` and Jacobian ``jac``."""
    cov, log_det, m = _posterior(machine, jac)
    rank, condition = _rank_condition(machine, jac)
    specs = (evaluation,) if isinstance(evaluation, str) else tuple(evaluation)
    sets, g_home = _evaluation_set(machine, specs, evaluation_seed, law)
    evals = [_accuracy_from_std(name, att, _std_deg(g, cov)) for name, att, g in sets]
    home_std = _std_deg(g_home, cov)[0] if g_home is not None else \
        np.full((machine.n_platforms, 3), np.nan)
    return Prediction(
        evaluations=tuple(evals), covariance=cov,
        posterior_std=np.sqrt(np.clip(np.diag(cov), 0.0, None)),
        names=parameter_names(machine.n_platforms), home_std_deg=home_std, log_det=log_det,
        rank=rank, condition=condition, n_groups=ds.n_groups, n_measurements=m,
        noise_deg=float(design.noise_deg), repeats=int(design.repeats), sensor=design.sensor,
        reference=design.reference)


class Designed(Protocol):
    """Anything that carries a design (a :class:`hipcal.plan.Plan`)."""

    design: Design


def resolve_design(machine: Machine, poses_or_modules: Design | Designed | np.ndarray, *,
                   modules: bool = False, noise_deg: float | None = None,
                   repeats: int | None = None, sensor: str | None = None,
                   reference: str | None = None) -> Design:
    """The design to predict or simulate: settings given, else the design's, else defaults.

    Parameters
    ----------
    machine : Machine
    poses_or_modules : Design, Plan or array-like, shape (K, 3)
        A design, a plan (its :attr:`~hipcal.plan.Plan.design`), or target attitudes
        of platform 1 (rad), or with ``modules=True`` module displacements (mm).
    noise_deg, repeats, sensor, reference : optional
        Override the design's; default for poses 0.003 deg, 1, ``ideal``, none.

    Raises
    ------
    InputError
        Bad settings (checked first) or poses (:func:`hipcal.design.design_from_poses`).
    """
    base = poses_or_modules if isinstance(poses_or_modules, Design) else \
        getattr(poses_or_modules, "design", None)
    base = base if isinstance(base, Design) else None
    if base is not None and base.rows is not None:
        raise InputError("this design was read off a dataset: predict it with "
                         "predicted_for_dataset")
    noise_deg = noise_deg if noise_deg is not None else (
        base.noise_deg if base else DEFAULT_NOISE_DEG)
    repeats = repeats if repeats is not None else (base.repeats if base else 1)
    sensor = sensor if sensor is not None else (base.sensor if base else "ideal")
    if reference is None and base is not None:
        reference = base.reference
    noise_deg, repeats = check_settings(noise_deg, repeats, sensor, reference)
    if base is None:
        return design_from_poses(machine, poses_or_modules, modules=modules, noise_deg=noise_deg,
                                 repeats=repeats, sensor=sensor, reference=reference)
    return dataclasses.replace(base, noise_deg=noise_deg, repeats=repeats, sensor=sensor,
                               reference=reference)


def predict_accuracy(machine: Machine, poses_or_modules: Design | Designed | np.ndarray, *,
                     modules: bool = False, noise_deg: float | None = None,
                     repeats: int | None = None,
                     evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                     evaluation_seed: int = EVALUATION_SEED, sensor: str | None = None,
                     reference: str | None = None, law: str = PAPER_LAW) -> Prediction:
    """Predicted attitude error after a ``map`` calibration on a design, without any data.

    Linearised at the nominal machine: posterior covariance
    ``Sigma = (J^T J + I)^-1`` (prior-scaled units; marginal over the sensor
    parameters with a sensor model), error covariance ``G Sigma G^T`` at each
    evaluation pose with ``G = dtheta/deps`` (see the module docstring).

    Parameters
    ----------
    machine : Machine
    poses_or_modules : Design, Plan or array-like, shape (K, 3)
        The design: a :class:`hipcal.design.Design`, a :class:`hipcal.plan.Plan`, or
        target attitudes of platform 1 (rad), or with ``modules=True`` module
        displacements (mm). Both platforms are measured.
    modules : bool
        The array holds module displacements.
    noise_deg, repeats : optional
        Attitude std of one row (deg) and rows per group; default the plan's, else
        0.003 deg and 1.
    evaluation : str or sequence of str
        Evaluation pose sets (:func:`hipcal.motion.poses_from_spec`); infeasible poses
        are left out (:func:`hipcal.plan.candidate_pool`).
    evaluation_seed : int
        Seed of ``random:N`` evaluation sets.
    sensor : {"ideal", "imu", "imu+tilt"}, optional
        Sensor model of the calibration; default the plan's, else ideal.
    reference : {"home"}, optional
        One reference row per platform at home (a Plan's own reference rows count
        when this is None).
    law : str
        Gait law of ``gait:N`` sets.
    """
    design = resolve_design(machine, poses_or_modules, modules=modules, noise_deg=noise_deg,
                            repeats=repeats, sensor=sensor, reference=reference)
    ds = design_dataset(machine, design)
    jac = design_jacobian(machine, ds, design.noise, design.sensor)
    return _prediction(machine, design, ds, jac, evaluation=evaluation,
                       evaluation_seed=evaluation_seed, law=law)


def predicted_for_dataset(machine: Machine, dataset: Dataset, *,
                          noise_deg: float = DEFAULT_NOISE_DEG, sensor: str = "ideal",
                          evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                          evaluation_seed: int = EVALUATION_SEED, law: str = PAPER_LAW,
                          heldout: bool = True) -> Prediction:
    """Predicted accuracy after calibrating (``map``) on ``dataset``.

    Uses the dataset's module displacements, its measured-platform mask, its
    repeats (group counts), ``sigma_deg`` and reference rows, runs and times; its
    measured attitudes are not used (the Jacobian is taken at the nominal machine,
    at the attitudes nominal FK gives for the displacements:
    :func:`hipcal.design.design_from_dataset`). Put it next to the achieved held-out
    accuracy of ``hipcal calibrate``. One Jacobian serves the posterior, the rank
    and the held-out prediction.

    Parameters
    ----------
    machine : Machine
    dataset : Dataset
    noise_deg, sensor :
        Attitude std of one row where the dataset gives no ``sigma_deg`` (deg) and the
        sensor model the calibration uses, as :func:`hipcal.design.design_from_dataset`.
    evaluation, evaluation_seed, law :
        As :func:`predict_accuracy`.
    heldout : bool
        Also predict leave-one-group-out errors of the measured attitudes
        (:attr:`Prediction.heldout`; model error plus the noise of the held-out
        group), for datasets of at least 2 groups.

    Returns
    -------
    Prediction
        ``repeats`` is 1: the dataset's own counts are used.
    """
    design = design_from_dataset(machine, dataset, noise_deg=noise_deg, sensor=sensor)
    ds = design_dataset(machine, design)
    jac = design_jacobian(machine, ds, design.noise, sensor)
    pred = _prediction(machine, design, ds, jac, evaluation=evaluation,
                       evaluation_seed=evaluation_seed, law=law)
    if heldout and ds.n_groups >= 2:
        pred = dataclasses.replace(pred, heldout=_heldout(ds, jac))
    return pred


def _heldout(ds: Dataset, jac: DesignJacobian) -> PoseSetAccuracy:
    """Leave-one-group-out predictive error of the measured Euler angles, deg."""
    b, bs, sprior = jac.blocks, jac.sensor_blocks, jac.sensor_prior
    K, R, p = b.shape
    a = np.concatenate([b, bs], axis=2)                           # (K, R, n)
    info = np.einsum("kra,krb->ab", a, a) + np.diag(
        np.concatenate([np.ones(p), sprior.astype(float)]))
    sig = sym_inv(info)
    # Sigma without group k (Sherman-Morrison-Woodbury), only as the group's own rows see
    # it: with H_k = a_k Sigma a_k^T (R x R), a_k Sigma_-k a_k^T = H_k + H_k D_k^-1 H_k,
    # D_k = I - H_k. Never a (K, n, n) stack: O(K R n) memory, in blocks of groups.
    sigma = group_sigma(ds, jac.noise)                             # (K, P)
    var = np.full((K, ds.n_platforms, 3), np.nan)
    step = max(1, _HELDOUT_BLOCK // max(R * a.shape[2], 1))
    for lo in range(0, K, step):
        ak = a[lo:lo + step]
        h = ak @ sig @ np.swapaxes(ak, 1, 2)                       # (k, R, R)
        d = np.eye(R) - h + 1e-12 * np.eye(R)
        hk = h + h @ np.linalg.solve(d, h)
        for j in range(ds.n_platforms):
            sel = ds.measured[lo:lo + step, j]
            if not sel.any():
                continue
            # Predicted whitened residual covariance, back to rad by the group std, then
            # to Euler angles through the body-rate matrix (rows are body-frame rotations).
            s2 = sigma[lo:lo + step, j][sel] ** 2
            cov = hk[sel][:, 3 * j:3 * j + 3, 3 * j:3 * j + 3] * s2[:, None, None]
            idx = np.flatnonzero(sel) + lo
            wi = np.linalg.inv(body_rates(ds.attitudes[idx, j]))
            cov = wi @ cov @ np.swapaxes(wi, 1, 2)
            var[idx, j] = np.diagonal(cov, axis1=1, axis2=2) + s2[:, None]
    std = np.rad2deg(np.sqrt(var))
    rms = np.full((ds.n_platforms, 3), np.nan)
    p95 = np.full_like(rms, np.nan)
    for j in range(ds.n_platforms):
        # Leave-one-group-out never holds out reference rows (hipcal.validate).
        sel = ds.measured[:, j] & ~ds.reference
        if sel.any():
            rms[j] = np.sqrt((std[sel, j] ** 2).mean(axis=0))
            p95[j] = _abs_quantile(std[sel, j])
    return PoseSetAccuracy(name="leave-one-group-out", attitudes=ds.attitudes[:, 0], std_deg=std,
                           rms_deg=rms, p95_deg=p95, compensated_rms_deg=rms[0].copy(),
                           compensated_p95_deg=p95[0].copy(), n=int(K))


# ----------------------------------------------------------------------------------------
# measuring while the gait runs (SPEC §12)


@dataclass(frozen=True, eq=False)
class DynamicCost:
    """What measuring gait poses while the machine runs costs (SPEC §12).

    Attributes
    ----------
    static : Prediction
        The poses measured at rest (the machine stops at each; sensor ``imu``: the
        latency does not matter).
    dynamic : Prediction
        The same poses read on the run at ``frequency_hz`` with a latency per IMU
        estimated (``imu+latency``; its information comes from the gait velocities).
    latency_std_ms : ndarray, shape (P,)
        Predicted posterior std of each IMU's latency, ms.
    frequency_hz : float
    """

    static: Prediction
    dynamic: Prediction
    latency_std_ms: np.ndarray
    frequency_hz: float

    def summary_lines(self, evaluation: str = "gait:100") -> list[str]:
        """One line: compensated platform-1 RMS on ``evaluation``, dynamic vs static."""
        d, s = self.dynamic[evaluation], self.static[evaluation]
        lat = ", ".join(f"{x:.3f}" for x in self.latency_std_ms)
        return [f"measured on the run ({self.frequency_hz:g} Hz, latency per IMU estimated to "
                f"+/- {lat} ms): compensated platform 1 RMS over {d.name} "
                + " / ".join(f"{x:.4f}" for x in d.compensated_rms_deg)
                + " deg; stopped at each pose (--static, latency does not matter): "
                + " / ".join(f"{x:.4f}" for x in s.compensated_rms_deg) + " deg"]


def _gait_phases(targets: np.ndarray, law: str, frequency_hz: float) -> np.ndarray:
    """Times (K,) s at which the gait ``law`` passes through ``targets`` (K, 3) rad."""
    grid = np.arange(20000) / (20000 * frequency_hz)
    path = gait_attitudes(grid, law, frequency_hz)
    t = grid[np.argmin(((targets[:, None] - path[None]) ** 2).sum(axis=2), axis=1)]
    h = 1e-6 / frequency_hz
    for _ in range(4):           # Gauss-Newton on the phase
        d = (gait_attitudes(t + h, law, frequency_hz)
             - gait_attitudes(t - h, law, frequency_hz)) / (2 * h)
        t = t + np.sum(d * (targets - gait_attitudes(t, law, frequency_hz)), axis=1) / \
            np.sum(d * d, axis=1)
    if np.abs(gait_attitudes(t, law, frequency_hz) - targets).max() > 1e-7:
        raise InputError(f"the poses are not samples of the gait {law}: a dynamic run needs a "
                         "gait:N pool", option="pool")
    return t


def predict_dynamic(machine: Machine, poses_or_plan: Design | Designed | np.ndarray, *,
                    law: str = PAPER_LAW, frequency_hz: float = 1.0,
                    noise_deg: float | None = None, repeats: int | None = None,
                    reference: str | None = None,
                    evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                    evaluation_seed: int = EVALUATION_SEED) -> DynamicCost:
    """Predicted accuracy of gait poses measured on the run vs at rest (SPEC §12).

    The poses (a plan, a design or platform-1 attitudes on the gait ``law``) get the
    commanded module velocities of the gait at ``frequency_hz``; the calibration on the
    run estimates a latency per IMU (``imu+latency``), the one at rest does not
    (``imu``). Other arguments as :func:`predict_accuracy`.

    Raises
    ------
    InputError
        Poses that are not on the gait.
    """
    design = resolve_design(machine, poses_or_plan, noise_deg=noise_deg, repeats=repeats,
                            sensor="imu", reference=reference)
    ds = design_dataset(machine, design)
    v = np.zeros((ds.n_groups, 3))
    v[:design.groups] = gait_velocities(
        machine, _gait_phases(np.asarray(design.targets), law, frequency_hz), law, frequency_hz)
    ds_run = dataclasses.replace(ds, velocities_mm_s=v, has_velocities=True)
    kw = dict(evaluation=evaluation, evaluation_seed=evaluation_seed, law=law)
    static = _prediction(machine, design, ds, design_jacobian(machine, ds, design.noise, "imu"),
                         **kw)
    jac = design_jacobian(machine, ds_run, design.noise, "imu+latency")
    dynamic = _prediction(machine, dataclasses.replace(design, sensor="imu+latency"), ds_run,
                          jac, **kw)
    # The latency's posterior std: the full information, sensor parameters included.
    p = jac.blocks.shape[2]
    j = np.concatenate([jac.blocks, jac.sensor_blocks], axis=2).reshape(-1, p + len(
        jac.sensor_names))
    sig = sym_inv(j.T @ j + np.diag(np.concatenate([np.ones(p), jac.sensor_prior])))
    scale = sensor_part("imu+latency", ds_run).scale
    lat = [k for k, n in enumerate(jac.sensor_names) if n.startswith("latency")]
    std = np.array([1e3 * math.sqrt(sig[p + k, p + k]) * scale[k] for k in lat])
    return DynamicCost(static, dynamic, std, float(frequency_hz))
