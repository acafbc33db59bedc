"""Prior scales from the data: type-II maximum likelihood (the evidence), issue 11.

The map estimate (SPEC §7.4) pulls every parameter towards 0 with a prior std of
0.5 mm / 0.2 deg unless the machine file says otherwise. When the machine's real
errors are larger, the estimates sit far out in the prior and their error bars
are too small. Here the prior scales are chosen by maximising the marginal
likelihood of the data (MacKay's evidence), one scale per class of parameters
(lengths, angles, or any grouping), with the model linearised at the current
estimate:

    y = J eps + n,  n ~ N(0, I) (whitened),  eps ~ N(0, diag(s_g^2 sigma_i^2))
    log p(y | s) = -1/2 y^T C^-1 y - 1/2 log det C + const,  C = I + J Sigma_p J^T

evaluated in parameter space (Woodbury, only J^T J and J^T y are needed), so the
cost does not grow with the number of measurements. Nuisance parameters with a
flat prior (IMU headings) are profiled out first by projecting the data on the
complement of their columns. The maximum is global over a box of scales (a grid,
then Newton steps with the exact derivatives), so that a flat evidence does not
leave the result to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import lapack

if TYPE_CHECKING:
    from hipcal.data import Dataset
    from hipcal.estimators import Estimate
    from hipcal.machine import Machine
    from hipcal.sensor import SensorModel

__all__ = ["PriorScales", "PriorFit", "log_evidence", "log_evidence_derivatives",
           "fit_prior_scales", "fit_priors", "PRIOR_CHOICES", "PRIOR_CLASSES"]

#: What ``calibrate(priors=...)`` accepts: the machine's priors, or scales fitted to the data.
PRIOR_CHOICES = ("machine", "fit")
#: Parameter groupings of :func:`fit_priors`: one scale for lengths and one for angles.
PRIOR_CLASSES = ("kind",)

#: Scales searched, relative to the nominal prior (log-uniform box).
SCALE_BOUNDS = (1e-2, 1e3)
#: Most evidence evaluations of the global grid search, and most grid points per axis
#: (21 over the box: quarter decades, for one or two classes; 11 for three).
GRID_BUDGET = 1500
GRID_MAX_PER_AXIS = 21
#: Local refinements, from the best grid maxima.
N_STARTS = 4
#: Relative difference of two log evidences below which they count as equal (rounding).
_TIE = 1e-9
#: Newton refinement: most steps, longest step and the step of convergence (log scale),
#: gradient zero to rounding (relative to 1 + |log evidence|).
_MAX_ITER = 100
_MAX_STEP = 1.0
_XTOL = 1e-6
_GTOL = 1e-14


@dataclass(frozen=True)
class PriorScales:
    """Result of :func:`fit_prior_scales`.

    Attributes
    ----------
    classes : tuple of str
        Name of each class (e.g. ``("length", "angle")``).
    scale : ndarray, shape (G,)
        Factor on the nominal prior std of each class: the fitted prior std is
        ``scale[g] * sigma_i`` for a parameter i of class g.
    scale_std : ndarray, shape (G,)
        Approximate std of each scale (from the curvature of the log evidence in
        log scale, delta method).
    log_evidence : float
        At the fitted scales.
    log_evidence_nominal : float
        At scale 1 (the nominal priors): the difference says how strongly the data
        prefer the fitted scales (a difference above ~3 is strong evidence).
    success : bool
    message : str
    at_bound : ndarray of bool, shape (G,)
        A scale at the edge of the search box: the data say little about that class
        (or push it beyond the box).
    """

    classes: tuple[str, ...]
    scale: np.ndarray
    scale_std: np.ndarray
    log_evidence: float
    log_evidence_nominal: float
    success: bool
    message: str
    at_bound: np.ndarray


def _profile_flat(jac: np.ndarray, y: np.ndarray, flat: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Project out the columns with a flat prior: (J restricted, y) on their complement."""
    if not flat.any():
        return jac, y
    q, _ = np.linalg.qr(jac[:, flat])
    return jac[:, ~flat] - q @ (q.T @ jac[:, ~flat]), y - q @ (q.T @ y)


def _factor(ata: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Lower Cholesky factor of I + S A S (S = diag(s)); LinAlgError if not positive."""
    b = (s[:, None] * ata) * s[None, :]
    b.flat[:: s.size + 1] += 1.0
    chol, info = lapack.dpotrf(b, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"I + S A S is not positive definite (dpotrf info {info})")
    return chol


def log_evidence(ata: np.ndarray, aty: np.ndarray, yty: float, prior_std: np.ndarray) -> float:
    """log p(y | prior) of the linear Gaussian model, up to a constant.

    Parameters
    ----------
    ata : ndarray, shape (P, P)
        J^T J of the whitened Jacobian.
    aty : ndarray, shape (P,)
        J^T y.
    yty : float
        y^T y.
    prior_std : ndarray, shape (P,)
        Prior std of every parameter (> 0).
    """
    s = np.asarray(prior_std, dtype=float)
    chol = _factor(np.asarray(ata, dtype=float), s)
    # y^T C^-1 y = y^T y - u^T (I + S A S)^-1 u with u = S J^T y: |L^-1 u|^2 for B = L L^T
    w = lapack.dtrtrs(chol, s * aty, lower=1)[0]
    return -0.5 * float(yty - w @ w) - float(np.sum(np.log(np.diag(chol))))


def log_evidence_derivatives(ata: np.ndarray, aty: np.ndarray, yty: float,
                             prior_std: np.ndarray, classes: Sequence[int] | np.ndarray,
                             n_classes: int) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`log_evidence` and its exact gradient and Hessian in the log scales.

    The prior std of parameter i is ``prior_std[i] * exp(x[classes[i]])``; the
    derivatives are taken with respect to x (one log scale per class) at x = 0,
    i.e. at ``prior_std`` as given. With B = I + S A S, H = B^-1 and z = H S J^T y
    (z_i = posterior mean / prior std), MacKay's evidence gradient becomes

        dL/dx_g = sum_{i in g} (z_i^2 + H_ii - 1)
        d2L/dx_g dx_h = sum_{i in g, j in h} (4 z_i H_ij z_j + 2 H_ij^2)
                        - 2 delta_gh sum_{i in g} (z_i^2 + H_ii)

    (from dz/dx_h = (2 H - I) E_h z and dH/dx_h = 2 H E_h H - H E_h - E_h H,
    E_h the indicator of class h).

    Parameters
    ----------
    ata, aty, yty, prior_std :
        As in :func:`log_evidence`.
    classes : ndarray of int, shape (P,)
        Class index of each parameter (0..n_classes-1).
    n_classes : int

    Returns
    -------
    value : float
        :func:`log_evidence` at ``prior_std``.
    gradient : ndarray, shape (n_classes,)
    hessian : ndarray, shape (n_classes, n_classes)
    """
    s = np.asarray(prior_std, dtype=float)
    chol = _factor(np.asarray(ata, dtype=float), s)
    u = s * aty
    z = lapack.dpotrs(chol, u, lower=1)[0]
    value = -0.5 * float(yty - u @ z) - float(np.sum(np.log(np.diag(chol))))
    h = lapack.dpotri(chol, lower=1)[0]                  # lower triangle of B^-1
    h = np.tril(h) + np.tril(h, -1).T
    onehot = (np.asarray(classes)[None, :] == np.arange(n_classes)[:, None]).astype(float)
    diag_terms = z * z + np.diag(h)
    gradient = onehot @ (diag_terms - 1.0)
    pair = 4.0 * (z[:, None] * h * z[None, :]) + 2.0 * h * h
    hessian = onehot @ pair @ onehot.T - 2.0 * np.diag(onehot @ diag_terms)
    return value, gradient, hessian


def _grid_starts(value: Callable[[np.ndarray], float], n_free: int, lo: float, hi: float,
                 n_starts: int) -> tuple[list[np.ndarray], int]:
    """Best local maxima of the log evidence on a grid of the log-scale box.

    Returns up to ``n_starts`` grid points (log scales of the searched classes), the
    best first, and the number of evaluations. Every axis holds 0 (the nominal
    prior: the grid point nearest it is moved there); among grid values within
    rounding of the best, the point nearest 0 comes first, so a direction the data
    do not see stays at the nominal prior.
    """
    n = max(3, min(GRID_MAX_PER_AXIS, int(GRID_BUDGET ** (1.0 / n_free))))
    axis = np.linspace(lo, hi, n)
    axis[np.argmin(np.abs(axis))] = 0.0         # the nominal prior exactly (rounding or snap)
    points = np.stack(np.meshgrid(*[axis] * n_free, indexing="ij"), axis=-1)
    values = np.full(points.shape[:-1], -np.inf)
    for idx in np.ndindex(values.shape):
        try:
            values[idx] = value(points[idx])
        except np.linalg.LinAlgError:       # I + S A S singular in rounding at the box edge
            pass
    # Imported here: ~0.05-0.5 s, and only --priors fit needs it (issue 13).
    from scipy import ndimage

    peak = values == ndimage.maximum_filter(values, size=3, mode="nearest")
    cand = points[peak]
    vals = values[peak]
    tol = _TIE * (1.0 + np.abs(vals.max()))
    # best value first; values within tol of each other count as equal, nearest 0 first
    rank = np.lexsort((np.sum(cand * cand, axis=1), -np.ceil((vals - vals.max()) / tol)))
    return [cand[k] for k in rank[:n_starts]], values.size


def _ascend(derivs: Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]],
            x0: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, float, bool, str]:
    """Maximise a smooth function in the box [lo, hi]^n by projected Newton steps.

    Newton on the coordinates not held at a bound, the Hessian shifted to negative
    definite where it is not (Levenberg), steps at most ``_MAX_STEP`` long and
    halved until the value rises (or stays level to rounding). Exact derivatives
    make the stopping point the stationary point itself, not where a quasi-Newton
    path through a flat function happened to lose progress.

    Returns the point, its value, whether the projected gradient vanished, and a
    message.
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    v, grad, hess = derivs(x)
    for it in range(_MAX_ITER):
        # held: at a bound with the gradient pointing out of the box
        free = ~(((x <= lo) & (grad < 0)) | ((x >= hi) & (grad > 0)))
        if not free.any() or np.max(np.abs(grad[free])) <= _GTOL * (1.0 + abs(v)):
            return x, v, True, f"projected gradient zero to rounding after {it} Newton steps"
        h = -hess[np.ix_(free, free)]
        lowest = float(np.linalg.eigvalsh(h)[0])
        # not concave: shift the curvature to positive and by |g| / _MAX_STEP, so that
        # the step is at most ~_MAX_STEP long and leans to the gradient
        shift = 0.0 if lowest > 0.0 else (
            1e-9 - lowest + float(np.linalg.norm(grad[free])) / _MAX_STEP)
        step = np.zeros_like(x)
        step[free] = np.linalg.solve(h + shift * np.eye(h.shape[0]), grad[free])
        newton = shift == 0.0 and float(np.max(np.abs(step))) <= _XTOL
        norm = float(np.linalg.norm(step))
        if norm > _MAX_STEP:
            step *= _MAX_STEP / norm
        for _ in range(60):
            trial = np.clip(x + step, lo, hi)
            v_new, grad_new, hess_new = derivs(trial)
            if v_new >= v - _TIE * (1.0 + abs(v)):        # a rise, or level to rounding
                break
            step *= 0.5
        else:
            return x, v, False, f"no ascent along the Newton step after {it} steps"
        x, v, grad, hess = trial, v_new, grad_new, hess_new
        if newton:      # quadratic convergence: this last step was below _XTOL
            return x, v, True, f"Newton step below {_XTOL:g} after {it + 1} steps"
    return x, v, False, f"no convergence in {_MAX_ITER} Newton steps"


def fit_prior_scales(jac: np.ndarray, y: np.ndarray, prior_std: np.ndarray,
                     classes: Sequence[int] | np.ndarray, class_names: Sequence[str], *,
                     flat: np.ndarray | None = None) -> PriorScales:
    """Prior scale per class maximising the evidence of linearised data.

    The maximum is global over the box ``SCALE_BOUNDS`` (log-uniform): a grid of
    at most ``GRID_BUDGET`` evidence evaluations (quarter decades for two classes)
    finds the best basins, and projected Newton steps with the exact gradient and
    Hessian (:func:`log_evidence_derivatives`) refine the best few of their grid
    maxima to a stationary point. So the result depends on the data, not on the path of a
    local search through a flat evidence (rounding-level changes of the data move
    it by rounding-level amounts), and of two separated maxima the higher is
    returned. The std of each scale is from the exact Hessian in log scale there.

    Parameters
    ----------
    jac : ndarray, shape (M, P)
        Whitened Jacobian d(residual)/d(parameter) at the linearisation point.
    y : ndarray, shape (M,)
        Linearised whitened data: ``jac @ eps_hat - r(eps_hat)`` for residuals r at
        the estimate eps_hat (so that r(eps) ~ jac @ eps - y).
    prior_std : ndarray, shape (P,)
        Nominal prior std of each parameter (mm, rad); ignored where ``flat``.
    classes : ndarray of int, shape (P,)
        Class index of each parameter (0..G-1); ignored where ``flat``.
    class_names : sequence of str, length G
    flat : ndarray of bool, shape (P,), optional
        Nuisance parameters with a flat prior (profiled out).
    """
    from hipcal.blas import small_algebra

    with small_algebra():   # hundreds of P x P Cholesky factors: one BLAS thread is faster
        return _fit_prior_scales(np.asarray(jac, dtype=float), np.asarray(y, dtype=float),
                                 prior_std, classes, class_names, flat)


def _fit_prior_scales(jac: np.ndarray, y: np.ndarray, prior_std: np.ndarray,
                      classes: Sequence[int] | np.ndarray, class_names: Sequence[str],
                      flat: np.ndarray | None) -> PriorScales:
    """:func:`fit_prior_scales` on float arrays, BLAS threads already limited."""
    flat = np.zeros(jac.shape[1], dtype=bool) if flat is None else np.asarray(flat, bool)
    cls = np.asarray(classes)[~flat]
    sigma = np.asarray(prior_std, dtype=float)[~flat]
    a, yp = _profile_flat(jac, y, flat)
    ata, aty, yty = a.T @ a, a.T @ yp, float(yp @ yp)
    g = len(class_names)
    free = np.flatnonzero([np.any(cls == k) for k in range(g)])   # classes with parameters
    lo, hi = (math.log(b) for b in SCALE_BOUNDS)

    def full(xf: np.ndarray) -> np.ndarray:
        x = np.zeros(g)
        x[free] = xf
        return x

    def value(xf: np.ndarray) -> float:
        return log_evidence(ata, aty, yty, sigma * np.exp(full(xf)[cls]))

    def derivs(xf: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        v, grad, hess = log_evidence_derivatives(ata, aty, yty, sigma * np.exp(full(xf)[cls]),
                                                 cls, g)
        return v, grad[free], hess[np.ix_(free, free)]

    starts, n_grid = _grid_starts(value, free.size, lo, hi, N_STARTS)
    best = None
    for x0 in starts:
        xf, v, ok, msg = _ascend(derivs, x0, lo, hi)
        tol = _TIE * (1.0 + abs(v))
        # the higher maximum; of two equal within rounding, the one nearer the nominal prior
        if best is None or v > best[1] + tol or (v >= best[1] - tol
                                                 and xf @ xf < best[0] @ best[0]):
            best = (xf, v, ok, msg)
    x = full(best[0])
    value_at, _, hess_l = log_evidence_derivatives(ata, aty, yty, sigma * np.exp(x[cls]), cls, g)
    hess = -hess_l
    # A class the data do not see has no curvature: its scale stays 1, its std is inf.
    present = np.isin(np.arange(g), free)
    seen = present & (np.diag(hess) > 1e-8)
    std_log = np.full(g, np.inf)
    try:
        cov = np.linalg.inv(hess[np.ix_(seen, seen)])
        std_log[seen] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std_log[seen] = np.nan
    scale = np.exp(x)
    at_bound = present & ((x <= lo + 1e-6) | (x >= hi - 1e-6))
    message = (f"best of {len(starts)} refinements from a grid of {n_grid} evaluations: "
               f"{best[3]}")
    return PriorScales(tuple(class_names), scale, scale * std_log, value_at,
                       log_evidence(ata, aty, yty, sigma), best[2], message,
                       at_bound)


@dataclass(frozen=True, eq=False)
class PriorFit:
    """Result of :func:`fit_priors`: the machine with its prior scales fitted to the data.

    Attributes
    ----------
    machine : Machine
        The input machine with ``prior_length``, ``prior_angle`` and every entry of
        ``prior_overrides`` multiplied by the fitted scale of its class.
    scales : PriorScales
        The fit (classes ``("length", "angle")``).
    nominal_length_mm, nominal_angle_deg : float
        The input machine's default prior std, mm and deg.
    estimate : Estimate
        The map estimate at the input priors, where the model was linearised.
    """

    machine: Machine
    scales: PriorScales
    nominal_length_mm: float
    nominal_angle_deg: float
    estimate: Estimate

    @property
    def length_mm(self) -> float:
        """Fitted default prior std of the lengths, mm."""
        return self.machine.prior_length

    @property
    def angle_deg(self) -> float:
        """Fitted default prior std of the angles, deg."""
        return math.degrees(self.machine.prior_angle)

    @property
    def evidence_gain(self) -> float:
        """log evidence at the fitted scales minus at the input ones (> ~3: strong)."""
        return self.scales.log_evidence - self.scales.log_evidence_nominal

    def std_of(self, k: int) -> float:
        """Std of the fitted prior std of class ``k`` (0 lengths, mm; 1 angles, deg)."""
        nominal = (self.nominal_length_mm, self.nominal_angle_deg)[k]
        return float(self.scales.scale_std[k]) * nominal

    def summary_line(self) -> str:
        """One line for the console and the report."""
        s = self.scales
        bound = [n for n, b in zip(s.classes, s.at_bound, strict=True) if b]
        return (f"priors fitted to the data (type-II ML): sigma_length {self.length_mm:.3g} "
                f"+- {self.std_of(0):.2g} mm (machine {self.nominal_length_mm:.3g}), "
                f"sigma_angle {self.angle_deg:.3g} +- {self.std_of(1):.2g} deg (machine "
                f"{self.nominal_angle_deg:.3g}); log evidence +{self.evidence_gain:.1f} over "
                "the machine's priors"
                + (f"; at the search bound: {', '.join(bound)}" if bound else ""))


def fit_priors(machine: Machine, dataset: Dataset, *, sensor: str | SensorModel = "ideal",
               noise_deg: float | None = None, classes: str = "kind",
               **options: object) -> PriorFit:
    """Fit one prior scale for the lengths and one for the angles to the data.

    The map estimate at the machine's priors (:func:`hipcal.estimators.estimate`)
    is the linearisation point: with the whitened residuals r and their Jacobian
    J = [J_eps, J_s] there (:func:`hipcal.identify.attitude_residuals`), the data
    are y = J [eps_hat, s_hat] - r and :func:`fit_prior_scales` maximises their
    evidence. Sensor parameters (IMU mounts, headings, drift, latency) are
    nuisance: all their columns are profiled out (a flat prior), whatever their
    prior, so the scales say how large the *machine* errors are. One pass, no
    re-linearisation at the new priors.

    Parameters
    ----------
    machine : Machine
        Nominal geometry and priors (mm, rad).
    dataset : Dataset
    sensor : str or SensorModel
        Attitude sensor model (SPEC §7.7).
    noise_deg : float, optional
        Attitude std of one row, deg (default that of :mod:`hipcal.identify`).
    classes : str
        ``"kind"``: lengths and angles (the only grouping so far).
    options :
        Passed to :func:`hipcal.estimators.estimate` (``max_nfev``).

    Returns
    -------
    PriorFit

    Raises
    ------
    InputError
        Unknown ``classes``, or what :func:`hipcal.estimators.estimate` raises.
    """
    from hipcal.errors import InputError
    from hipcal.names import is_angle_name

    if classes not in PRIOR_CLASSES:
        raise InputError(f"must be one of {', '.join(PRIOR_CLASSES)}, got {classes!r}",
                         option="classes")
    est, jac, y, sigma, kind, flat = _linearised(machine, dataset, sensor, noise_deg, options)
    scales = fit_prior_scales(jac, y, sigma, kind, ("length", "angle"), flat=flat)
    s_len, s_ang = (float(v) for v in scales.scale)
    overrides = {n: v * (s_ang if is_angle_name(n) else s_len)
                 for n, v in machine.prior_overrides.items()}
    fitted = machine.with_changes(prior_length=machine.prior_length * s_len,
                                  prior_angle=machine.prior_angle * s_ang,
                                  prior_overrides=overrides)
    return PriorFit(fitted, scales, machine.prior_length, math.degrees(machine.prior_angle),
                    est)


def _linearised(machine: Machine, dataset: Dataset, sensor: str | SensorModel,
                noise_deg: float | None, options: dict[str, object]
                ) -> tuple[Estimate, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The arguments of :func:`fit_prior_scales` for :func:`fit_priors`.

    Returns the map estimate at the machine's priors and, there, the whitened
    Jacobian (M, P + S) of the machine errors and the S sensor parameters, the
    linearised data (M,), the nominal prior std (P + S,), the class of each
    column (0 length, 1 angle) and the flat mask (the sensor columns).
    """
    from hipcal.estimators import estimate
    from hipcal.identify import DEFAULT_NOISE_DEG, attitude_residuals
    from hipcal.names import is_angle_name
    from hipcal.params import prior_std
    from hipcal.sensor import sensor_layout

    noise_deg = DEFAULT_NOISE_DEG if noise_deg is None else noise_deg
    est = estimate(machine, dataset, "map", noise_deg=noise_deg, sensor=sensor,
                   covariance=False, **options)
    layout = sensor_layout(sensor, dataset)
    res = attitude_residuals(machine, est.errors, dataset, noise=math.radians(noise_deg),
                             sensor=layout if layout.size else None,
                             sensor_values=est.sensor_values if layout.size else None)
    jac, x = res.jac, est.errors.values
    if layout.size:
        jac = np.hstack([jac, res.jac_sensor])
        x = np.concatenate([x, np.asarray(est.sensor_values, dtype=float)])
    y = jac @ x - res.r
    names = est.errors.names
    kind = np.array([1 if is_angle_name(n) else 0 for n in names] + [0] * layout.size)
    flat = np.r_[np.zeros(len(names), bool), np.ones(layout.size, bool)]
    sigma = np.r_[prior_std(machine, names), np.ones(layout.size)]
    return est, jac, y, sigma, kind, flat
