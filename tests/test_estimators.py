"""Estimation (SPEC §7.4, issue 3): the methods map, base and paper, their results and
the method table.

Every dataset here is simulated (seeded) with :func:`hipcal.simulate.simulate`;
expensive fits are module-scoped fixtures shared by the tests.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.backend import compiled_kernels
from hipcal.errors import InputError
from hipcal.estimators import ESTIMATORS, METHODS, estimate, estimator, register_estimator
from hipcal.identify import attitude_residuals
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.simulate import random_errors, simulate
from hipcal.validate import predict_attitudes


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def gait10_noisy(machine):
    """A simulated machine (seed 1) on gait:10 with the default noise (0.003 deg, 0.001 mm)."""
    truth = random_errors(machine, seed=1)
    return simulate(machine, truth, poses_from_spec("gait:10"), repeats=5, seed=1).dataset


# ----------------------------------------------------------------------------------------
# estimation (SPEC §7.4)


def _rms_deg(predicted, measured):
    """RMS over groups per platform and axis, deg, (P, 3)."""
    return np.sqrt(np.mean(np.rad2deg(predicted - measured) ** 2, axis=0))


@pytest.mark.parametrize("seed", [11, 12])
def test_base_recovers_attitude_map_without_noise(machine, seed):
    """Noise 0, random:50: the base set reproduces the true machine on 200 other poses."""
    truth = random_errors(machine, seed=seed)
    train = simulate(machine, truth, poses_from_spec("random:50", seed=seed), noise_deg=0,
                     noise_mm=0).dataset
    test = simulate(machine, truth, random_attitudes(200, seed=1000 + seed), noise_deg=0,
                    noise_mm=0).dataset
    est = estimate(machine, train, "base")
    assert est.success
    assert est.method == "base"
    assert est.estimated.sum() == est.identifiability.rank == 54
    assert est.warnings == ()
    rms = _rms_deg(predict_attitudes(machine, est.errors, test), test.attitudes)
    assert rms.shape == (2, 3)
    assert np.all(rms < 1e-4), rms
    # ... while the nominal machine is far off, so the bound means something.
    rms0 = _rms_deg(predict_attitudes(machine, None, test), test.attitudes)
    assert rms0.max() > 0.2


def test_base_warns_when_badly_conditioned(machine, gait10_noisy):
    est = estimate(machine, gait10_noisy, "base")
    assert est.identifiability.condition > 1e5
    assert est.warnings, "base on gait:10 must carry the ill-conditioning warning"
    assert any("condition number" in w for w in est.warnings)
    # map on the same data has no such warning (it is the recommended method).
    assert not any("condition number" in w for w in estimate(machine, gait10_noisy).warnings)


def test_paper_method_runs_seven_gauss_newton_steps(machine, gait10_noisy):
    """The paper's Eq. 20: 7 damped Gauss-Newton steps over all 123 parameters.

    Reproduced independently from the residuals and their Jacobian: in prior-scaled
    variables x = eps / sigma_p and whitened residuals, x <- x - (E'E + lambda I)^-1 E'r,
    from x = 0, lambda = 1 (the documented default).
    """
    est = estimate(machine, gait10_noisy, "paper")
    assert est.method == "paper"
    assert est.estimated.shape == (123,) and est.estimated.all()
    assert est.success and "7 iterations" in est.message
    assert est.nfev == 7
    sp = prior_std(machine)
    x = np.zeros(123)
    for _ in range(7):
        res = attitude_residuals(machine, ErrorParameters.from_array(x * sp), gait10_noisy)
        e = res.jac * sp
        x = x - np.linalg.solve(e.T @ e + np.eye(123), e.T @ res.r)
    np.testing.assert_allclose(est.errors.values / sp, x, rtol=0, atol=1e-6)
    # The iteration count matters: 6 steps give a different estimate.
    six = estimate(machine, gait10_noisy, "paper", paper_iterations=6, covariance=False)
    assert np.abs(six.errors.values / sp - x).max() > 1e-4


def test_paper_method_reports_its_seven_iterations(machine, gait10_noisy):
    """``Estimate.iterations`` is documented as the Gauss-Newton iterations (and goes
    into model.json as "iterations"): a 7-step paper run must report 7."""
    est = estimate(machine, gait10_noisy, "paper")
    assert est.iterations == 7, (
        f"Estimate.iterations = {est.iterations} for a 7-step paper run "
        "(the extra Jacobian for the covariance is counted as an iteration)")


def test_map_result_fields(machine, gait10_noisy):
    est = estimate(machine, gait10_noisy, "map")
    assert est.success and est.status > 0
    assert est.estimated.all()
    assert est.errors.names == parameter_names(2)
    assert est.n_residuals == 60
    assert est.noise == pytest.approx(math.radians(0.003))
    assert np.all(np.isfinite(est.std)) and np.all(est.std > 0)
    # Not-observable parameters keep their prior: estimate 0, posterior std = prior std.
    k = est.names.index("dal3_11")
    assert est.errors.values[k] == pytest.approx(0.0, abs=1e-12)
    assert est.std[k] == pytest.approx(prior_std(machine)[k], rel=1e-6)
    assert est.iterations >= 1 and est.cost >= 0 and est.prior_cost >= 0


def test_non_converging_solve_is_a_result(machine, gait10_noisy):
    """As in ``scipy.optimize.OptimizeResult``: a solve stopped by ``max_nfev`` returns
    ``success`` False with the status and a message, not an exception (issue 9)."""
    for method in ("map", "base"):
        est = estimate(machine, gait10_noisy, method, max_nfev=2)
        assert not est.success and est.status == 0
        assert f"estimation ({method}) did not converge" in est.message
        assert est.nfev <= 3 and np.all(np.isfinite(est.errors.values))


def test_unknown_method_and_bad_options(machine, gait10_noisy):
    with pytest.raises(InputError, match="^method must be one of"):
        estimate(machine, gait10_noisy, "newton")
    with pytest.raises(InputError, match="iterations"):
        estimate(machine, gait10_noisy, "paper", paper_iterations=0)
    with pytest.raises(InputError, match="noise"):
        estimate(machine, gait10_noisy, noise_deg=0.0)


def test_base_with_fewer_measurements_than_base_parameters_is_refused(machine):
    """Three groups (18 scalars) cannot determine the machine's 54 base parameters.

    SPEC/issue 3: "--method base with fewer residuals than base parameters" is a
    clear error, not an exact fit of 18 of them with the other 105 held at 0.
    """
    truth = random_errors(machine, seed=2)
    ds = simulate(machine, truth, poses_from_spec("gait:3"), repeats=2, seed=2).dataset
    with pytest.raises(InputError, match="base"):
        estimate(machine, ds, "base")


# ----------------------------------------------------------------------------------------
# the method table (issue 9)


def test_method_table_lists_the_built_in_methods():
    assert METHODS is ESTIMATORS
    assert list(ESTIMATORS)[:3] == ["map", "base", "paper"]
    m, b, p = (estimator(n) for n in ("map", "base", "paper"))
    assert estimator(m) is m
    assert m.prior and m.sensor_parameters and not (b.prior or p.prior)
    assert p.restart_refits and not m.restart_refits
    assert b.refit_identifiability and not m.refit_identifiability
    assert dict(p.options) == {"paper_iterations": 7, "paper_lambda": 1.0}
    with pytest.raises(InputError, match="^method must be one of map, base, paper"):
        estimator("newton")
    with pytest.raises(ValueError, match="taken"):
        register_estimator("map", m.fit)


def test_unknown_option_is_a_type_error(machine, gait10_noisy):
    with pytest.raises(TypeError, match="paper_iteration"):
        estimate(machine, gait10_noisy, "paper", paper_iteration=3)
    # an option of another method is checked wherever it is given
    with pytest.raises(InputError, match="lambda"):
        estimate(machine, gait10_noisy, "map", paper_lambda=-1.0)


def test_paper_refit_restarts_from_zero(machine, gait10_noisy):
    """Cross-validation refits through the method: paper starts again from eps = 0."""
    full = estimate(machine, gait10_noisy, "paper", covariance=False)
    train = gait10_noisy.subset(np.arange(1, 10))
    refit = estimator("paper").refit(machine, train, full, covariance=False)
    fresh = estimate(machine, train, "paper", covariance=False)
    np.testing.assert_array_equal(refit.errors.values, fresh.errors.values)
    assert refit.success and refit.method == "paper" and np.isnan(refit.std).all()


# ----------------------------------------------------------------------------------------
# shared Jacobians (issue 13)


@pytest.mark.parametrize("method", ["map", "paper"])
def test_nominal_residuals_reused_give_the_same_estimate(machine, gait10_noisy, method):
    """A fit started at the nominal machine reuses the caller's nominal residuals for its
    first evaluation: the estimate is the one it computes itself."""
    noise = math.radians(0.003)
    with compiled_kernels():        # the backend estimate() runs its kinematics on
        nominal = attitude_residuals(machine, ErrorParameters.zeros(), gait10_noisy,
                                     noise=noise)
    a = estimate(machine, gait10_noisy, method)
    b = estimate(machine, gait10_noisy, method, nominal=nominal)
    np.testing.assert_array_equal(b.errors.values, a.errors.values)
    assert b.iterations == a.iterations and b.cost == a.cost


def test_estimate_keeps_the_residuals_at_the_estimate(machine, gait10_noisy):
    est = estimate(machine, gait10_noisy, "map")
    fresh = attitude_residuals(machine, est.errors, gait10_noisy, noise=est.noise)
    np.testing.assert_allclose(est.residuals.r, fresh.r, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(est.residuals.jac, fresh.jac, rtol=1e-7,
                               atol=1e-9 * np.abs(fresh.jac).max())


def test_map_converges_in_few_iterations_with_unit_scaling(machine):
    """Prior-scaled variables with unit x_scale: 300 random groups converge in a handful
    of Levenberg-Marquardt iterations (the Jacobian-norm scaling took ~40 on such data)."""
    ds = simulate(machine, random_errors(machine, seed=2), poses_from_spec("random:300"),
                  seed=2).dataset
    est = estimate(machine, ds, "map")
    assert est.success and est.iterations <= 12


# ----------------------------------------------------------------------------------------
# why swapped platform columns cannot be detected (issue 10)

def test_swapped_platform_columns_are_a_relabelling_of_the_platforms(machine):
    # Both platforms have the same nominal geometry on the same modules (platform 2's
    # sliders sit a fixed spacing below), so a dataset whose p1_* and p2_* columns are
    # exchanged fits as well as the true one: it is the dataset of a machine whose two
    # platforms' errors are (nearly) exchanged. hipcal cannot tell the two apart from the
    # data, which docs/formats.md says.
    import dataclasses

    truth = random_errors(machine, seed=5)
    ds = simulate(machine, truth, poses_from_spec("random:12", seed=5), seed=5).dataset
    swap = dataclasses.replace(ds, attitudes=ds.attitudes[:, ::-1].copy(),
                               spread=ds.spread[:, ::-1].copy(),
                               counts=ds.counts[:, ::-1].copy())
    a = estimate(machine, ds, "map", covariance=False)
    b = estimate(machine, swap, "map", covariance=False)
    # The data cannot discriminate: the two fits are equally good.
    assert abs(a.cost - b.cost) < 0.05 * a.cost
    names = a.errors.names
    relabel = {n: n for n in names}
    for n in names:
        base, idx = n.rsplit("_", 1)
        if idx[0] in "12" and not base.startswith("dd"):      # leg blocks: dL_11 <-> dL_21
            relabel[n] = f"{base}_{'21'[int(idx[0]) - 1]}{idx[1:]}"
        elif idx in ("o1", "o2"):                             # platform centres
            relabel[n] = f"{base}_o{'21'[int(idx[1]) - 1]}"
    order = [names.index(relabel[n]) for n in names]
    assert sorted(order) == list(range(len(names)))
    # The swapped fit is the relabelled one, far from the original labelling.
    near = np.linalg.norm(b.errors.values - a.errors.values[order])
    far = np.linalg.norm(b.errors.values - a.errors.values)
    assert near < 0.3 * far
