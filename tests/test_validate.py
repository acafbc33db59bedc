"""Validation: Table V metrics, validation sets, leave-one-group-out (SPEC §7.5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hipcal.errors import InputError
from hipcal.estimators import estimate
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.simulate import random_errors, simulate
from hipcal.validate import attitude_metrics, leave_one_group_out, predict_attitudes, validate

D = np.deg2rad


# ----------------------------------------------------------------------------------------
# metrics on hand-made arrays


def _hand_made():
    """(predicted, measured), (K=4, P=2, 3) rad, with errors chosen by hand.

    Platform 1: the errors of each group are a rotation about one axis only
    (alpha = about x, beta = about y, gamma = about z, R = Rz(gamma) Ry(beta) Rx(alpha)),
    measured at 0, so the geodesic error equals that one angle. Group 4 of
    platform 1 is not measured. Platform 2: measured away from 0, and gamma
    crosses +-180 deg (179 deg predicted, -179 deg measured: a 2 deg error).
    """
    pred = np.zeros((4, 2, 3))
    meas = np.zeros((4, 2, 3))
    pred[0, 0] = D(np.array([0.3, 0.0, 0.0]))
    pred[1, 0] = D(np.array([0.0, -0.4, 0.0]))
    pred[2, 0] = D(np.array([0.0, 0.0, 1.2]))
    pred[3, 0] = D(np.array([5.0, 5.0, 5.0]))
    meas[3, 0] = np.nan
    meas[:, 1] = D(np.array([[1.0, 2.0, 179.0]] * 4))
    meas[3, 1, 2] = D(-179.0)
    pred[:, 1] = meas[:, 1] + D(np.array([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0],
                                          [0.0, 0.0, -0.5], [0.0, 0.0, 0.0]]))
    pred[3, 1, 2] = D(179.0)
    return pred, meas


def test_metrics_by_hand():
    pred, meas = _hand_made()
    m = attitude_metrics(pred, meas)
    np.testing.assert_array_equal(m.n, [3, 4])
    # platform 1: per axis, one nonzero error among the 3 measured groups
    np.testing.assert_allclose(m.abs_max[0], [0.3, 0.4, 1.2], atol=1e-12)
    np.testing.assert_allclose(m.abs_mean[0], [0.1, 0.4 / 3, 0.4], atol=1e-12)
    np.testing.assert_allclose(m.rms[0], np.sqrt(np.array([0.09, 0.16, 1.44]) / 3),
                               atol=1e-12)
    geo = np.array([0.3, 0.4, 1.2])
    assert m.geodesic_max[0] == pytest.approx(1.2, abs=1e-9)
    assert m.geodesic_mean[0] == pytest.approx(geo.mean(), abs=1e-9)
    assert m.geodesic_rms[0] == pytest.approx(np.sqrt((geo**2).mean()), abs=1e-9)
    # platform 2: gamma errors -0.5 and +2 (wrapped through 180 deg)
    np.testing.assert_allclose(m.abs_max[1], [0.1, 0.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(m.abs_mean[1], [0.05, 0.0, 2.5 / 4], atol=1e-9)
    np.testing.assert_allclose(m.rms[1], [math.sqrt(0.02 / 4), 0.0, math.sqrt(4.25 / 4)],
                               atol=1e-9)
    # A single-angle error is a rotation about one axis (alpha: the innermost x axis,
    # gamma: the outer z axis), so even away from 0 its geodesic angle is that angle.
    assert m.geodesic_max[1] == pytest.approx(2.0, abs=1e-9)
    assert m.geodesic_mean[1] == pytest.approx((0.1 + 0.1 + 0.5 + 2.0) / 4, abs=1e-9)


def test_metrics_as_dict_and_unmeasured_platform():
    pred, meas = _hand_made()
    meas[:, 1] = np.nan
    m = attitude_metrics(pred, meas)
    assert m.n.tolist() == [3, 0]
    assert np.all(np.isnan(m.rms[1])) and np.isnan(m.geodesic_rms[1])
    d = m.as_dict()
    assert d["platform1"]["n"] == 3
    assert d["platform1"]["abs_max_deg"]["gamma"] == pytest.approx(1.2)
    assert d["platform1"]["rms_deg"]["alpha"] == pytest.approx(math.sqrt(0.03))


# ----------------------------------------------------------------------------------------
# validate


@pytest.fixture(scope="module")
def case():
    """A simulated machine (seed 3), gait:8 calibration data and a random validation set."""
    machine = default_machine()
    truth = random_errors(machine, seed=3)
    data = simulate(machine, truth, poses_from_spec("gait:8"), repeats=5, seed=3).dataset
    val = simulate(machine, truth, random_attitudes(30, seed=33), repeats=5, seed=4).dataset
    est = estimate(machine, data, "map")
    return machine, truth, data, val, est


def test_validate_with_validation_set(case):
    machine, truth, data, val, est = case
    v = validate(machine, data, est, validation=val)
    assert v.heldout.startswith("validation set")
    assert val.source in v.heldout
    np.testing.assert_array_equal(v.heldout_measured, val.attitudes)
    np.testing.assert_allclose(v.predicted_out, predict_attitudes(machine, est.errors, val),
                               atol=1e-12)
    np.testing.assert_allclose(v.predicted_out_nominal, predict_attitudes(machine, None, val),
                               atol=1e-12)
    expect = attitude_metrics(predict_attitudes(machine, est.errors, val), val.attitudes)
    np.testing.assert_allclose(v.out_after.rms, expect.rms, atol=1e-12)
    np.testing.assert_allclose(v.out_after.abs_max, expect.abs_max, atol=1e-12)
    assert v.out_after.n.tolist() == [30, 30]
    # in-sample: before on the nominal machine, after on the estimate
    np.testing.assert_allclose(
        v.in_before.rms, attitude_metrics(predict_attitudes(machine, None, data),
                                          data.attitudes).rms, atol=1e-12)
    assert v.in_after.rms.max() < 0.01 < v.in_before.rms.max()
    # held-out after is far better than before (the calibration generalises)
    assert v.out_after.rms.max() < 0.1 * v.out_before.rms.max()
    d = v.as_dict()
    assert set(d) == {"heldout", "in_sample", "held_out"}
    assert set(d["held_out"]) == {"before", "after"}


def test_validate_leave_one_group_out(case):
    machine, truth, data, val, est = case
    v = validate(machine, data, est, loo="exact")
    assert v.heldout == "leave-one-group-out"
    np.testing.assert_array_equal(v.heldout_measured, data.attitudes)
    assert v.predicted_out.shape == data.attitudes.shape
    assert np.all(np.isfinite(v.predicted_out))
    # Each held-out prediction is that of a model fitted without its group:
    # checked independently for two groups (fresh fit from zero, default tolerance).
    for k in (0, 5):
        keep = np.ones(data.n_groups, dtype=bool)
        keep[k] = False
        e_k = estimate(machine, data.subset(keep), "map")
        p_k = predict_attitudes(machine, e_k.errors, data.subset([k]))[0]
        np.testing.assert_allclose(np.rad2deg(v.predicted_out[k]), np.rad2deg(p_k), rtol=0,
                                   atol=1e-5)
        # and it differs from the in-sample prediction (the group really was left out)
        assert np.abs(np.rad2deg(v.predicted_out[k] - v.predicted_in[k])).max() > 1e-4
    # held-out error >= in-sample error, as it should for an honest estimate
    assert v.out_after.rms.mean() > v.in_after.rms.mean()
    np.testing.assert_allclose(v.out_after.rms, attitude_metrics(v.predicted_out,
                                                                 data.attitudes).rms)


def test_leave_one_group_out_progress(case):
    machine, truth, data, val, est = case
    calls = []
    out = leave_one_group_out(machine, data.subset(np.arange(4)), est,
                              progress=lambda k, n: calls.append((k, n)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert out.shape == (4, 2, 3)


def test_linear_leave_one_group_out_matches_exact_refits(case):
    """The default (linearised) folds of map agree with exact refits on small K to a
    fraction of the held-out error: one group's pull is nearly linear."""
    machine, truth, data, val, est = case
    exact = leave_one_group_out(machine, data, est, loo="exact")
    linear = leave_one_group_out(machine, data, est, loo="linear")
    assert np.all(np.isfinite(linear))
    held_err = np.rad2deg(np.abs(exact - data.attitudes)).max()
    diff = np.rad2deg(np.abs(linear - exact)).max()
    assert diff < 0.05 * held_err and diff < 5e-4
    m_exact = attitude_metrics(exact, data.attitudes)
    m_linear = attitude_metrics(linear, data.attitudes)
    np.testing.assert_allclose(m_linear.rms, m_exact.rms, rtol=0.05)
    # validate() uses the linearised folds by default for map
    v = validate(machine, data, est)
    np.testing.assert_allclose(v.predicted_out, linear, rtol=0, atol=1e-12)


def test_linear_leave_one_group_out_paper_and_modes(case):
    machine, truth, data, val, est = case
    sub = data.subset(np.arange(6))
    paper = estimate(machine, sub, "paper")
    exact = leave_one_group_out(machine, sub, paper, loo="exact")
    linear = leave_one_group_out(machine, sub, paper, loo="auto")
    assert np.all(np.isfinite(linear))
    # The paper's seven damped steps from zero, linearised: the same size of error.
    r_exact = attitude_metrics(exact, sub.attitudes).rms
    r_linear = attitude_metrics(linear, sub.attitudes).rms
    assert np.all(r_linear < 2.0 * r_exact) and np.all(r_linear > 0.5 * r_exact)
    with pytest.raises(InputError, match="loo"):
        leave_one_group_out(machine, sub, paper, loo="fast")
    base = dataclasses.replace(paper, method="base")     # base folds are exact refits only
    with pytest.raises(InputError, match="map method, or paper"):
        leave_one_group_out(machine, sub, base, loo="linear")


def test_linear_leave_one_group_out_with_a_prior_mean(case):
    """With --prior-model the prior pulls towards its mean in the folds too."""
    machine, truth, data, val, est = case
    mean = truth.with_values(truth.values * 0.9)
    near = estimate(machine, data, "map", prior_mean=mean)
    exact = leave_one_group_out(machine, data, near, loo="exact", prior_mean=mean)
    linear = leave_one_group_out(machine, data, near, loo="linear", prior_mean=mean)
    diff = np.rad2deg(np.abs(linear - exact)).max()
    held_err = np.rad2deg(np.abs(exact - data.attitudes)).max()
    assert diff < 0.05 * held_err and diff < 5e-4


def test_linear_folds_reuse_the_estimates_residuals(case):
    """The linearised folds read the Jacobian the solver left at the estimate; without it
    they build it again, with the same held-out predictions."""
    machine, _, ds, _, est = case
    assert est.residuals is not None
    a = leave_one_group_out(machine, ds, est, loo="linear")
    b = leave_one_group_out(machine, ds, dataclasses.replace(est, residuals=None),
                            loo="linear")
    # the solver's FK started from its previous prediction: the same solution to ~1e-12 rad
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


def _imu_data(machine, moved: list[int], **extra):
    """Two IMU runs with mount errors and home references (12 random poses); the
    ``moved``-th measured groups moved to a run of their own (run 9): (dataset, their
    indices)."""
    sim = simulate(machine, random_errors(machine, 5), poses_from_spec("random:12", seed=2),
                   repeats=2, imu_mount_deg=0.5, runs=2, reference="home", seed=3, **extra)
    ds = sim.dataset
    groups = np.flatnonzero(~ds.reference)[moved]
    run = ds.run.copy()
    run[groups] = 9
    return dataclasses.replace(ds, run=run), groups


def _both_folds(machine, ds, est, unpredicted):
    """Linear and exact folds, NaN for the ``unpredicted`` groups and finite for every
    other measured one (the mask of those returned third)."""
    linear = leave_one_group_out(machine, ds, est, loo="linear")
    exact = leave_one_group_out(machine, ds, est, loo="exact")
    assert np.isnan(linear[unpredicted]).all() and np.isnan(exact[unpredicted]).all()
    others = ~ds.reference
    others[unpredicted] = False
    assert np.isfinite(linear[others]).all() and np.isfinite(exact[others]).all()
    return linear, exact, others


@pytest.fixture(scope="module")
def imu_case():
    """One group alone in run 9, whose headings only that group's rows determine."""
    machine = default_machine()
    ds, alone = _imu_data(machine, [3])
    return machine, ds, estimate(machine, ds, "map", sensor="imu"), alone


def test_linear_leave_one_group_out_with_imu_sensors_matches_exact_refits(imu_case):
    """map with the IMU sensor model: the linearised folds (one step on the machine
    errors and the sensor parameters) agree with exact refits as with ideal sensors; a
    group alone in its run has no heading in its fold, NaN either way."""
    machine, ds, est, alone = imu_case
    assert "heading_p1_run9" in est.sensor.names
    linear, exact, held = _both_folds(machine, ds, est, alone)
    diff = np.rad2deg(np.abs(linear - exact))[held].max()
    held_err = np.rad2deg(np.abs(exact - ds.attitudes))[held].max()
    assert diff < 0.05 * held_err and diff < 5e-4, (diff, held_err)
    np.testing.assert_allclose(attitude_metrics(linear, ds.attitudes).rms,
                               attitude_metrics(exact, ds.attitudes).rms, rtol=0.05)
    # auto (calibrate's default) is the linearised one for map with a sensor model too
    np.testing.assert_array_equal(leave_one_group_out(machine, ds, est, loo="auto"), linear)


def test_a_fold_that_loses_a_runs_heading_and_drift_predicts_nothing():
    """Two groups alone in run 9 with the heading-and-drift model: without one of them the
    other's single time cannot fix both (a combination, not one lone parameter). Neither
    fold predicts it (NaN), linear or exact, where an exact refit used to return an
    arbitrary split (-155 deg of yaw) and the linear step the group's own information."""
    machine = default_machine()
    ds, pair = _imu_data(machine, [3, 4], drift_deg_per_s=0.01)
    est = estimate(machine, ds, "map", sensor="imu+drift")
    assert {"heading_p1_run9", "drift_p1_run9"} <= set(est.sensor.names)
    linear, exact, others = _both_folds(machine, ds, est, pair)
    assert np.rad2deg(np.abs(linear - exact))[others].max() < 5e-4
