"""Posterior and predicted accuracy of a design from one Jacobian (issue 4, issue 9).

The agreement of a prediction with simulated calibrations is in tests/test_plan.py
(Monte Carlo); here: the Jacobian, the posterior and the ways to name a design.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.design import design_dataset, design_from_dataset, design_from_poses
from hipcal.errors import InputError
from hipcal.identify import (
    DEFAULT_NOISE_DEG,
    attitude_residuals,
    identifiability,
)
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.params import ErrorParameters, prior_std
from hipcal.plan import plan_poses
from hipcal.predict import (
    DEFAULT_EVALUATION,
    design_jacobian,
    evaluation_pools,
    logdet,
    predict_accuracy,
    predicted_for_dataset,
    resolve_design,
    sym_inv,
)
from hipcal.sensor import sensor_layout
from hipcal.simulate import random_errors, simulate


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _names(machine):
    return ErrorParameters.zeros(machine.n_platforms).names


def _same(a, b):
    """Two predictions with identical numbers."""
    assert a.rank == b.rank and a.condition == b.condition and a.log_det == b.log_det
    assert np.array_equal(a.covariance, b.covariance)
    for x, y in zip(a.evaluations, b.evaluations, strict=True):
        assert x.name == y.name and np.array_equal(x.std_deg, y.std_deg)
        assert np.array_equal(x.p95_deg, y.p95_deg)


@pytest.fixture(scope="module")
def dplan(machine):
    """The default plan (10 groups, D-optimal)."""
    return plan_poses(machine, 10)


@pytest.mark.parametrize("sensor, reference", [("ideal", None), ("imu", "home")])
def test_the_jacobian_is_that_of_identify(machine, sensor, reference):
    design = design_from_poses(machine, poses_from_spec("random:15", seed=2),
                               noise_deg=DEFAULT_NOISE_DEG, repeats=2, sensor=sensor,
                               reference=reference)
    ds = design_dataset(machine, design)
    jac = design_jacobian(machine, ds, design.noise, sensor)
    layout = sensor_layout(sensor, ds)
    res = attitude_residuals(machine, ErrorParameters.zeros(), ds, noise=design.noise,
                             sensor=layout)
    assert np.array_equal(jac.rows, res.jac * prior_std(machine, _names(machine)))
    assert np.array_equal(jac.index, res.rows)
    g, j, a = res.rows.T
    assert np.array_equal(jac.blocks[g, 3 * j + a], jac.rows)
    assert np.count_nonzero(np.abs(jac.blocks).sum(axis=2)) == res.rows.shape[0]
    assert jac.sensor_names == layout.names
    if sensor == "ideal":
        assert jac.sensor_rows.shape == (res.rows.shape[0], 0)
    else:
        assert np.array_equal(jac.sensor_rows, res.jac_sensor * layout.scale)
        assert np.array_equal(jac.sensor_blocks[g, 3 * j + a], jac.sensor_rows)
        assert jac.sensor_prior.tolist() == np.isfinite(layout.prior).tolist()
    # Rank and condition as identifiability reports them, from the same Jacobian.
    pred = predict_accuracy(machine, design, evaluation="gait:5")
    idn = identifiability(machine, ds, noise=design.noise, sensor=sensor)
    assert (pred.rank, pred.condition) == (idn.rank, idn.condition)
    assert pred.n_measurements == res.rows.shape[0] and pred.n_groups == ds.n_groups


def test_posterior_is_the_inverse_information(machine, dplan):
    pred = predict_accuracy(machine, dplan, evaluation="gait:5")
    ds = design_dataset(machine, dplan.design)
    jac = design_jacobian(machine, ds, dplan.design.noise, "ideal")
    info = np.eye(jac.rows.shape[1]) + jac.rows.T @ jac.rows
    sp = prior_std(machine, _names(machine))
    # The information is ill-conditioned (rank 54 of 123 plus the unit prior): compare to
    # the round-off of an inverse.
    want = np.linalg.inv(info) * np.outer(sp, sp)
    assert np.allclose(pred.covariance, want, rtol=0, atol=1e-9 * np.abs(want).max())
    assert pred.log_det == pytest.approx(np.linalg.slogdet(info)[1], rel=1e-12)
    assert np.allclose(pred.posterior_std, np.sqrt(np.diag(pred.covariance)))


def test_a_design_a_plan_and_its_poses_predict_the_same(machine, dplan):
    by_plan = predict_accuracy(machine, dplan)
    _same(by_plan, predict_accuracy(machine, dplan.design))
    _same(by_plan, predict_accuracy(machine, dplan.attitudes))
    assert [e.name for e in by_plan.evaluations] == [
        "workspace random:500", "gait gait:100"] and DEFAULT_EVALUATION == ("random:500",
                                                                           "gait:100")


def test_resolve_design_settings(machine, dplan):
    d = resolve_design(machine, dplan)
    assert d.targets is dplan.attitudes and d.noise_deg == dplan.noise_deg
    d = resolve_design(machine, dplan, noise_deg=0.01, repeats=3, sensor="imu",
                       reference="home")
    assert (d.noise_deg, d.repeats, d.sensor, d.reference) == (0.01, 3, "imu", "home")
    d = resolve_design(machine, poses_from_spec("gait:4"))
    assert (d.noise_deg, d.repeats, d.sensor, d.reference) == (DEFAULT_NOISE_DEG, 1, "ideal", None)
    with pytest.raises(InputError, match="^repeats"):
        resolve_design(machine, dplan, repeats=0)
    with pytest.raises(InputError, match="cannot be planned"):
        resolve_design(machine, dplan, sensor="imu+drift")
    sim = simulate(machine, ErrorParameters.zeros(), poses_from_spec("gait:4"), seed=1)
    read_off = design_from_dataset(machine, sim.dataset, noise_deg=DEFAULT_NOISE_DEG)
    with pytest.raises(InputError, match="predicted_for_dataset"):
        predict_accuracy(machine, read_off)


def test_evaluation_pools(machine):
    pools = evaluation_pools(machine, ("random:40", "gait:8"), 1, "iso14242-paper")
    assert [n for n, _ in pools] == ["workspace random:40", "gait gait:8"]
    assert len(pools[1][1]) == 8
    with pytest.raises(InputError, match="no evaluation"):
        evaluation_pools(machine, (), 1, "iso14242-paper")


def test_logdet_and_symmetric_inverse():
    a = np.array([[[2.0, 0.5], [0.5, 1.0]], [[1.0, 2.0], [2.0, 1.0]]])
    ld = logdet(a)
    assert ld[0] == pytest.approx(math.log(1.75)) and ld[1] == -np.inf
    inv = sym_inv(a[0])
    assert np.allclose(inv @ a[0], np.eye(2)) and np.array_equal(inv, inv.T)


def test_prediction_scales_with_noise_and_repeats(machine, dplan):
    base = predict_accuracy(machine, dplan)["random:500"].rms_deg
    rep = predict_accuracy(machine, dplan, repeats=4)["random:500"].rms_deg
    noisy = predict_accuracy(machine, dplan, noise_deg=2 * DEFAULT_NOISE_DEG)["random:500"].rms_deg
    assert np.allclose(rep, 0.5 * base, rtol=0.1)          # noise-limited: 1/sqrt(repeats)
    assert np.allclose(noisy, 2.0 * base, rtol=0.1)
    mod = predict_accuracy(machine, dplan.modules, modules=True)["random:500"].rms_deg
    assert np.allclose(mod, base, rtol=1e-6)


def test_predicted_for_dataset(machine, dplan):
    # A noise-free, one-row-per-group dataset of the plan predicts as the plan does.
    sim = simulate(machine, ErrorParameters.zeros(), dplan.attitudes, noise_deg=0, noise_mm=0)
    pd = predicted_for_dataset(machine, sim.dataset, noise_deg=DEFAULT_NOISE_DEG)
    pp = predict_accuracy(machine, dplan)
    for e in pp.evaluations:
        assert np.allclose(pd[e.name].rms_deg, e.rms_deg, rtol=1e-6)
    assert pd.rank == pp.rank and pd.log_det == pytest.approx(pp.log_det, rel=1e-9)
    # Its repeats, measured-platform mask and sigma are those of the dataset.
    noisy = simulate(machine, random_errors(machine, seed=3), dplan.attitudes, repeats=4, seed=9,
                     platforms=(1,))
    p1 = predicted_for_dataset(machine, noisy.dataset, noise_deg=DEFAULT_NOISE_DEG)
    assert p1.n_measurements == 30
    assert np.all(p1["random:500"].rms_deg[0] < pp["random:500"].rms_deg[0])
    # Platform 2 unmeasured: its model error is not better determined than platform 1's.
    assert np.all(p1["random:500"].rms_deg[1] >= 0.99 * p1["random:500"].rms_deg[0])
    h = p1.heldout
    assert h is not None and h.n == 10
    floor = DEFAULT_NOISE_DEG / math.sqrt(4)
    assert np.all(h.rms_deg[0] > floor) and np.all(np.isnan(h.rms_deg[1]))


# ----------------------------------------------------------------------------------------
# many groups (issue 13): no (K, n, n) stack, chunked Jacobian


def _heldout_dense(ds, jac):
    """The leave-one-group-out variance with a full Sigma_-k per group (the reference)."""
    from hipcal.identify import group_sigma
    from hipcal.predict import sym_inv
    from hipcal.transforms import body_rates

    a = np.concatenate([jac.blocks, jac.sensor_blocks], axis=2)
    K, R, p = jac.blocks.shape
    info = np.einsum("kra,krb->ab", a, a) + np.diag(
        np.concatenate([np.ones(p), jac.sensor_prior.astype(float)]))
    sig = sym_inv(info)
    u = sig @ np.swapaxes(a, 1, 2)
    d = np.eye(R) - a @ u + 1e-12 * np.eye(R)
    sig_k = sig[None] + u @ np.linalg.solve(d, np.swapaxes(u, 1, 2))
    sigma = group_sigma(ds, jac.noise)
    var = np.full((K, ds.n_platforms, 3), np.nan)
    for j in range(ds.n_platforms):
        sel = ds.measured[:, j]
        rows = a[sel][:, 3 * j:3 * j + 3]
        cov = rows @ sig_k[sel] @ np.swapaxes(rows, 1, 2) * (sigma[sel, j] ** 2)[:, None, None]
        w = np.linalg.inv(body_rates(ds.attitudes[sel, j]))
        var[sel, j] = np.diagonal(w @ cov @ np.swapaxes(w, 1, 2), axis1=1, axis2=2) \
            + (sigma[sel, j] ** 2)[:, None]
    return np.rad2deg(np.sqrt(var))


@pytest.mark.parametrize("sensor", ["ideal", "imu"])
def test_heldout_prediction_equals_the_dense_downdate(machine, monkeypatch, sensor):
    import hipcal.predict as pm

    ds0 = simulate(machine, random_errors(machine, seed=5), poses_from_spec("random:25"),
                   seed=5, repeats=2).dataset
    design = design_from_dataset(machine, ds0, noise_deg=0.003, sensor=sensor)
    ds = design_dataset(machine, design)
    jac = pm.design_jacobian(machine, ds, design.noise, sensor)
    monkeypatch.setattr(pm, "_HELDOUT_BLOCK", 3000)        # several blocks of groups
    got = pm._heldout(ds, jac)
    np.testing.assert_allclose(got.std_deg, _heldout_dense(ds, jac), rtol=1e-9)


def test_design_jacobian_in_chunks_equals_one_piece(machine, monkeypatch):
    import hipcal.predict as pm

    ds0 = simulate(machine, random_errors(machine, seed=6), poses_from_spec("random:30"),
                   seed=6).dataset
    ds = design_dataset(machine, design_from_dataset(machine, ds0, noise_deg=0.003))
    one = pm.design_jacobian(machine, ds, 1e-4, "ideal")
    monkeypatch.setattr(pm, "JACOBIAN_CHUNK", 7)
    chunked = pm.design_jacobian(machine, ds, 1e-4, "ideal")
    np.testing.assert_array_equal(chunked.index, one.index)
    np.testing.assert_allclose(chunked.rows, one.rows, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(chunked.blocks, one.blocks, rtol=1e-12, atol=1e-12)


def test_evaluation_sensitivities_computed_once(machine):
    """The evaluation sets depend on the machine only: a second prediction reuses them
    (read-only), with the same numbers."""
    import hipcal.predict as pm

    pm._evaluation_set.cache_clear()
    a = predict_accuracy(machine, poses_from_spec("gait:10"))
    b = predict_accuracy(machine, poses_from_spec("gait:10"))
    assert pm._evaluation_set.cache_info().hits >= 1
    np.testing.assert_array_equal(a.evaluations[0].rms_deg, b.evaluations[0].rms_deg)
    assert not a.evaluations[0].attitudes.flags.writeable
