"""priors: the evidence is the Gaussian marginal likelihood, and its maximum finds the scales."""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.priors import fit_prior_scales, log_evidence, log_evidence_derivatives


def test_log_evidence_matches_the_dense_marginal_likelihood() -> None:
    # imported here, not at collection (~0.8 s in every test process)
    from scipy import stats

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


def test_log_evidence_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(5)
    m, p, g = 30, 14, 3
    jac = rng.standard_normal((m, p))
    y = rng.standard_normal(m) * 3.0
    cls = np.arange(p) % g
    sigma = rng.uniform(0.2, 2.0, p)
    ata, aty, yty = jac.T @ jac, jac.T @ y, float(y @ y)
    x0 = np.array([0.4, -0.3, 0.9])

    def at(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        return log_evidence_derivatives(ata, aty, yty, sigma * np.exp(x[cls]), cls, g)

    value, grad, hess = at(x0)
    assert abs(value - log_evidence(ata, aty, yty, sigma * np.exp(x0[cls]))) < 1e-10
    h, eye = 1e-5, np.eye(g)
    fd_grad = [(at(x0 + h * e)[0] - at(x0 - h * e)[0]) / (2 * h) for e in eye]
    fd_hess = np.array([(at(x0 + h * e)[1] - at(x0 - h * e)[1]) / (2 * h) for e in eye])
    assert np.allclose(grad, fd_grad, rtol=1e-7, atol=1e-7), (grad, fd_grad)
    assert np.allclose(hess, fd_hess, rtol=1e-6, atol=1e-7), (hess, fd_hess)
    assert np.allclose(hess, hess.T) and np.abs(grad).min() > 1e-3   # a real test point


def test_fit_returns_the_global_of_two_separated_evidence_maxima() -> None:
    # Orthogonal columns: each parameter's evidence term peaks at D = (t - 1) / a
    # (t: its squared z-score, a: J^T J). Class 0 holds 5 well-seen parameters with
    # a peak at scale 1 and 10 barely-seen ones with a peak at ~95: a local maximum
    # near 1 (where a local search from the nominal prior stops) and a higher one
    # two decades away. Class 1 is plain (its maximum at scale 2 exactly).
    rng = np.random.default_rng(4)
    a = np.r_[np.full(5, 3.0), np.full(10, 8e-4), np.full(10, 1.0)]
    t = np.r_[np.full(5, 4.0), np.full(10, 9.0), np.full(10, 5.0)]
    q, _ = np.linalg.qr(rng.standard_normal((60, a.size)))
    jac, y = q * np.sqrt(a), q @ np.sqrt(t)
    cls = np.r_[np.zeros(15, int), np.ones(10, int)]
    sigma = np.ones(a.size)
    ata, aty, yty = jac.T @ jac, jac.T @ y, float(y @ y)

    def ev(s0: float) -> float:
        return log_evidence(ata, aty, yty, sigma * np.array([s0, 2.0])[cls])

    assert ev(1.0) > max(ev(0.5), ev(2.0)) and ev(1.0) > ev(10.0) + 5.0   # a local maximum
    fit = fit_prior_scales(jac, y, sigma, cls, ("two-peaked", "plain"))
    assert fit.success
    assert 50.0 < fit.scale[0] < 120.0, fit.scale
    assert abs(fit.scale[1] - 2.0) < 1e-6
    assert fit.log_evidence > ev(1.0) + 5.0
    assert not fit.at_bound.any()


# ----------------------------------------------------------------------------------------
# fit_priors and calibrate(priors="fit") on the machine model

def _example(name: str):
    from hipcal.bundled import example_path
    from hipcal.data import read_dataset

    return read_dataset(example_path(name), 2)


def test_fit_priors_finds_the_prior_the_errors_were_drawn_from() -> None:
    from hipcal.machine import default_machine
    from hipcal.priors import fit_priors

    # The gait example's errors were drawn from the default priors (0.5 mm, 0.2 deg).
    fit = fit_priors(default_machine(), _example("gait"))
    assert fit.scales.classes == ("length", "angle")
    assert np.all((fit.scales.scale > 0.7) & (fit.scales.scale < 1.4)), fit.scales.scale
    assert fit.evidence_gain < 3.0
    assert 0.35 < fit.length_mm < 0.7 and 0.14 < fit.angle_deg < 0.28
    assert "sigma_length" in fit.summary_line()


def test_fit_priors_loosens_the_priors_on_the_paper_data_and_scales_overrides() -> None:
    from hipcal.machine import default_machine
    from hipcal.priors import fit_priors

    m = default_machine().with_changes(prior_overrides={"dd_1": np.deg2rad(0.1),
                                                        "dL_11": 0.2})
    fit = fit_priors(m, _example("paper"))
    s_len, s_ang = fit.scales.scale
    assert s_len > 5.0 and s_ang > 2.0          # the paper's errors are far beyond 0.5 mm
    assert fit.evidence_gain > 100.0
    assert np.isclose(fit.machine.prior_length, m.prior_length * s_len)
    assert np.isclose(fit.machine.prior_angle, m.prior_angle * s_ang)
    assert np.isclose(fit.machine.prior_overrides["dd_1"], np.deg2rad(0.1) * s_ang)
    assert np.isclose(fit.machine.prior_overrides["dL_11"], 0.2 * s_len)
    assert fit.std_of(0) > 0 and fit.std_of(1) > 0


def test_fit_priors_rejects_an_unknown_grouping() -> None:
    import pytest

    from hipcal.errors import InputError
    from hipcal.machine import default_machine
    from hipcal.priors import fit_priors

    with pytest.raises(InputError):
        fit_priors(default_machine(), _example("paper"), classes="per-leg")


def test_calibrate_with_fitted_priors_uses_and_reports_them() -> None:
    import pytest

    from hipcal.calibrate import calibrate
    from hipcal.errors import InputError
    from hipcal.machine import default_machine
    from hipcal.motion import poses_from_spec
    from hipcal.report.sections import priors
    from hipcal.simulate import random_errors, simulate

    m = default_machine()
    sim = simulate(m, random_errors(m, 3), poses_from_spec("gait:6"), repeats=2)
    cal = calibrate(m, sim.dataset, compare=(), priors="fit")
    assert cal.prior_fit is not None
    assert cal.machine.prior_length == cal.prior_fit.machine.prior_length
    assert cal.model.machine.prior_angle == cal.prior_fit.machine.prior_angle
    assert any(line.startswith("priors fitted to the data") for line in cal.summary_lines())
    blocks = priors(cal)
    assert blocks and blocks[0].text == "Priors fitted to the data"
    assert "prior_fit" in cal.timings
    with pytest.raises(InputError):
        calibrate(m, sim.dataset, compare=(), priors="loose")
    plain = calibrate(m, sim.dataset, compare=())
    assert plain.prior_fit is None and priors(plain) == []


def test_cli_priors_fit_states_the_scales_on_the_console_and_in_the_report(
        capsys, tmp_path) -> None:
    from hipcal.cli import main

    out = tmp_path / "cal"
    code = main(["calibrate", "--example", "paper", "--priors", "fit", "--max-nfev", "2000",
                 "--compare", "none", "--out", str(out)])
    console = capsys.readouterr().out
    assert code == 0
    assert "priors fitted to the data (type-II ML): sigma_length" in console
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "## Priors fitted to the data" in report
    assert "## The paper side by side" in report


def test_fit_priors_with_imu_sensors_profiles_them_out() -> None:
    from hipcal.machine import default_machine
    from hipcal.motion import poses_from_spec
    from hipcal.priors import fit_priors
    from hipcal.simulate import random_errors, simulate

    m = default_machine()
    sim = simulate(m, random_errors(m, 5), poses_from_spec("random:30", seed=1), repeats=2,
                   seed=5, imu_mount_deg=1.0, reference="home")
    fit = fit_priors(m, sim.dataset, sensor="imu")
    assert fit.scales.success
    # errors drawn from the priors, a 1 deg mount (20x the angle prior) profiled out
    assert np.all((fit.scales.scale > 0.6) & (fit.scales.scale < 1.7)), fit.scales.scale


@pytest.fixture(scope="module")
def paper_linearised():
    """fit_prior_scales' arguments of the paper test above: (jac, y, sigma, classes, flat)."""
    from hipcal.machine import default_machine
    from hipcal.priors import _linearised

    m = default_machine().with_changes(prior_overrides={"dd_1": np.deg2rad(0.1),
                                                        "dL_11": 0.2})
    return _linearised(m, _example("paper"), "ideal", None, {})[1:]


def test_fitted_scales_do_not_hinge_on_rounding_of_the_data(paper_linearised) -> None:
    # The paper data barely see the angle scale (its evidence changes by < 0.01 over
    # three decades below the optimum): a local search from the nominal prior stopped
    # wherever its path lost progress, and a ~1e-16 change in the FK results moved the
    # fitted angle scale from 10.8 to 1.30. Changes at 1e-13 of the linearised data must
    # move the scales by a tiny fraction of their std.
    jac, y, sigma, cls, flat = paper_linearised
    names = ("length", "angle")
    ref = fit_prior_scales(jac, y, sigma, cls, names, flat=flat)
    assert ref.success and ref.scale[0] > 5.0 and ref.scale[1] > 2.0
    rng = np.random.default_rng(6)
    values = set()
    for _ in range(4):
        fit = fit_prior_scales(jac * (1.0 + 1e-13 * rng.standard_normal(jac.shape)),
                               y * (1.0 + 1e-13 * rng.standard_normal(y.shape)), sigma,
                               cls, names, flat=flat)
        assert fit.success
        assert np.all(np.abs(fit.scale - ref.scale) < 1e-4 * ref.scale_std), (
            fit.scale, ref.scale, ref.scale_std)
        values.add(fit.log_evidence)
    assert len(values) > 1                                   # the perturbation did act
