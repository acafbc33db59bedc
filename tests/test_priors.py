"""priors: the evidence is the Gaussian marginal likelihood, and its maximum finds the scales."""

from __future__ import annotations

import numpy as np
from scipy import stats

from hipcal.priors import fit_prior_scales, log_evidence


def test_log_evidence_matches_the_dense_marginal_likelihood() -> None:
    rng = np.random.default_rng(0)
    m, p = 40, 6
    jac = rng.standard_normal((m, p))
    y = rng.standard_normal(m)
    s = rng.uniform(0.1, 2.0, p)
    cov = np.eye(m) + jac @ np.diag(s**2) @ jac.T
    dense = stats.multivariate_normal(np.zeros(m), cov).logpdf(y)
    const = -0.5 * m * np.log(2 * np.pi)
    assert abs(log_evidence(jac.T @ jac, jac.T @ y, float(y @ y), s) + const - dense) < 1e-9


def test_fit_recovers_the_scales_that_made_the_data() -> None:
    rng = np.random.default_rng(1)
    m, p = 3000, 40
    jac = rng.standard_normal((m, p)) * 3.0
    cls = np.repeat([0, 1], p // 2)
    sigma = np.full(p, 0.5)
    true = np.array([4.0, 0.5])                   # lengths 4x the prior, angles half
    eps = rng.standard_normal(p) * sigma * true[cls]
    y = jac @ eps + rng.standard_normal(m)
    fit = fit_prior_scales(jac, y, sigma, cls, ("length", "angle"))
    assert fit.success
    z = np.abs(np.log(fit.scale / true))
    assert np.all(z < 0.6), fit.scale            # 20 draws per class: ~ +-35 % in scale
    assert fit.log_evidence > fit.log_evidence_nominal + 3
    assert np.all(fit.scale_std > 0) and not fit.at_bound.any()


def test_flat_nuisance_parameters_are_profiled_out() -> None:
    rng = np.random.default_rng(2)
    m, p = 2000, 12
    jac = rng.standard_normal((m, p))
    cls = np.zeros(p, dtype=int)
    sigma = np.ones(p)
    flat = np.zeros(p, dtype=bool)
    flat[:2] = True                               # e.g. IMU headings
    eps = rng.standard_normal(p) * 2.0
    eps[:2] = 500.0                               # huge nuisance values: no effect
    y = jac @ eps + rng.standard_normal(m)
    fit = fit_prior_scales(jac, y, sigma, cls, ("all",), flat=flat)
    assert 1.0 < fit.scale[0] < 4.0


def test_unobservable_class_stays_at_the_nominal_prior() -> None:
    rng = np.random.default_rng(3)
    m, p = 500, 10
    jac = rng.standard_normal((m, p))
    jac[:, 5:] = 0.0                              # class 1 has no effect on the data
    cls = np.repeat([0, 1], 5)
    y = jac @ (rng.standard_normal(p) * 2.0) + rng.standard_normal(m)
    fit = fit_prior_scales(jac, y, np.ones(p), cls, ("seen", "unseen"))
    assert abs(fit.scale[1] - 1.0) < 1e-6
    assert np.isinf(fit.scale_std[1]) and np.isfinite(fit.scale_std[0])
