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

import numpy as np
from scipy import linalg, optimize

__all__ = ["PriorScales", "log_evidence", "fit_prior_scales"]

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
