"""Extension from outside the package (issue 9): a toy sensor kind and a toy estimation
method, registered through the public registries, run through ``calibrate()``.

Toy sensor ``toy-yaw``: every IMU reads its platform turned by a constant yaw offset,
R_meas = Rz(psi_j) R_j (reference rows are absolute). Toy method ``toy-gn``: plain
Gauss-Newton without priors on the six slider offsets dL only. Both are written
against the public API only, as a user's plug-in would be.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hipcal.calibrate import calibrate
from hipcal.cli import main
from hipcal.data import dataset_from_arrays, write_dataset
from hipcal.estimators import ESTIMATORS, Estimate, FitSetup, register_estimator
from hipcal.identify import attitude_residuals
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters
from hipcal.sensor import (
    SENSOR_MODELS,
    PlatformRows,
    SensorLayout,
    SensorModel,
    SensorReading,
    register_sensor_model,
    sensor_layout,
)
from hipcal.simulate import random_errors, simulate

# ----------------------------------------------------------------------------------------
# the toy sensor: a constant yaw offset per IMU


@dataclasses.dataclass(frozen=True, eq=False)
class YawLayout(SensorLayout):
    """index (P,): parameter of each platform's IMU (-1: none); imu (K, P): IMU rows."""

    index: np.ndarray
    imu: np.ndarray


class YawOffset(SensorModel):
    name = "toy-yaw"
    summary = "a constant yaw offset per IMU"
    report_text = "Sensor model: **toy-yaw**, a constant yaw offset per IMU."

    def layout(self, dataset):
        imu = dataset.measured & ~dataset.reference[:, None]
        index = -np.ones(dataset.n_platforms, dtype=int)
        names = []
        for j in np.flatnonzero(imu.any(axis=0)):
            index[j] = len(names)
            names.append(f"yaw_p{j + 1}")
        return YawLayout(self, tuple(names), np.full(len(names), math.radians(5.0)),
                         ("deg",) * len(names), index, imu)

    def reading(self, layout, values, rows: PlatformRows, *, jacobian=True):
        m = rows.rotations.shape[0]
        k = layout.index[rows.platform]
        use = layout.imu[rows.groups, rows.platform] & (k >= 0)
        psi = np.where(use, values[max(k, 0)] if layout.size else 0.0, 0.0)
        c, s = np.cos(psi), np.sin(psi)
        rz = np.zeros((m, 3, 3))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = c, -s, s, c, 1.0
        reading = rz @ rows.rotations
        cols = None
        if jacobian:
            # exp(Z dpsi) R = R exp(R^T Z dpsi): the right perturbation is R^T Z.
            cols = np.zeros((m, 3, layout.size))
            cols[use, :, k] = reading[use, 2, :]
        return SensorReading(reading, np.broadcast_to(np.eye(3), (m, 3, 3)), cols)


# ----------------------------------------------------------------------------------------
# the toy method: unregularised Gauss-Newton on the slider offsets

TOY_FREE = tuple(f"dL_{j}{i}" for j in (1, 2) for i in (1, 2, 3))


def gauss_newton(setup: FitSetup) -> Estimate:
    free = np.isin(setup.names, TOY_FREE)
    prob = setup.problem(free, prior=False, start=np.where(free, setup.start, 0.0))
    # FK solves to ~1e-9 mm, so steps below 1e-7 prior stds are solver noise.
    x, steps, done = prob.x0, 0, False
    while not done and steps < 20:
        jac = prob.jac(x)
        step = np.linalg.lstsq(jac, prob.fun(x), rcond=None)[0]
        x, steps, done = x - step, steps + 1, bool(np.abs(step).max() < 1e-7)
    return setup.result(prob, x, success=done, status=1 if done else 0,
                        message=f"Gauss-Newton: {steps} steps" if done else "no convergence",
                        nfev=steps, covariance=np.linalg.inv(jac.T @ jac))


if "toy-yaw" not in SENSOR_MODELS:
    register_sensor_model(YawOffset())
if "toy-gn" not in ESTIMATORS:
    register_estimator("toy-gn", gauss_newton, summary="Gauss-Newton on the slider offsets")

TRUE_YAW_DEG = (1.5, -0.8)


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _with_yaw(sim):
    """The simulation's rows as the toy IMUs read them: gamma + psi_j on IMU rows
    (Rz(psi) R(alpha, beta, gamma) = R(alpha, beta, gamma + psi), SPEC §7.7)."""
    rows = dict(sim.rows)
    att = rows["attitudes"].copy()
    imu = np.asarray(rows.get("reference", np.zeros(att.shape[0])), dtype=int) == 0
    att[imu, :, 2] += np.deg2rad(TRUE_YAW_DEG)
    rows["attitudes"] = att
    return rows


@pytest.fixture(scope="module")
def yaw_data(machine):
    """gait:8 and a validation set of 6 random poses, home reference rows, toy offsets."""
    truth = random_errors(machine, seed=3)
    cal = simulate(machine, truth, poses_from_spec("gait:8"), seed=3, reference="home")
    val = simulate(machine, truth, random_attitudes(6, seed=31), seed=4, reference="home")
    return tuple(dataset_from_arrays(**_with_yaw(s), source=name)
                 for s, name in ((cal, "<toy-yaw>"), (val, "<toy-yaw validation>")))


def test_toy_sensor_jacobian_matches_central_differences(machine, yaw_data):
    ds = yaw_data[0]
    layout = sensor_layout("toy-yaw", ds)
    assert layout.names == ("yaw_p1", "yaw_p2")
    at, v = random_errors(machine, seed=8), np.deg2rad([1.2, -0.5])
    res = attitude_residuals(machine, at, ds, sensor=layout, sensor_values=v)
    fd = np.empty_like(res.jac_sensor)
    for k in range(layout.size):
        h = np.zeros(layout.size)
        h[k] = 1e-6
        rp = attitude_residuals(machine, at, ds, jacobian=False, sensor=layout,
                                sensor_values=v + h).r
        rm = attitude_residuals(machine, at, ds, jacobian=False, sensor=layout,
                                sensor_values=v - h).r
        fd[:, k] = (rp - rm) / 2e-6
    # Truncation O(h^2) and rounding ~1e-7 absolute against columns of ~1e3 per rad.
    col = np.linalg.norm(fd, axis=0)
    assert np.all(col > 0)
    assert np.all(np.linalg.norm(fd - res.jac_sensor, axis=0) <= 1e-6 * col)


def test_calibrate_with_the_toy_sensor(machine, yaw_data, tmp_path):
    ds, val = yaw_data
    cal = calibrate(machine, ds, sensor="toy-yaw", validation=val, compare=("paper",))
    est = cal.estimate
    assert cal.sensor == "toy-yaw" and est.success
    got = np.rad2deg([est.sensor_dict()[f"yaw_p{j}"] for j in (1, 2)])
    std = np.rad2deg(est.sensor_std)
    # The home reference rows pin the offsets far below their 5 deg prior.
    assert np.all(std < 0.05), std
    assert np.all(np.abs(got - TRUE_YAW_DEG) < 4 * std + 1e-6), (got, std)
    # the methods without sensor parameters are not compared; the notes say so
    assert cal.comparison == {}
    assert any("not run: they have no sensor model" in n for n in cal.notes)
    assert cal.model.calibration["sensor"]["model"] == "toy-yaw"
    assert cal.validation.out_after.rms.max() < cal.validation.out_before.rms.max()
    # ... and the CLI offers it
    path = tmp_path / "toy.csv"
    write_dataset(path, modules_mm=ds.modules_mm, attitudes=ds.attitudes,
                  reference=ds.reference.astype(int), sigma=ds.sigma)
    assert main(["identifiability", str(path), "--sensor", "toy-yaw"]) == 0


def test_calibrate_with_the_toy_method(machine):
    names = parameter_names(2)
    values = np.zeros(len(names))
    values[[names.index(n) for n in TOY_FREE]] = [0.3, -0.2, 0.1, -0.25, 0.15, 0.05]
    truth = ErrorParameters(names, values)
    ds = simulate(machine, truth, poses_from_spec("gait:6"), repeats=3, seed=5).dataset
    cal = calibrate(machine, ds, method="toy-gn", compare=())
    est = cal.estimate
    assert cal.method == "toy-gn" and est.success and est.message.startswith("Gauss-Newton")
    assert est.estimated.sum() == 6
    k = [names.index(n) for n in TOY_FREE]
    assert np.all(np.abs(est.errors.values[k] - values[k]) < 4 * est.std[k] + 1e-9)
    assert np.all(est.std[k] < 0.02)
    # leave-one-group-out refits went through the toy method too
    assert np.isfinite(cal.validation.predicted_out).all()
    assert cal.validation.out_after.rms.max() < 0.1 * cal.validation.out_before.rms.max()
    assert cal.prediction is None           # the linearised-prior prediction is map's
    assert cal.model.calibration["method"] == "toy-gn"
