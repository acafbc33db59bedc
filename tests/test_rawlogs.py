"""Tests for hipcal.rawlogs: the raw-log simulator and the bundled raw-log example."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hipcal.csvio import read_table
from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.model import read_model
from hipcal.motion import gait_attitudes
from hipcal.params import ErrorParameters
from hipcal.rawlogs import (
    RAW_EXAMPLE,
    raw_example,
    raw_example_path,
    read_imu_log,
    read_transducer_log,
    simulate_raw_logs,
    write_raw_example,
    write_raw_logs,
)
from hipcal.simulate import random_errors
from hipcal.transforms import euler_from_matrices, matrices_from_euler, rotation_log

M = default_machine()


@pytest.fixture(scope="module")
def example():
    return raw_example()


def _columns(path: Path) -> dict[str, np.ndarray]:
    table = read_table(path)
    return {h: table.column(h) for h in table.header}


# ----------------------------------------------------------------------------- bundled example


def test_bundled_files_equal_regenerated(tmp_path: Path) -> None:
    paths = write_raw_example(tmp_path)
    for name in ("transducers", "1", "2"):
        new, old = _columns(paths[name]), _columns(raw_example_path(name))
        assert list(new) == list(old), name
        for col in new:
            # Numerically (last printed digit may differ between kinematics backends).
            np.testing.assert_allclose(new[col], old[col], rtol=0, atol=2e-6, err_msg=col)
    new_truth, old_truth = read_model(paths["truth"]), read_model(raw_example_path("truth"))
    assert new_truth.errors.names == old_truth.errors.names
    np.testing.assert_allclose(new_truth.errors.values, old_truth.errors.values, atol=1e-12)
    assert new_truth.simulation == old_truth.simulation


def test_bundled_example_is_small_and_documented() -> None:
    folder = raw_example_path().parent
    assert sum(p.stat().st_size for p in folder.iterdir()) < 2_000_000
    note = (folder / "README.md").read_text(encoding="utf-8")
    for text in ("4.0", "6.5", "18.0", "-9.5", "0.4"):
        assert text in note
    with pytest.raises(InputError, match="raw example file"):
        raw_example_path("imu3")


def test_example_injected_values(example) -> None:
    s = example.settings
    assert s["latency_ms"] == {"1": 4.0, "2": 6.5}
    assert s["clock_offset_ms"] == {"1": 18.0, "2": -9.5}
    assert s["apparent_shift_ms"] == {"1": 22.0, "2": -3.0}
    assert s["imu_format"] == {"1": "quaternion", "2": "euler"}
    assert len(s["outliers"]) == 1 and s["outliers"][0]["imu"] == 1
    assert {2500, 2501, 2502, 2503, 2504} <= set(s["dropped"]["transducers"])
    n_tr = int(round((RAW_EXAMPLE["cycles"] + 0.2) * 1000))
    assert example.t_s.size == n_tr - len(s["dropped"]["transducers"])
    assert example.imus[1].t_s.size == 1040 - len(s["dropped"]["1"])
    assert example.imus[2].t_s.size == 780 - len(s["dropped"]["2"])
    json.dumps(s)  # JSON-ready
    q = example.imus[1].quaternions
    flipped = set(s["sign_flips"]["1"]) - set(s["dropped"]["1"])  # indices before dropping
    assert q is not None and (q[:, 0] < 0).sum() == len(flipped) > 300


# ----------------------------------------------------------------------------- timing model


def test_imu_reading_is_the_attitude_of_t_minus_offset_minus_latency() -> None:
    errors = random_errors(M, 5)
    tau, off, lead = 0.004, 0.012, 0.1
    raw = simulate_raw_logs(M, errors, cycles=1.0, lead_s=lead, imu_rate_hz=100.0,
                            latency_ms=tau * 1e3, clock_offset_ms=off * 1e3, noise_deg=0.0,
                            noise_mm=0.0, mount_deg={1: (1.0, -0.5, 0.3)},
                            heading_deg={1: 40.0, 2: -20.0}, imu_format="euler")
    for j in (1, 2):
        log = raw.imus[j]
        t_law = log.t_s - off - tau - lead  # law time of what the reading shows
        cmd = inverse_kinematics(M, None, gait_attitudes(t_law), platform=1).modules
        att = forward_kinematics(M, errors, cmd, platform=j).attitudes
        mount = Rotation.from_euler("ZYX", [0.3, -0.5, 1.0] if j == 1 else [0, 0, 0],
                                    degrees=True).as_matrix()
        heading = Rotation.from_euler("z", 40.0 if j == 1 else -20.0, degrees=True).as_matrix()
        expected = euler_from_matrices(heading @ matrices_from_euler(att) @ mount)
        err = np.linalg.norm(rotation_log(log.attitudes, expected), axis=1)
        assert err.max() < 1e-9
    # The transducers show the commands at their own time stamps.
    cmd = inverse_kinematics(M, None, gait_attitudes(raw.t_s - lead), platform=1).modules
    np.testing.assert_allclose(raw.modules_mm, cmd, atol=1e-9)


def test_command_velocities_are_the_time_derivative() -> None:
    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), cycles=0.1, noise_mm=0.0)
    t = np.linspace(0.1, 0.5, 9)
    pos, vel = raw.commands(t)
    h = 1e-5
    fd = (raw.commands(t + h)[0] - raw.commands(t - h)[0]) / (2 * h)
    np.testing.assert_allclose(vel, fd, atol=1e-3)
    assert np.abs(vel).max() > 50.0  # the gait moves the modules at ~100 mm/s


def test_noise_drops_outliers_and_flips() -> None:
    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), cycles=1.0, imu_rate_hz=(200.0, 100.0),
                            noise_deg=0.0, noise_mm=0.0, platforms=(1, 2),
                            dropped={"transducers": [0, 5, 6], 1: 0.05, 2: [3]},
                            outliers=[(2, 10, 0.5)], sign_flips={1: [1, 2]})
    clean = simulate_raw_logs(M, ErrorParameters.zeros(2), cycles=1.0,
                              imu_rate_hz=(200.0, 100.0), noise_deg=0.0, noise_mm=0.0)
    assert raw.t_s.size == 1200 - 3 and 5 not in np.round(raw.t_s * 1000)
    assert raw.imus[1].t_s.size == 240 - 12
    assert raw.settings["dropped"]["2"] == [3]
    i = int(np.flatnonzero(np.isclose(raw.imus[2].t_s, 0.1))[0])
    np.testing.assert_allclose(raw.imus[2].attitudes[i] - clean.imus[2].attitudes[10],
                               math.radians(0.5), atol=1e-12)
    q = raw.imus[1].quaternions
    assert q[1, 0] < 0 and q[2, 0] < 0 and (q[3:, 0] >= 0).all()
    # -q is the same rotation as the attitude
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(r, matrices_from_euler(raw.imus[1].attitudes), atol=1e-12)


def test_one_platform_and_callable_law(tmp_path: Path) -> None:
    def still(t: np.ndarray) -> np.ndarray:
        return np.tile(np.deg2rad([1.0, -2.0, 5.0]), (np.size(t), 1))

    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), law=still, cycles=0.5, platforms=[2],
                            imu_format="euler", noise_deg=0.0)
    assert list(raw.imus) == [2] and raw.settings["law"] == "still"
    np.testing.assert_allclose(raw.commands(np.array([0.2]))[1], 0.0, atol=1e-6)
    paths = write_raw_logs(raw, tmp_path, truth=False)
    assert sorted(paths) == ["2", "transducers"]
    assert read_table(paths["2"]).header == ("t_s", "alpha_deg", "beta_deg", "gamma_deg")


@pytest.mark.parametrize("kwargs, pattern", [
    ({"law": "walk"}, "unknown gait law"),
    ({"imu_format": "matrix"}, "imu_format of IMU 1 must be one of"),
    ({"imu_rate_hz": -1.0}, "imu_rate_hz must be > 0"),
    ({"latency_ms": {1: 4.0}}, "latency_ms: no value for IMU 2"),
    ({"clock_offset_ms": (1.0, 2.0, 3.0)}, "3 values for 2 IMU"),
    ({"dropped": 1.0}, "fraction must be below 1"),
    ({"dropped": {1: [5000]}}, "index out of range"),
    ({"outliers": [(1, 10**6, 1.0)]}, "outlier sample"),
    ({"platforms": (3,)}, "platforms must be among"),
    ({"cycles": float("nan")}, "cycles must be > 0"),
    ({"cycles": 1e6}, "more than 10000000 samples"),
])
def test_option_errors(kwargs: dict, pattern: str) -> None:
    with pytest.raises(InputError, match=pattern):
        simulate_raw_logs(M, ErrorParameters.zeros(2), **{"cycles": 0.2, **kwargs})


# ----------------------------------------------------------------------------- reading


def test_read_logs_back(tmp_path: Path) -> None:
    kw = dict(cycles=0.5, imu_rate_hz=100.0, noise_deg=0.0, heading_deg=170.0,
              dropped={"transducers": [100, 101], 1: [7]}, sign_flips={1: 0.5})
    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), imu_format="quaternion", **kw)
    raw_e = simulate_raw_logs(M, ErrorParameters.zeros(2), imu_format="euler", **kw)
    (tmp_path / "q").mkdir()
    (tmp_path / "e").mkdir()
    paths, paths_e = write_raw_logs(raw, tmp_path / "q"), write_raw_logs(raw_e, tmp_path / "e")
    tr = read_transducer_log(paths["transducers"])
    np.testing.assert_allclose(tr.values, raw.modules_mm, atol=5e-7)
    assert tr.period_s == pytest.approx(0.001) and tr.gaps == ((0.099, 2),) and tr.dropped == 2
    q, e = read_imu_log(paths["1"]), read_imu_log(read_table(paths_e["1"]))
    assert q.gaps == ((0.06, 1),) and q.notes == () and q.period_s == pytest.approx(0.01)
    # gamma near 180 deg (heading 170): compare rotations, not angles
    for log in (q, e):
        assert np.linalg.norm(rotation_log(log.values, raw.imus[1].attitudes), axis=1).max() \
            < 1e-8
