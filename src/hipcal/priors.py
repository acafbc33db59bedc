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
complement of their columns.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import linalg, optimize

if TYPE_CHECKING:
    from hipcal.data import Dataset
    from hipcal.estimators import Estimate
    from hipcal.machine import Machine
    from hipcal.sensor import SensorModel

__all__ = ["PriorScales", "PriorFit", "log_evidence", "fit_prior_scales", "fit_priors",
           "PRIOR_CHOICES", "PRIOR_CLASSES"]

#: What ``calibrate(priors=...)`` accepts: the machine's priors, or scales fitted to the data.
PRIOR_CHOICES = ("machine", "fit")
#: Parameter groupings of :func:`fit_priors`: one scale for lengths and one for angles.
PRIOR_CLASSES = ("kind",)

#: Scales searched, relative to the nominal prior (log-uniform box).
SCALE_BOUNDS = (1e-2, 1e3)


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
    b = np.eye(s.size) + (s[:, None] * ata) * s[None, :]      # I + S A S
    cho = linalg.cho_factor(b, lower=True)
    logdet = 2.0 * float(np.sum(np.log(np.diag(cho[0]))))
    # y^T C^-1 y = y^T y - (S b)^T (I + S A S)^-1 (S b)
    sb = s * aty
    quad = float(yty - sb @ linalg.cho_solve(cho, sb))
    return -0.5 * quad - 0.5 * logdet


def fit_prior_scales(jac: np.ndarray, y: np.ndarray, prior_std: np.ndarray,
                     classes: Sequence[int] | np.ndarray, class_names: Sequence[str], *,
                     flat: np.ndarray | None = None) -> PriorScales:
    """Prior scale per class maximising the evidence of linearised data.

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
    jac = np.asarray(jac, dtype=float)
    y = np.asarray(y, dtype=float)
    flat = np.zeros(jac.shape[1], dtype=bool) if flat is None else np.asarray(flat, bool)
    cls = np.asarray(classes)[~flat]
    sigma = np.asarray(prior_std, dtype=float)[~flat]
    a, yp = _profile_flat(jac, y, flat)
    ata, aty, yty = a.T @ a, a.T @ yp, float(yp @ yp)
    g = len(class_names)
    present = np.array([np.any(cls == k) for k in range(g)])

    def neg(logs: np.ndarray) -> float:
        return -log_evidence(ata, aty, yty, sigma * np.exp(logs[cls]))

    lo, hi = (math.log(b) for b in SCALE_BOUNDS)
    x0 = np.zeros(g)
    res = optimize.minimize(neg, x0, method="L-BFGS-B", bounds=[(lo, hi)] * g)
    x = np.where(present, res.x, 0.0)
    # Curvature in log scale by central differences (G is 2 or 3: cheap) -> delta method.
    h = 1e-3
    hess = np.zeros((g, g))
    for i in range(g):
        for k in range(g):
            ei, ek = np.eye(g)[i] * h, np.eye(g)[k] * h
            hess[i, k] = (neg(x + ei + ek) - neg(x + ei - ek) - neg(x - ei + ek)
                          + neg(x - ei - ek)) / (4 * h * h)
    # A class the data do not see has no curvature: its scale stays 1, its std is inf.
    seen = present & (np.diag(hess) > 1e-8)
    std_log = np.full(g, np.inf)
    try:
        cov = np.linalg.inv(hess[np.ix_(seen, seen)])
        std_log[seen] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std_log[seen] = np.nan
    scale = np.exp(x)
    at_bound = present & ((x <= lo + 1e-6) | (x >= hi - 1e-6))
    return PriorScales(tuple(class_names), scale, scale * std_log, -float(res.fun),
                       -neg(np.zeros(g)), bool(res.success), str(res.message), at_bound)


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
    from hipcal.estimators import estimate
    from hipcal.identify import DEFAULT_NOISE_DEG, attitude_residuals
    from hipcal.names import is_angle_name
    from hipcal.params import prior_std
    from hipcal.sensor import sensor_layout

    if classes not in PRIOR_CLASSES:
        raise InputError(f"must be one of {', '.join(PRIOR_CLASSES)}, got {classes!r}",
                         option="classes")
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
    scales = fit_prior_scales(jac, y, sigma, kind, ("length", "angle"), flat=flat)
    s_len, s_ang = (float(v) for v in scales.scale)
    overrides = {n: v * (s_ang if is_angle_name(n) else s_len)
                 for n, v in machine.prior_overrides.items()}
    fitted = machine.with_changes(prior_length=machine.prior_length * s_len,
                                  prior_angle=machine.prior_angle * s_ang,
                                  prior_overrides=overrides)
    return PriorFit(fitted, scales, machine.prior_length, math.degrees(machine.prior_angle),
                    est)
