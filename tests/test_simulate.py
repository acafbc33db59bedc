"""Measurement simulation (SPEC §8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.data import read_dataset
from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.model import read_model
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.params import ErrorParameters, prior_std
from hipcal.simulate import random_errors, simulate, write_simulation


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def truth(machine):
    return random_errors(machine, seed=5)


@pytest.fixture(scope="module")
def sim5(machine, truth):
    """gait:6, 5 repeats, the default noise."""
    return simulate(machine, truth, poses_from_spec("gait:6"), repeats=5, seed=9)


def test_random_errors_are_seeded_draws_from_the_priors(machine):
    a, b = random_errors(machine, seed=1), random_errors(machine, seed=1)
    np.testing.assert_array_equal(a.values, b.values)
    assert np.abs(a.values - random_errors(machine, seed=2).values).max() > 0
    # Many draws: per-parameter std close to the prior (0.5 mm / 0.2 deg).
    draws = np.array([random_errors(machine, seed=s).values for s in range(400)])
    ratio = draws.std(axis=0) / prior_std(machine)
    assert 0.8 < ratio.min() and ratio.max() < 1.2
    sp = prior_std(machine)
    assert set(np.round(sp, 12)) == {0.5, round(math.radians(0.2), 12)}


def test_repeats_are_averaged(sim5):
    ds, rows = sim5.dataset, sim5.rows
    assert ds.n_groups == 6
    assert ds.n_rows == 30
    np.testing.assert_array_equal(ds.repeats, 5)
    np.testing.assert_array_equal(ds.counts, 5)
    att = rows["attitudes"].reshape(6, 5, 2, 3)
    np.testing.assert_allclose(ds.attitudes, att.mean(axis=1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(ds.modules_mm, rows["modules_mm"].reshape(6, 5, 3).mean(axis=1),
                               rtol=0, atol=1e-10)
    np.testing.assert_allclose(ds.spread, att.max(axis=1) - att.min(axis=1), atol=1e-13)
    # Row noise 0.003 deg: the range of 5 rows is a few thousandths of a degree
    # (the paper reports 0.001-0.005 deg).
    lo, hi = ds.repeatability_range_deg()
    assert 0.0 < lo < hi < 0.02
    # The group mean is closer to the truth than the rows are.
    err_rows = np.rad2deg(att - sim5.true_attitudes[:, None])
    err_mean = np.rad2deg(ds.attitudes - sim5.true_attitudes)
    assert np.sqrt((err_mean**2).mean()) < 0.7 * np.sqrt((err_rows**2).mean())
    assert np.sqrt((err_rows**2).mean()) == pytest.approx(0.003, rel=0.25)


def test_commands_are_nominal_ik_and_noise_free_data_is_true_fk(machine, truth):
    targets = np.vstack([poses_from_spec("gait:5"), random_attitudes(5, seed=2)])
    sim = simulate(machine, truth, targets, noise_deg=0, noise_mm=0, repeats=2)
    ik = inverse_kinematics(machine, None, targets, platform=1)
    np.testing.assert_allclose(sim.commanded_mm, ik.modules, atol=1e-12)
    np.testing.assert_allclose(sim.dataset.modules_mm, ik.modules, atol=1e-12)
    for j in (1, 2):
        fk = forward_kinematics(machine, truth, ik.modules, platform=j)
        assert fk.success
        np.testing.assert_allclose(sim.dataset.attitudes[:, j - 1], fk.attitudes, rtol=0,
                                   atol=1e-10)
    np.testing.assert_array_equal(sim.dataset.spread, 0.0)
    # The true machine does not reach the targets: the errors matter.
    assert np.rad2deg(np.abs(sim.dataset.attitudes[:, 0] - targets)).max() > 0.1
    # The nominal machine does (platform 1 is the one the IK was solved for).
    nominal = simulate(machine, ErrorParameters.zeros(), targets, noise_deg=0, noise_mm=0)
    np.testing.assert_allclose(nominal.dataset.attitudes[:, 0], targets, atol=1e-9)


def test_truth_round_trip_through_files(tmp_path, machine, truth, sim5):
    data, truth_file = tmp_path / "data.csv", tmp_path / "truth.json"
    write_simulation(sim5, str(data), str(truth_file))
    model = read_model(truth_file)
    assert model.errors.names == truth.names
    np.testing.assert_allclose(model.errors.values, truth.values, rtol=1e-12, atol=1e-15)
    assert model.machine == machine
    assert model.simulation["seed"] == 9
    assert model.simulation["repeats"] == 5
    assert model.simulation["noise_deg"] == 0.003
    ds = read_dataset(data, 2)
    assert ds.n_groups == 6 and ds.n_rows == 30
    np.testing.assert_allclose(ds.attitudes, sim5.dataset.attitudes, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ds.modules_mm, sim5.dataset.modules_mm, rtol=0, atol=1e-9)


def test_one_platform_measured_leaves_the_other_unmeasured(machine, truth):
    sim = simulate(machine, truth, poses_from_spec("gait:4"), repeats=3, platforms=(1,))
    ds = sim.dataset
    assert ds.n_platforms == 2
    assert ds.measured[:, 0].all()
    assert not ds.measured[:, 1].any()
    assert np.isnan(ds.attitudes[:, 1]).all()
    np.testing.assert_array_equal(ds.counts[:, 1], 0)
    # the truth still knows where platform 2 went
    assert np.isfinite(sim.true_attitudes).all()
    sim2 = simulate(machine, truth, poses_from_spec("gait:4"), platforms=(2,))
    assert sim2.dataset.measured[:, 1].all() and not sim2.dataset.measured[:, 0].any()


def test_seeded_and_noisy(machine, truth):
    targets = poses_from_spec("gait:3")
    a = simulate(machine, truth, targets, seed=1)
    b = simulate(machine, truth, targets, seed=1)
    c = simulate(machine, truth, targets, seed=2)
    np.testing.assert_array_equal(a.rows["attitudes"], b.rows["attitudes"])
    assert np.abs(a.rows["attitudes"] - c.rows["attitudes"]).max() > 0
    # displacement noise goes into the recorded module displacements
    d = a.rows["modules_mm"] - a.commanded_mm
    assert 0 < np.abs(d).max() < 0.01


def test_bad_simulation_options(machine, truth):
    targets = poses_from_spec("gait:3")
    with pytest.raises(InputError, match="^noise_deg must be"):
        simulate(machine, truth, targets, noise_deg=-1)
    with pytest.raises(InputError, match="^noise_mm must be"):
        simulate(machine, truth, targets, noise_mm=math.nan)
    with pytest.raises(InputError, match="^repeats must be"):
        simulate(machine, truth, targets, repeats=0)
