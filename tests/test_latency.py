"""IMU latency (SPEC §12, issue 12): attitude rates from the module velocities, the
``imu+latency`` sensor model, dynamic simulation, and the must-show campaign.

The campaign (issue 12 "Must show"): the gait sampled 10 times per 1 Hz cycle, 5
cycles, 1 deg IMU mounts, a random heading per IMU, one home reference row per
platform, IMU latencies 4 and 6.5 ms.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hipcal.calibrate import calibrate
from hipcal.cli import main
from hipcal.compensate import command_modules
from hipcal.data import read_dataset
from hipcal.errors import InputError
from hipcal.estimators import estimate
from hipcal.identify import attitude_residuals
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.latency import attitude_rates
from hipcal.machine import default_machine
from hipcal.model import Model, model_from_dict, model_json
from hipcal.motion import gait_attitudes, poses_from_spec
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import sensor_layout
from hipcal.simulate import random_errors, simulate

LATENCY_MS = (4.0, 6.5)
CAMPAIGN = dict(repeats=5, imu_mount_deg=1.0, runs=1, reference="home", dynamic=True)
SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _campaign(machine, seed, latency_ms=LATENCY_MS):
    return simulate(machine, random_errors(machine, seed), poses_from_spec("gait:10"),
                    seed=seed, latency_ms=latency_ms, **CAMPAIGN)


@pytest.fixture(scope="module")
def dynamic(machine):
    return _campaign(machine, 1)


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


# ----------------------------------------------------------------------------------------
# attitude rates


def test_attitude_rates_are_fk_along_the_velocities(machine, dynamic):
    """(K, P, 3) Euler rates equal d/dt FK(L + t v) at t = 0 (central differences)."""
    ds, errors = dynamic.dataset, dynamic.truth.errors
    rates = attitude_rates(machine, errors, ds)
    assert rates.shape == (ds.n_groups, 2, 3)
    moving = np.any(ds.velocities_mm_s != 0, axis=1)
    for j in range(2):
        sel = ds.measured[:, j] & moving
        h = 1e-5

        def fk(t, j=j, sel=sel):
            return forward_kinematics(machine, errors, ds.modules_mm[sel]
                                      + t * ds.velocities_mm_s[sel], platform=j + 1).attitudes

        fd = _fd(fk, 0.0, h)
        assert np.abs(fd).max() > 1.0                      # the gait moves, rad/s
        np.testing.assert_allclose(rates[sel, j], fd, atol=1e-6 * np.abs(fd).max())
    # Reference rows: at rest (zeros); the other platform's cells: not measured (NaN).
    ref = ds.reference
    assert np.all(rates[ref & ds.measured[:, 0], 0] == 0)
    assert np.isnan(rates[ref & ~ds.measured[:, 1], 1]).all()


def test_attitude_rates_are_zero_without_velocities(machine):
    sim = simulate(machine, random_errors(machine, 2), poses_from_spec("gait:6"), seed=2)
    rates = attitude_rates(machine, None, sim.dataset)
    assert not sim.dataset.has_velocities
    assert np.all(rates == 0)


# ----------------------------------------------------------------------------------------
# the sensor model


def test_latency_jacobian_against_finite_differences(machine, dynamic):
    """Sensor columns (latencies included) exact; machine columns within 5 %: the latency
    term's dependence on the machine errors (tau d(theta_dot)/d(eps)) is left out of the
    Jacobian; it is second order (measured ~2 % of the column here). At zero latency
    the machine columns are exact (to the central-difference truncation at residuals of
    up to pi: the sensor values here are not the truth's)."""
    ds, err = dynamic.dataset, dynamic.truth.errors
    lay = sensor_layout("imu+latency", ds)
    assert [n for n in lay.names if n.startswith("latency")] == ["latency_p1", "latency_p2"]
    assert [lay.units[k] for k, n in enumerate(lay.names) if n.startswith("latency")] == \
        ["ms", "ms"]
    sv = 0.01 * np.random.default_rng(0).standard_normal(lay.size)
    lat = [k for k, n in enumerate(lay.names) if n.startswith("latency")]
    sv[lat] = np.array(LATENCY_MS) * 1e-3
    res = attitude_residuals(machine, err, ds, sensor=lay, sensor_values=sv)

    def r(errors, values):
        return attitude_residuals(machine, errors, ds, sensor=lay, sensor_values=values,
                                  jacobian=False).r

    for k in range(lay.size):
        e = np.eye(lay.size)[k]
        fd = _fd(lambda t, e=e: r(err, sv + t * e), 0.0, 1e-7)
        np.testing.assert_allclose(res.jac_sensor[:, k], fd, atol=1e-6 * np.abs(fd).max())
    for values, tol in ((sv, 0.05), (np.where(np.isin(np.arange(lay.size), lat), 0.0, sv),
                                     2e-4)):
        jac = attitude_residuals(machine, err, ds, sensor=lay, sensor_values=values).jac
        sp = prior_std(machine, err.names)      # steps of 1 % of the prior, as test_identify
        for k in (0, 5, 17, 40, 70, 100):
            e = np.eye(len(err.names))[k]
            fd = _fd(lambda t, e=e, values=values: r(
                ErrorParameters(err.names, err.values + t * e), values), 0.0, 1e-2 * sp[k])
            assert np.abs(jac[:, k] - fd).max() <= tol * np.abs(fd).max(), (k, tol)


def test_latency_refused_without_velocities(machine):
    sim = simulate(machine, random_errors(machine, 3), poses_from_spec("gait:6"), seed=3,
                   imu_mount_deg=1.0, runs=1, reference="home")
    with pytest.raises(InputError, match="no module velocities in the dataset: latency "
                                         "undetermined.*--sensor imu"):
        sensor_layout("imu+latency", sim.dataset)


def test_drift_and_latency_together(dynamic):
    """imu+drift+latency on dynamic data (t_s from the cycles): both kinds of parameter."""
    names = sensor_layout("imu+drift+latency", dynamic.dataset).names
    assert {"latency_p1", "latency_p2", "drift_p1_run1", "drift_p2_run1"} <= set(names)


def test_model_file_keeps_the_latencies(machine):
    sensor = {"latency_ms": {"1": 4.0, "2": 6.5}, "latency_std_ms": {"1": 0.05, "2": 0.04}}
    text = model_json(Model(machine, Model.nominal(machine).errors, sensor=sensor))
    d = json.loads(text)
    assert d["sensor"] == sensor
    assert model_from_dict(d).sensor == sensor
    assert "sensor" not in json.loads(model_json(Model.nominal(machine)))
    with pytest.raises(InputError, match='"sensor" must be an object'):
        model_from_dict(dict(d, sensor=[1]))


# ----------------------------------------------------------------------------------------
# dynamic simulation


def test_dynamic_simulation_rows(machine, dynamic):
    """Groups = the 10 phases (+ 2 reference rows), repeats = cycles at 1 s, velocities
    = the commanded IK rate; the IMU readings differ from the latency-free run by about
    tau times the rate."""
    ds = dynamic.dataset
    assert ds.n_groups == 12 and ds.has_velocities
    t = np.asarray(dynamic.rows["t_s"])
    np.testing.assert_allclose(t[:5], [0.0, 1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(t[5], 0.1)
    assert np.all(ds.velocities_mm_s[ds.reference] == 0)
    assert dynamic.settings["dynamic"]["latency_ms"] == {"1": 4.0, "2": 6.5}
    # velocity = d/dt of the nominal IK along the gait
    ph = np.arange(10) / 10
    h = 1e-6
    v = (inverse_kinematics(machine, None, gait_attitudes(ph + h)).modules
         - inverse_kinematics(machine, None, gait_attitudes(ph - h)).modules) / (2 * h)
    np.testing.assert_allclose(ds.velocities_mm_s[:10], v, rtol=1e-6, atol=1e-4)
    zero = _campaign(machine, 1, latency_ms=None)
    shift = np.rad2deg(ds.attitudes[:10] - zero.dataset.attitudes[:10])
    rate = np.rad2deg(attitude_rates(machine, dynamic.truth.errors, ds)[:10])
    for j, tau in enumerate(LATENCY_MS):
        np.testing.assert_allclose(shift[:, j, 2], -1e-3 * tau * rate[:, j, 2], atol=0.03)


def test_latency_needs_a_dynamic_gait_run(machine):
    err = random_errors(machine, 1)
    with pytest.raises(InputError, match="at rest"):
        simulate(machine, err, poses_from_spec("gait:10"), latency_ms=4.0)
    with pytest.raises(InputError, match="gait:K"):
        simulate(machine, err, poses_from_spec("random:5"), dynamic=True)
    with pytest.raises(InputError, match="latencies"):
        simulate(machine, err, poses_from_spec("gait:10"), dynamic=True, latency_ms=(1, 2, 3))


def test_cli_simulate_dynamic(tmp_path, capsys):
    out = tmp_path / "d.csv"
    args = ["simulate", "--random-errors", "--poses", "gait:4", "--repeats", "2",
            "--dynamic", "--latency-ms", "4,6.5", "-o", str(out)]
    assert main(args) == 0
    ds = read_dataset(out)
    assert ds.has_velocities and ds.n_groups == 4
    truth = json.loads((tmp_path / "d-truth.json").read_text())
    assert truth["simulation"]["dynamic"]["latency_ms"] == {"1": 4.0, "2": 6.5}
    capsys.readouterr()
    assert main([a for a in args if a != "--dynamic"]) == 2
    assert "dynamic run" in capsys.readouterr().err
    assert main(args[:-4] + ["--latency-ms", "4ms", "-o", str(out)]) == 2
    assert "--latency-ms" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------
# must show (issue 12)


def _compensated_worst(machine, truth, errors):
    """Worst-axis RMS (deg) per platform of the TRUE machine along the gait (100 samples)
    under the compensated commands of the model ``errors`` (each platform corrected)."""
    test = gait_attitudes(np.arange(100) / 100)
    out = []
    for p in (1, 2):
        cmd = command_modules(machine, errors, test, platform=p)
        fk = forward_kinematics(machine, truth, cmd.modules, platform=p, guess=test)
        d = np.rad2deg((fk.attitudes - test + np.pi) % (2 * np.pi) - np.pi)
        out.append(np.sqrt(np.mean(d ** 2, axis=0)).max())
    return np.array(out)


@pytest.fixture(scope="module")
def must_show(machine):
    out = {}
    for seed in SEEDS:
        lat, zero = _campaign(machine, seed), _campaign(machine, seed, latency_ms=None)
        truth = lat.truth.errors
        fits = {"latency": estimate(machine, lat.dataset, sensor="imu+latency"),
                "latency/imu": estimate(machine, lat.dataset, sensor="imu"),
                "zero/imu": estimate(machine, zero.dataset, sensor="imu")}
        out[seed] = {k: (e, _compensated_worst(machine, truth, e.errors))
                     for k, e in fits.items()}
    return out


def test_latencies_recovered_within_0_2_ms(must_show):
    for seed, row in must_show.items():
        est = row["latency"][0]
        d = est.sensor_dict()
        std = dict(zip(est.sensor.names, est.sensor_std, strict=True))
        for j, tau in enumerate(LATENCY_MS):
            got = 1e3 * d[f"latency_p{j + 1}"]
            assert abs(got - tau) < 0.2, (seed, j, got)
            assert 0 < 1e3 * std[f"latency_p{j + 1}"] < 0.1


def test_latency_model_keeps_the_latency_free_accuracy(must_show):
    """True compensated worst-axis RMS along the gait within 1.3x of the same data
    simulated without latency (calibrated with imu); imu on the latency data is at
    least 5x worse."""
    for seed, row in must_show.items():
        with_model, base, without = row["latency"][1], row["zero/imu"][1], \
            row["latency/imu"][1]
        assert np.all(with_model <= 1.3 * base), (seed, with_model, base)
        assert np.all(without >= 5 * base), (seed, without, base)


def test_calibration_prints_and_writes_the_latencies(machine, dynamic):
    cal = calibrate(machine, dynamic.dataset, sensor="imu+latency", compare=())
    lines = [s for s in cal.summary_lines() if s.startswith("IMU ")]
    assert [s.split(":")[0] for s in lines] == ["IMU 1 latency", "IMU 2 latency"]
    assert all(s.endswith(" ms") and "\u00b1" in s for s in lines)
    sensor = cal.model.to_dict()["sensor"]
    assert set(sensor) == {"latency_ms", "latency_std_ms"}
    for j, tau in enumerate(LATENCY_MS):
        assert math.isclose(sensor["latency_ms"][str(j + 1)], tau, abs_tol=0.2)


def test_delay_rotations_are_the_rotation_exponential():
    from scipy.spatial.transform import Rotation

    from hipcal.latency import delay_rotations

    omega = np.array([[0.0, 0.0, 0.0], [1e-8, 0.0, 2e-8], [0.3, -2.0, 2.4]])
    np.testing.assert_allclose(delay_rotations(0.0065, omega),
                               Rotation.from_rotvec(-0.0065 * omega).as_matrix(), atol=1e-15)
    assert np.isnan(delay_rotations(math.nan, omega[2:])).all()


# ----------------------------------------------------------------------------------------
# hipcal plan: what the dynamic protocol costs


def test_predict_dynamic_gait_samples(machine):
    """The paper's design on the run: latency determined to ~0.05 ms (as the fits above
    achieve), compensated accuracy along the gait within 10 % of stopping at each pose."""
    from hipcal.predict import predict_dynamic

    cost = predict_dynamic(machine, poses_from_spec("gait:10"), repeats=5, reference="home")
    assert cost.static.sensor == "imu" and cost.dynamic.sensor == "imu+latency"
    assert np.all((cost.latency_std_ms > 0.02) & (cost.latency_std_ms < 0.1))
    d, s = (c["gait:100"].compensated_rms_deg for c in (cost.dynamic, cost.static))
    assert np.all(d >= s - 1e-12) and np.all(d <= 1.1 * s)
    assert "--static" in cost.summary_lines()[0]
    with pytest.raises(InputError, match="not samples of the gait"):
        predict_dynamic(machine, poses_from_spec("random:5"))


def test_cli_plan_on_a_gait_pool_says_what_the_run_costs(tmp_path, capsys):
    args = ["plan", "--pool", "gait:20", "--groups", "4", "--sensor", "imu", "-o",
            str(tmp_path / "p.csv")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "measured on the run (1 Hz, latency per IMU estimated to +/- " in out
    assert main(args + ["--static"]) == 0
    out = capsys.readouterr().out
    assert "measured on the run" not in out and "latency does not matter" in out
