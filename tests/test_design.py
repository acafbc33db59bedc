"""A calibration design and its noise-free dataset (issue 9: one way to build it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.data import dataset_from_arrays
from hipcal.design import (
    PLAN_SENSORS,
    REFERENCE_SIGMA_DEG,
    Design,
    check_noise,
    check_sensor,
    check_settings,
    design_dataset,
    design_from_dataset,
    design_from_poses,
    home_pose,
    nominal_platform_attitudes,
    sensor_part,
    simulated_sensor,
)
from hipcal.errors import InputError
from hipcal.identify import identifiability
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.params import ErrorParameters
from hipcal.simulate import random_errors, simulate


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def targets():
    return poses_from_spec("random:12", seed=4)


def test_design_from_poses_commands_the_nominal_ik(machine, targets):
    d = design_from_poses(machine, targets, noise_deg=0.003)
    assert d.groups == 12 and d.repeats == 1 and d.sensor == "ideal" and d.reference is None
    ik = inverse_kinematics(machine, None, targets, platform=1)
    assert np.array_equal(d.modules, ik.modules)
    assert np.array_equal(d.targets, targets)
    assert np.array_equal(d.platform_attitudes[:, 0], targets)
    fk = forward_kinematics(machine, None, ik.modules, platform=2, guess=targets)
    assert np.array_equal(d.platform_attitudes[:, 1], fk.attitudes)
    # The same design from its module displacements.
    m = design_from_poses(machine, d.modules, modules=True, noise_deg=0.003)
    assert np.allclose(m.targets, targets, atol=1e-9)
    assert np.allclose(m.platform_attitudes, d.platform_attitudes, atol=1e-9)


def test_design_noise_is_that_of_a_group_mean():
    d = Design(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 2, 3)), noise_deg=0.004,
               repeats=4)
    assert d.noise == pytest.approx(math.radians(0.002), rel=1e-15)


def test_design_from_poses_rejects_bad_poses(machine):
    with pytest.raises(InputError, match="a design is"):
        design_from_poses(machine, np.zeros((2, 4)), noise_deg=0.003)
    with pytest.raises(InputError, match="finite"):
        design_from_poses(machine, [[0.0, np.nan, 0.0]], noise_deg=0.003)
    with pytest.raises(InputError, match="target pose 2"):
        design_from_poses(machine, [[0.0, 0.0, 0.0], [0.0, 0.0, math.radians(85)]],
                          noise_deg=0.003, what="target pose")


def test_design_dataset_is_the_noise_free_simulation(machine, targets):
    """The dataset hipcal used to simulate with zero noise, up to FK round-off."""
    ds = design_dataset(machine, design_from_poses(machine, targets, noise_deg=0.003))
    sim = simulate(machine, ErrorParameters.zeros(), targets, noise_deg=0, noise_mm=0).dataset
    assert ds.n_groups == 12 and ds.measured.all() and not ds.reference.any()
    assert not ds.has_run and ds.source == "<design>"
    assert np.array_equal(ds.modules_mm, sim.modules_mm)
    assert np.allclose(ds.attitudes, sim.attitudes, atol=1e-10)
    a, b = identifiability(machine, ds), identifiability(machine, sim)
    assert a.rank == b.rank
    assert a.condition == pytest.approx(b.condition, rel=1e-6)


def test_design_dataset_reference_rows_and_runs(machine, targets):
    d = design_from_poses(machine, targets, noise_deg=0.003, sensor="imu", reference="home")
    ds = design_dataset(machine, d)
    P = machine.n_platforms
    assert ds.n_groups == 12 + P
    assert ds.reference.tolist() == [False] * 12 + [True] * P
    assert np.all(np.isnan(ds.sigma[:12]))
    assert np.allclose(ds.sigma[12:], math.radians(REFERENCE_SIGMA_DEG))
    # One platform pinned per reference row, at home.
    modules, home, ok = home_pose(machine)
    assert ok
    for j in range(P):
        assert ds.measured[12 + j].tolist() == [k == j for k in range(P)]
        assert np.array_equal(ds.attitudes[12 + j, j], home[0, j])
        assert np.array_equal(ds.modules_mm[12 + j], modules[0])
    assert ds.has_run and (ds.run == 1).all()
    # Ideal sensors and no reference rows: no run column.
    ds = design_dataset(machine, design_from_poses(machine, targets, noise_deg=0.003))
    assert not ds.has_run


def test_nominal_platform_attitudes_marks_unreachable_rows(machine, targets):
    mods = inverse_kinematics(machine, None, targets[:3], platform=1).modules.copy()
    mods[1] = np.nan
    att, ok = nominal_platform_attitudes(machine, mods, targets[:3])
    assert ok.tolist() == [True, False, True]
    assert np.isnan(att[1]).all() and np.isfinite(att[[0, 2]]).all()


def test_design_from_dataset_keeps_the_rows_and_replaces_the_attitudes(machine, targets):
    sim = simulate(machine, random_errors(machine, seed=3), targets, repeats=3, seed=9,
                   platforms=(1,), runs=2, reference="home")
    d = design_from_dataset(machine, sim.dataset, noise_deg=0.003, sensor="imu")
    assert d.rows is sim.dataset and d.reference == "rows" and d.repeats == 1
    ds = design_dataset(machine, d)
    for name in ("group", "modules_mm", "counts", "run", "reference", "sigma", "repeats"):
        assert np.array_equal(getattr(ds, name), getattr(sim.dataset, name), equal_nan=True)
    assert np.array_equal(ds.measured, sim.dataset.measured)
    sel = sim.dataset.measured[:, 0]
    fk = forward_kinematics(machine, None, sim.dataset.modules_mm[sel], platform=1)
    assert np.array_equal(ds.attitudes[sel, 0], fk.attitudes)
    assert np.isnan(ds.attitudes[~sim.dataset.measured]).all()


def test_design_from_dataset_rejects_bad_input(machine, targets):
    ds = simulate(machine, ErrorParameters.zeros(), targets[:3], seed=1).dataset
    with pytest.raises(InputError, match="^noise_deg"):
        design_from_dataset(machine, ds, noise_deg=0.0)
    with pytest.raises(InputError, match="^sensor"):
        design_from_dataset(machine, ds, noise_deg=0.003, sensor="laser")
    one = dataset_from_arrays(modules_mm=ds.modules_mm, attitudes=ds.attitudes[:, 0])
    with pytest.raises(InputError, match="1 platform"):
        design_from_dataset(machine, one, noise_deg=0.003)
    far = dataset_from_arrays(modules_mm=ds.modules_mm + [[0.0, 0.0, 0.0], [500.0, 0, 0],
                                                          [0.0, 0.0, 0.0]],
                              attitudes=ds.attitudes)
    with pytest.raises(InputError, match="group 2"):     # the data, not the solver
        design_from_dataset(machine, far, noise_deg=0.003)


def test_settings_checks():
    assert check_noise(1, 2) == (1.0, 2)
    with pytest.raises(InputError, match="^noise_deg"):
        check_noise(math.nan, 1)
    with pytest.raises(InputError, match="^repeats"):
        check_noise(0.003, 1.5)
    for s in PLAN_SENSORS:
        check_sensor(s, "home")
    check_sensor("imu+drift", planned=False)
    with pytest.raises(InputError, match="cannot be planned"):
        check_sensor("imu+drift")
    with pytest.raises(InputError, match="^sensor must be one of"):
        check_sensor("laser", planned=False)
    with pytest.raises(InputError, match="^reference"):
        check_sensor("imu", "fixture")
    assert check_settings(2, 1, "imu", "home") == (2.0, 1)
    with pytest.raises(InputError, match="cannot be planned"):
        check_settings(0.003, 1, "imu+drift", None)


def test_sensor_part(machine, targets):
    ds = design_dataset(machine, design_from_poses(machine, targets, noise_deg=0.003,
                                                   sensor="imu+tilt"))
    layout = sensor_part("imu+tilt", ds)
    assert "heading_p1_run1" in layout.names and "tilt_x" in layout.names
    assert sensor_part("ideal", ds).size == 0
    assert simulated_sensor("ideal") == {"imu_mount_deg": 0.0, "runs": None,
                                         "base_tilt_deg": 0.0}
    imu = simulated_sensor("imu+tilt")
    assert imu["runs"] == 1 and imu["imu_mount_deg"] > 0 and imu["base_tilt_deg"] > 0
