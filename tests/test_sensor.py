"""Attitude sensor model (SPEC §7.7, issue 6): IMU mount, per-run heading, drift, base tilt
and reference rows, through residuals, identifiability, estimation, calibration and
simulation.

Every dataset is simulated (seeded). The simulations and fits that several tests use
are module-scoped fixtures. Angles in the library are rad; ``Simulation.settings
["sensor"]`` and the truth file hold deg (deg/s for drift).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hipcal.backend import compiled_kernels
from hipcal.calibrate import calibrate
from hipcal.compensate import command_modules
from hipcal.data import read_dataset
from hipcal.errors import InputError
from hipcal.estimators import estimate, frame_uncertainty
from hipcal.identify import attitude_residuals, identifiability
from hipcal.kinematics import forward_kinematics
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.params import prior_std
from hipcal.sensor import (
    IDEAL_SENSOR_NOTE,
    SENSOR_MODELS,
    default_sensor,
    register_sensor_model,
    sensor_layout,
    sensor_model,
)
from hipcal.simulate import random_errors, simulate, write_simulation
from hipcal.validate import predict_attitudes

#: Issue 6 "Must show": held-out compensated RMS per axis (alpha, beta, gamma), deg.
BOUNDS_DEG = {"gait:10": (0.045, 0.04, 0.07), "random:50": (0.035, 0.03, 0.03)}
SEEDS = (1, 2, 3)
#: The issue's campaign: 1 deg mount per IMU, two runs with random headings, one home
#: reference row per platform at 0.01 deg, IMU noise 0.003 deg.
CAMPAIGN = dict(imu_mount_deg=1.0, runs=2, reference="home", reference_sigma_deg=0.01,
                noise_deg=0.003)


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _campaign(machine, spec: str, seed: int, **over):
    """The issue's simulated campaign on pose set ``spec`` for machine ``seed``."""
    kw = dict(CAMPAIGN, **over)
    truth = random_errors(machine, seed)
    return simulate(machine, truth, poses_from_spec(spec, seed=seed), seed=seed, **kw)


def _true_deg(sim, name: str) -> float:
    return sim.settings["sensor"][name]


def _z_scores(sim, est, prefix: str) -> dict[str, float]:
    """(estimate - truth) / posterior std for the sensor parameters starting with ``prefix``.

    Compared by parameter name; the estimate is in rad (rad/s), the truth in deg (deg/s).
    Headings are compared modulo 360 deg.
    """
    out = {}
    for k, name in enumerate(est.sensor.names):
        if not name.startswith(prefix):
            continue
        diff = math.degrees(est.sensor_values[k]) - _true_deg(sim, name)
        if name.startswith("heading"):
            diff = (diff + 180.0) % 360.0 - 180.0
        out[name] = diff / math.degrees(est.sensor_std[k])
    assert out, f"no sensor parameter {prefix}* in {est.sensor.names}"
    return out


# ----------------------------------------------------------------------------------------
# Jacobians


@pytest.fixture(scope="module")
def fd_dataset(machine):
    """A small noisy two-run dataset with reference rows, t_s, mount, drift and tilt."""
    truth = random_errors(machine, seed=7)
    targets = np.vstack([poses_from_spec("gait:4"), random_attitudes(4, seed=5)])
    sim = simulate(machine, truth, targets, noise_deg=0.05, repeats=2, seed=3,
                   imu_mount_deg=1.0, runs=2, drift_deg_per_s=0.01, base_tilt_deg=1.0,
                   reference="home")
    assert sim.dataset.t_s is not None and sim.dataset.reference.sum() == 2
    return sim


def _sensor_point(layout, sim, seed: int) -> np.ndarray:
    """A non-zero sensor vector near the simulated truth (rad, rad/s), offset by ~0.5 deg
    (0.005 deg/s) so that the residuals are neither zero nor near the rotation-log's
    branch cut."""
    rng = np.random.default_rng(seed)
    v = np.zeros(layout.size)
    for k, name in enumerate(layout.names):
        truth = sim.settings["sensor"].get(name, 0.0)
        off = 0.005 if name.startswith("drift") else 0.5
        v[k] = math.radians(truth + off * rng.standard_normal())
    assert np.all(v != 0)
    return v


@pytest.mark.parametrize("kind", ["imu+drift", "imu+tilt"])
def test_sensor_jacobian_matches_central_differences(machine, fd_dataset, kind):
    """``jac_sensor`` against central differences of ``.r`` in every sensor parameter.

    The sensor parameters do not enter the FK (the machine is fixed and FK starts from
    home on every call), so the FD of ``.r`` has no solver noise, only rounding.
    Step: 1e-6 rad for angles (5.7e-5 deg), and for the drift 1e-6 rad divided by the
    largest t_s, so that every step moves a heading by at most 1e-6 rad. Truncation
    is O(h^2) relative (~1e-12 for rotations of unit curvature); rounding of r
    (|r| <~ 1e3, eps ~ 2e-16) adds ~1e-7 absolute against columns of ~1e3 per rad, so
    1e-6 relative per column has a wide margin and still catches any wrong sign,
    frame (left vs right perturbation) or factor.
    """
    ds = fd_dataset.dataset
    layout = sensor_layout(kind, ds)
    names = set(layout.names)
    assert {"mount_x_p1", "mount_z_p2", "heading_p1_run2", "heading_p2_run1"} <= names
    if kind == "imu+drift":
        assert {"drift_p1_run1", "drift_p2_run2"} <= names
    else:
        assert {"tilt_x", "tilt_y"} <= names
    at = random_errors(machine, seed=8)
    v = _sensor_point(layout, fd_dataset, seed=11)
    res = attitude_residuals(machine, at, ds, sensor=layout, sensor_values=v)
    js = res.jac_sensor
    assert js.shape == (res.r.size, layout.size)
    tmax = float(np.max(ds.t_s))
    fd = np.empty_like(js)
    for k, name in enumerate(layout.names):
        h = 1e-6 / tmax if name.startswith("drift") else 1e-6
        vp, vm = v.copy(), v.copy()
        vp[k] += h
        vm[k] -= h
        rp = attitude_residuals(machine, at, ds, jacobian=False, sensor=layout,
                                sensor_values=vp).r
        rm = attitude_residuals(machine, at, ds, jacobian=False, sensor=layout,
                                sensor_values=vm).r
        fd[:, k] = (rp - rm) / (2 * h)
    col = np.linalg.norm(fd, axis=0)
    err = np.linalg.norm(fd - js, axis=0)
    assert np.all(col > 0), [n for n, c in zip(layout.names, col, strict=True) if c == 0]
    bad = [(n, float(e / c)) for n, e, c in zip(layout.names, err, col, strict=True)
           if e > 1e-6 * c]
    assert not bad, bad
    # Reference rows carry no mount, heading, drift or tilt.
    ref_rows = ds.reference[res.rows[:, 0]]
    assert ref_rows.sum() == 6 and np.all(js[ref_rows] == 0)


def test_machine_jacobian_with_sensor_matches_central_differences(machine, fd_dataset):
    """``.jac`` (machine part) with the sensor applied, against central differences.

    Spot check of 15 columns: the 10 strongest and 5 drawn at random among the columns
    with a first-order effect. Step 1 % of the prior std (5e-3 mm, 3.5e-5 rad), as for
    the ideal-sensor Jacobian: truncation O(h^2) relative (~1e-8), FK Newton noise
    (~1e-12 rad against residual scales of 1e-3 rad) ~1e-7 / h absolute; the bound
    1e-5 relative per column sits well above both and well below any error in how the
    mount rotation maps the platform's body rates.
    """
    ds = fd_dataset.dataset
    layout = sensor_layout("imu+tilt", ds)
    at = random_errors(machine, seed=8)
    v = _sensor_point(layout, fd_dataset, seed=12)
    res = attitude_residuals(machine, at, ds, sensor=layout, sensor_values=v)
    sp = prior_std(machine)
    js = res.jac * sp
    col = np.linalg.norm(js, axis=0)
    strong = list(np.argsort(-col)[:10])
    rng = np.random.default_rng(4)
    rest = [k for k in np.flatnonzero(col > 1e-6 * col.max()) if k not in strong]
    picks = strong + list(rng.choice(rest, 5, replace=False))
    for k in picks:
        h = 1e-2 * sp[k]
        vals = at.values.copy()
        vals[k] += h
        rp = attitude_residuals(machine, at.with_values(vals), ds, jacobian=False,
                                sensor=layout, sensor_values=v).r
        vals[k] -= 2 * h
        rm = attitude_residuals(machine, at.with_values(vals), ds, jacobian=False,
                                sensor=layout, sensor_values=v).r
        fd = (rp - rm) / (2 * h) * sp[k]
        err = np.linalg.norm(fd - js[:, k])
        assert err <= 1e-5 * col[k] + 1e-9 * col.max(), (at.names[k], err / col[k])


def test_residuals_vanish_at_the_true_machine_and_sensor(machine):
    """Noise-free simulation and the estimation's sensor model agree on conventions
    (mount Euler order, heading on the left, drift x t_s, tilt Ry Rx): at the true machine
    and the true sensor values every residual is ~0; with the sensor ignored it is not."""
    truth = random_errors(machine, seed=5)
    for kind, extra in (("imu+drift", {"drift_deg_per_s": 0.01}),
                        ("imu+tilt", {"base_tilt_deg": 1.0})):
        sim = simulate(machine, truth, poses_from_spec("gait:6"), noise_deg=0.0,
                       noise_mm=0.0, seed=5, imu_mount_deg=1.0, runs=2, reference="home",
                       **extra)
        ds = sim.dataset
        layout = sensor_layout(kind, ds)
        assert set(layout.names) == set(sim.settings["sensor"])
        v = np.deg2rad([_true_deg(sim, n) for n in layout.names])
        res = attitude_residuals(machine, truth, ds, sensor=layout, sensor_values=v,
                                 jacobian=False)
        # IMU rows, whitened by 0.003 deg: 1e-6 is ~3e-9 deg. The reference rows carry
        # their own noise (reference_sigma_deg, whatever noise_deg is): within 4 sigma.
        imu = ~ds.reference[res.rows[:, 0]]
        assert np.abs(res.r[imu]).max() < 1e-6, kind
        assert np.abs(res.r[~imu]).max() < 4.0, kind
        pred = predict_attitudes(machine, truth, ds, sensor=kind,
                                 sensor_values=dict(zip(layout.names, v, strict=True)))
        ok = ds.measured & ~ds.reference[:, None]
        d = (pred[ok] - ds.attitudes[ok] + np.pi) % (2 * np.pi) - np.pi
        assert np.abs(d).max() < 1e-9, kind
        ideal = attitude_residuals(machine, truth, ds, jacobian=False)
        assert np.abs(ideal.r).max() > 1e3, kind   # headings of degrees, in 0.003 deg units


def test_ideal_sensor_has_no_sensor_jacobian(machine, fd_dataset):
    res = attitude_residuals(machine, random_errors(machine, 8), fd_dataset.dataset)
    assert res.jac_sensor is None
    assert sensor_layout("ideal", fd_dataset.dataset).size == 0


# ----------------------------------------------------------------------------------------
# Must show (issue 6): compensated accuracy of the TRUE machine, imu vs ideal


def _compensated_rms(machine, truth, errors, test):
    """Per-axis RMS (deg) of the true machine's attitude under the compensated commands
    of the model ``errors`` vs the desired ``test`` attitudes, and the number of poses
    that failed (the model cannot reach them, or the true machine cannot reach the
    command).

    Compiled kernels: 12 calls of 200 poses each are 66x cheaper in numba than in numpy
    (26 s of CPU), with the same failures and RMS (the backends agree to ~1e-13 here).
    """
    with compiled_kernels():
        try:
            cmd = command_modules(machine, errors, test, platform=1)
        except InputError:
            return np.full(3, np.inf), test.shape[0]
        fk = forward_kinematics(machine, truth, cmd.modules, platform=1, guess=test)
    d = np.rad2deg((fk.attitudes - test + np.pi) % (2 * np.pi) - np.pi)
    ok = np.isfinite(d).all(axis=1)
    rms = np.sqrt(np.mean(d[ok] ** 2, axis=0)) if ok.any() else np.full(3, np.inf)
    return rms, int((~ok).sum())


@pytest.fixture(scope="module")
def must_show(machine):
    """Per (pose set, seed): the simulation, both estimates and compensated RMS."""
    out = {}
    for spec in BOUNDS_DEG:
        for seed in SEEDS:
            sim = _campaign(machine, spec, seed)
            test = random_attitudes(200, seed=1000 + seed)
            row = {"sim": sim}
            for kind in ("imu", "ideal"):
                est = estimate(machine, sim.dataset, sensor=kind)
                rms, failed = _compensated_rms(machine, sim.truth.errors, est.errors, test)
                row[kind] = (est, rms, failed)
            out[spec, seed] = row
    return out


@pytest.mark.slow
@pytest.mark.parametrize("spec", list(BOUNDS_DEG))
def test_imu_model_compensates_the_true_machine(must_show, spec):
    """With ``sensor="imu"``: held-out compensated RMS of the TRUE machine on 200 random
    poses within the issue's bounds, on 3 seeded machines."""
    bound = np.array(BOUNDS_DEG[spec])
    for seed in SEEDS:
        _, rms, failed = must_show[spec, seed]["imu"]
        assert failed == 0, (spec, seed, failed)
        assert np.all(rms <= bound), (spec, seed, rms.round(4), bound)


@pytest.mark.slow
@pytest.mark.parametrize("spec", list(BOUNDS_DEG))
def test_ideal_model_is_at_least_10x_worse(must_show, spec):
    """The same data with ``sensor="ideal"``: the worst-axis compensated RMS is at least
    10x that of the imu model.

    A pose whose ideal-model command the true machine cannot reach (NaN attitude), or
    that the ideal model cannot command at all, is a command that fails to be accurate:
    it counts as an infinite error, never dropped. The worst-axis RMS of the poses that
    do succeed must also be 10x worse, so the failures are not what carries the test.
    """
    for seed in SEEDS:
        _, rms_imu, _ = must_show[spec, seed]["imu"]
        _, rms_ideal, failed = must_show[spec, seed]["ideal"]
        worst_ideal = math.inf if failed else rms_ideal.max()
        assert worst_ideal >= 10 * rms_imu.max(), (spec, seed, rms_ideal, rms_imu)
        assert rms_ideal.max() >= 10 * rms_imu.max(), (spec, seed, rms_ideal, rms_imu)


def test_ideal_calibration_carries_the_warning(machine, must_show):
    sim = must_show["gait:10", 1]["sim"]
    cal = calibrate(machine, sim.dataset, sensor="ideal", compare=())
    assert cal.sensor == "ideal"
    assert IDEAL_SENSOR_NOTE in cal.notes
    assert "assumed zero" in IDEAL_SENSOR_NOTE and "cannot be seen" in IDEAL_SENSOR_NOTE
    # The data have run/reference information, so choosing ideal is called out too.
    assert any("--sensor ideal was chosen" in n for n in cal.notes)


def test_default_calibration_of_plain_data_warns(machine):
    """No run column, no reference rows: the default is ideal, and the report says that
    mounting errors are assumed zero."""
    sim = simulate(machine, random_errors(machine, 4), poses_from_spec("gait:6"), seed=4)
    cal = calibrate(machine, sim.dataset, compare=())
    assert cal.sensor == "ideal"
    assert IDEAL_SENSOR_NOTE in cal.notes


@pytest.mark.slow
def test_mount_angles_recovered_within_3_sigma(must_show):
    """Reference case: every estimated mount angle (and heading) within 3 posterior std
    of the simulated one, on all 6 simulated campaigns; the reference rows make the mount
    x/y angles well determined (std < 0.05 deg against the 2 deg prior)."""
    for (spec, seed), row in must_show.items():
        est = row["imu"][0]
        z = _z_scores(row["sim"], est, "mount")
        assert len(z) == 6
        assert max(abs(x) for x in z.values()) <= 3.0, (spec, seed, z)
        zh = _z_scores(row["sim"], est, "heading")
        assert len(zh) == 4
        assert max(abs(x) for x in zh.values()) <= 3.0, (spec, seed, zh)
        std = dict(zip(est.sensor.names, np.rad2deg(est.sensor_std), strict=True))
        for j in (1, 2):
            for ax in "xy":
                assert std[f"mount_{ax}_p{j}"] < 0.05, (spec, seed, std)


# ----------------------------------------------------------------------------------------
# absolute frame uncertainty and what removes it


@pytest.fixture(scope="module")
def cal_noref(machine):
    """calibrate(sensor="imu") on the campaign without reference rows (gait:10, seed 1)."""
    sim = _campaign(machine, "gait:10", 1, reference=None)
    assert not sim.dataset.reference.any()
    return calibrate(machine, sim.dataset, sensor="imu")


def test_frame_uncertainty_without_reference(cal_noref):
    """IMU data alone cannot fix the platform frame: the posterior leaves about 0.2 deg
    per axis (issue: ~0.16-0.21). Seen: 0.207 / 0.180 / 0.210 (platform 1) and
    0.208 / 0.181 / 0.210 (platform 2) on gait:10; gamma runs just over 0.21 on other
    seeds (0.2100-0.2112) because the per-run headings add the unobservable common
    rotation about Z, and random:50 gives 0.164 / 0.165 / 0.209. The band 0.15-0.22
    holds all of those and lies inside the allowed 0.12-0.30."""
    u = cal_noref.frame_uncertainty_deg
    assert u.shape == (2, 3)
    assert np.all((u >= 0.15) & (u <= 0.22)), u
    for j in (1, 2):
        note = [n for n in cal_noref.notes if n.startswith(f"platform {j}:")]
        assert len(note) == 1, cal_noref.notes
        text = note[0]
        assert "cannot fix the absolute platform frame" in text
        assert "reference" in text and "home pose" in text, text
        # the number in the note is the computed one
        assert " / ".join(f"{x:.3f}" for x in u[j - 1]) in text


def test_frame_uncertainty_with_reference_rows(machine, must_show):
    for (spec, seed), row in must_show.items():
        u = np.rad2deg(frame_uncertainty(machine, row["imu"][0]))
        assert np.all(u <= 0.02), (spec, seed, u)


def test_frame_uncertainty_follows_the_reference_sigma(machine):
    """The frame uncertainty is computed from the posterior: a 0.05 deg reference fixes the
    frame to ~0.05 deg, a 0.01 deg reference to ~0.01 deg."""
    for sigma in (0.01, 0.05):
        sim = _campaign(machine, "random:50", 2, reference_sigma_deg=sigma)
        est = estimate(machine, sim.dataset, sensor="imu")
        u = np.rad2deg(frame_uncertainty(machine, est))
        assert np.all((u > 0.7 * sigma) & (u <= 1.05 * sigma)), (sigma, u)


def test_calibration_with_reference_rows_reports_the_frame(machine, must_show):
    sim = must_show["gait:10", 2]["sim"]
    cal = calibrate(machine, sim.dataset, compare=())
    assert cal.sensor == "imu"                  # the default for data with runs/reference
    assert np.all(cal.frame_uncertainty_deg <= 0.02), cal.frame_uncertainty_deg
    assert IDEAL_SENSOR_NOTE not in cal.notes
    assert sum("reference rows fix the absolute platform frame" in n for n in cal.notes) == 2
    # the mount estimate is the one estimate() gives (calibrate adds nothing to it)
    est = must_show["gait:10", 2]["imu"][0]
    np.testing.assert_allclose(cal.estimate.sensor_values, est.sensor_values, atol=1e-6)
    prov = cal.model.calibration["sensor"]
    assert prov["model"] == "imu"
    assert set(prov["parameters_deg"]) == set(est.sensor.names)


# ----------------------------------------------------------------------------------------
# identifiability


@pytest.fixture(scope="module")
def idn_pair(machine):
    """identifiability(sensor="imu") on gait:10 with two runs, with and without reference."""
    ref = _campaign(machine, "gait:10", 1).dataset
    noref = _campaign(machine, "gait:10", 1, reference=None).dataset
    return (identifiability(machine, ref, sensor="imu"),
            identifiability(machine, noref, sensor="imu"))


def test_identifiability_rank_drops_with_the_sensor_model(machine, idn_pair):
    """54 (ideal sensors) -> 52 with reference rows (heading per run: a common rotation
    about Z); without reference rows the mounts also take 3 directions per IMU (seen:
    46)."""
    ref, noref = idn_pair
    assert ref.sensor == noref.sensor == "imu"
    assert ref.rank_ideal == 54 and noref.rank_ideal == 54
    assert ref.rank == 52
    assert noref.rank < 52
    assert noref.rank == 46
    assert f"from 54 to {ref.rank}" in ref.sensor_notes[0]
    assert f"from 54 to {noref.rank}" in noref.sensor_notes[0]


def test_sensor_notes_say_the_mount_is_imitated(idn_pair):
    ref, noref = idn_pair
    for j in (1, 2):
        key = f"mount of the IMU on platform {j}"
        (n_noref,) = [n for n in noref.sensor_notes if n.startswith(key)]
        assert "exactly imitated by machine errors" in n_noref
        # ... by a rotation of the S-joint triangle: the dra (S-joint position) errors
        assert f"dra_z_{j}" in n_noref
        # with the home reference rows the data separate the mount from the machine
        assert not [n for n in ref.sensor_notes if n.startswith(key)]
        (partly,) = [n for n in ref.sensor_notes if n.startswith("only partly imitated")]
        assert key in partly


def test_identifiability_ideal_has_no_sensor_fields(machine, idn_pair):
    ds = _campaign(machine, "gait:10", 1).dataset
    idn = identifiability(machine, ds, sensor="ideal")
    assert idn.rank == 54 and idn.rank_ideal is None and idn.sensor_notes == ()


# ----------------------------------------------------------------------------------------
# default sensor and input errors


def test_default_sensor(machine):
    t = poses_from_spec("gait:6")
    e = random_errors(machine, 1)
    assert default_sensor(simulate(machine, e, t, seed=1).dataset) == "ideal"
    assert default_sensor(simulate(machine, e, t, seed=1, reference="home").dataset) == "imu"
    assert default_sensor(simulate(machine, e, t, seed=1, runs=2).dataset) == "imu"
    assert default_sensor(simulate(machine, e, t, seed=1, runs=3,
                                   imu_mount_deg=1.0).dataset) == "imu"


def test_default_sensor_with_a_single_run_column(machine, tmp_path):
    """SPEC §7.7 / issue 6 item 2: the default is ``imu`` when the dataset *has a run
    column* (the user records runs: each has its own heading), even if it holds one run."""
    sim = simulate(machine, random_errors(machine, 1), poses_from_spec("gait:6"), seed=1,
                   runs=1)
    path = tmp_path / "one-run.csv"
    write_simulation(sim, str(path), str(tmp_path / "truth.json"))
    assert path.read_text().splitlines()[0].split(",").count("run") == 1
    ds = read_dataset(path)
    assert default_sensor(ds) == "imu"


def test_base_method_with_imu_sensor_is_refused(machine, must_show):
    ds = must_show["gait:10", 1]["sim"].dataset
    for method in ("base", "paper"):
        with pytest.raises(InputError, match="needs the map method"):
            estimate(machine, ds, method=method, sensor="imu")


def test_unknown_sensor_model_is_refused(machine, must_show):
    ds = must_show["gait:10", 1]["sim"].dataset
    with pytest.raises(InputError, match="sensor must be one of"):
        estimate(machine, ds, sensor="magnetometer")


def test_drift_without_t_s_is_refused(machine, must_show):
    ds = must_show["gait:10", 1]["sim"].dataset
    assert ds.t_s is None
    for call in (lambda: sensor_layout("imu+drift", ds),
                 lambda: estimate(machine, ds, sensor="imu+drift"),
                 lambda: identifiability(machine, ds, sensor="imu+drift"),
                 lambda: calibrate(machine, ds, sensor="imu+drift")):
        with pytest.raises(InputError, match="t_s"):
            call()


# ----------------------------------------------------------------------------------------
# drift and tilt


def test_drift_is_recovered_within_3_sigma(machine):
    sim = _campaign(machine, "gait:10", 1, drift_deg_per_s=0.01)
    est = estimate(machine, sim.dataset, sensor="imu+drift")
    z = _z_scores(sim, est, "drift")
    assert len(z) == 4 and max(abs(x) for x in z.values()) <= 3.0, z
    std = np.rad2deg(est.sensor_std[[n.startswith("drift") for n in est.sensor.names]])
    # determined by the data (truth ~0.01 deg/s), not by a prior (the drift has none)
    assert np.all(std < 0.002), std
    zm = _z_scores(sim, est, "mount")
    assert max(abs(x) for x in zm.values()) <= 3.0, zm


def test_tilt_is_recovered_within_3_sigma(machine):
    sim = _campaign(machine, "gait:10", 1, base_tilt_deg=1.0)
    est = estimate(machine, sim.dataset, sensor="imu+tilt")
    z = _z_scores(sim, est, "tilt")
    assert set(z) == {"tilt_x", "tilt_y"} and max(abs(x) for x in z.values()) <= 3.0, z
    std = np.rad2deg(est.sensor_std[[n.startswith("tilt") for n in est.sensor.names]])
    # the data, with the reference rows, pin the tilt far below its 1 deg prior
    assert np.all(std < 0.2), std


# ----------------------------------------------------------------------------------------
# simulation


def test_simulation_records_sensor_truth_and_reference_rows(machine, tmp_path):
    sim = simulate(machine, random_errors(machine, 3), poses_from_spec("gait:10"), seed=3,
                   repeats=2, imu_mount_deg=1.0, runs=2, drift_deg_per_s=0.01,
                   base_tilt_deg=0.5, reference="home")
    truth = sim.settings["sensor"]
    expected = ({f"mount_{a}_p{j}" for a in "xyz" for j in (1, 2)}
                | {f"heading_p{j}_run{r}" for j in (1, 2) for r in (1, 2)}
                | {f"drift_p{j}_run{r}" for j in (1, 2) for r in (1, 2)}
                | {"tilt_x", "tilt_y"})
    assert set(truth) == expected
    assert all(abs(truth[f"heading_p{j}_run{r}"]) <= 180 for j in (1, 2) for r in (1, 2))
    mounts = np.array([truth[f"mount_{a}_p{j}"] for a in "xyz" for j in (1, 2)])
    assert 0.1 < np.abs(mounts).max() < 5.0          # deg, std 1 deg
    # the names are those of the estimation's layout
    assert set(sensor_layout("imu+drift", sim.dataset).names) | {"tilt_x", "tilt_y"} \
        == expected

    data, tpath = tmp_path / "d.csv", tmp_path / "t.json"
    write_simulation(sim, str(data), str(tpath))
    recorded = json.loads(tpath.read_text())["simulation"]
    assert recorded["sensor"] == pytest.approx(truth)
    assert recorded["imu_mount_deg"] == 1.0 and recorded["runs"] == 2
    assert recorded["reference"] == "home" and recorded["reference_sigma_deg"] == 0.01

    ds = read_dataset(data)
    K = 10
    assert ds.n_groups == K + 2
    ref = np.flatnonzero(ds.reference)
    assert list(ref) == [K, K + 1]                    # one reference row per platform
    np.testing.assert_allclose(np.rad2deg(ds.sigma[ref]), 0.01)
    assert np.all(np.isnan(ds.sigma[~ds.reference]))  # IMU rows: the default noise
    assert ds.measured[K].tolist() == [True, False]   # the other platform's cells empty
    assert ds.measured[K + 1].tolist() == [False, True]
    assert ds.repeats[ref].tolist() == [1, 1]
    np.testing.assert_allclose(ds.modules_mm[ref], _home_modules(machine), atol=1e-9)
    # the reference rows are absolute: near the true home attitude, no heading
    for j in (0, 1):
        np.testing.assert_allclose(ds.attitudes[K + j, j],
                                   _true_home(machine, sim)[j], atol=math.radians(0.05))
    # runs split the groups in contiguous blocks
    assert ds.run[:K].tolist() == [1] * 5 + [2] * 5
    assert ds.t_s is not None
    # a group every 10 s and a repeat every 1 s from the start of its run: mean +0.5 s
    np.testing.assert_allclose(ds.t_s[:K], [0.5, 10.5, 20.5, 30.5, 40.5] * 2)


def _home_modules(machine):
    from hipcal.kinematics import inverse_kinematics

    return np.repeat(inverse_kinematics(machine, None, np.zeros((1, 3)), platform=1).modules,
                     2, axis=0)


def _true_home(machine, sim):
    mod = _home_modules(machine)[:1]
    return [forward_kinematics(machine, sim.truth.errors, mod, platform=j).attitudes[0]
            for j in (1, 2)]


def test_simulation_without_sensor_options_is_unchanged(machine):
    """No sensor options: no run/reference/sigma/t_s columns and no sensor record."""
    e = random_errors(machine, 2)
    sim = simulate(machine, e, poses_from_spec("gait:4"), seed=2)
    assert "sensor" not in sim.settings
    assert not {"run", "reference", "sigma", "t_s"} & set(sim.rows)
    assert default_sensor(sim.dataset) == "ideal"


def test_simulation_rejects_bad_sensor_options(machine):
    e = random_errors(machine, 2)
    t = poses_from_spec("gait:4")
    for kw in ({"imu_mount_deg": -1.0}, {"runs": 0}, {"runs": 5}, {"runs": 1.5},
               {"reference": "fixture"}, {"reference": "home", "reference_sigma_deg": 0.0},
               {"drift_deg_per_s": math.nan}, {"base_tilt_deg": -0.1}):
        with pytest.raises(InputError):
            simulate(machine, e, t, **kw)


@pytest.mark.parametrize("k", [22, 25])
def test_large_mounts_do_not_trap_the_estimate(k):
    """Regression: IMU mounts of 2-sigma size (4-5 deg) and headings far from zero used to
    leave `map` in a local minimum (fit 200-5000x the noise). The sensor parameters now
    start from rotation averaging against FK at home."""
    from hipcal.calibrate import fit_ratio
    from hipcal.names import parameter_names
    from hipcal.params import ErrorParameters

    m = default_machine()
    names = parameter_names(2)
    s0, s1 = np.random.SeedSequence([2, k]).generate_state(2)
    truth = ErrorParameters(names, prior_std(m, names)
                            * np.random.default_rng(int(s0)).standard_normal(len(names)))
    sim = simulate(m, truth, poses_from_spec("gait:10"), imu_mount_deg=2.0, runs=1,
                   reference="home", seed=int(s1))
    est = estimate(m, sim.dataset, "map", sensor="imu")
    assert fit_ratio(est) < 3.0
    got = est.sensor_dict()
    for name, true_deg in sim.settings["sensor"].items():
        k_ = est.sensor.names.index(name)
        z = (np.rad2deg(got[name]) - true_deg) / np.rad2deg(est.sensor_std[k_])
        assert abs(z) < 4.0, (name, true_deg, np.rad2deg(got[name]))


# ----------------------------------------------------------------------------------------
# the registry and the model objects (issue 9)


def test_sensor_registry(machine):
    assert list(SENSOR_MODELS)[:4] == ["ideal", "imu", "imu+drift", "imu+tilt"]
    assert sensor_model("imu") is SENSOR_MODELS["imu"]
    assert sensor_model(SENSOR_MODELS["imu"]) is SENSOR_MODELS["imu"]
    assert [n for n in ("ideal", "imu", "imu+drift", "imu+tilt")
            if SENSOR_MODELS[n].plannable] == ["ideal", "imu", "imu+tilt"]
    assert not SENSOR_MODELS["ideal"].has_parameters and SENSOR_MODELS["imu"].has_parameters
    with pytest.raises(InputError, match="^sensor must be one of ideal, imu"):
        sensor_model("magnetometer")
    with pytest.raises(ValueError, match="taken"):
        register_sensor_model(SENSOR_MODELS["imu"])
    with pytest.raises(TypeError):
        SENSOR_MODELS["x"] = SENSOR_MODELS["imu"]          # read-only view
    # what a Monte-Carlo calibration draws from the priors
    assert SENSOR_MODELS["ideal"].simulate_options() == {}
    assert SENSOR_MODELS["imu+tilt"].simulate_options() == {
        "imu_mount_deg": 2.0, "runs": 1, "base_tilt_deg": 1.0}


def test_imu_layout_scale_units_and_values(fd_dataset):
    ds = fd_dataset.dataset
    imu = SENSOR_MODELS["imu+drift"]
    layout = imu.layout(ds)
    assert layout.kind == "imu+drift" and layout.model is imu
    drift = [n.startswith("drift") for n in layout.names]
    assert [u == "deg/s" for u in layout.units] == drift
    # prior std where there is one (mount 2 deg), else the 1 deg (1 deg/s) scale
    np.testing.assert_allclose(np.rad2deg(layout.scale),
                               [2.0 if n.startswith("mount") else 1.0 for n in layout.names])
    # structured values land under their names (the simulation's truth uses this)
    mount = np.arange(6.0).reshape(2, 3)
    heading = np.array([[10.0, 20.0], [30.0, 40.0]])
    values, given = imu.values(layout, ds.run, mount=mount, heading=heading)
    v = dict(zip(layout.names, values, strict=True))
    assert v["mount_y_p2"] == 4.0 and v["heading_p1_run2"] == 30.0
    assert v["heading_p2_run1"] == 20.0 and v["drift_p1_run1"] == 0.0
    assert given.tolist() == [not d for d in drift]
    np.testing.assert_array_equal(layout.in_file_units(values), np.rad2deg(values))
    # blocks of the confusion notes: an IMU's mount together, every heading alone
    blocks = imu.blocks(layout)
    assert blocks["mount of the IMU on platform 1"] == [0, 1, 2]
    assert blocks["heading_p1_run1"] == [layout.names.index("heading_p1_run1")]
