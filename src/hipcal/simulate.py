"""Measurement simulation (SPEC §8): datasets from a known machine, with noise.

The controller commands the nominal IK of platform 1 for each target
attitude; the true machine (nominal geometry plus the true error vector) then
takes the attitudes its FK gives at those module displacements. Every repeat
adds attitude noise (the IMU) and displacement noise (the encoders).

A dynamic run (SPEC §12) runs the gait at its frequency: the groups are the K
sample phases of a cycle, the repeats are cycles, the rows carry the commanded
module velocities, and each IMU reports the attitude of t - its latency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.data import Dataset, dataset_from_arrays, write_dataset
from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.latency import gait_commands, gait_velocities
from hipcal.machine import Machine
from hipcal.model import Model, write_model
from hipcal.motion import gait_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import SENSOR_MODELS, ImuSensor, PlatformRows
from hipcal.transforms import euler_from_matrices, rotations_from_euler

__all__ = ["random_errors", "Simulation", "simulate", "write_simulation"]


def random_errors(machine: Machine, seed: int = 0, scale: float = 1.0) -> ErrorParameters:
    """An error vector drawn from the priors N(0, sigma_p^2) (SPEC §7.4), seeded."""
    names = parameter_names(machine.n_platforms)
    rng = np.random.default_rng(seed)
    return ErrorParameters(names, scale * prior_std(machine, names) * rng.standard_normal(
        len(names)))


@dataclass(frozen=True, eq=False)
class Simulation:
    """A simulated measurement campaign.

    Attributes
    ----------
    truth : Model
        The true machine.
    targets : ndarray, shape (K, 3)
        Commanded platform-1 attitudes, rad.
    commanded_mm : ndarray, shape (K, 3)
        Nominal-IK module displacements sent to the controller, mm.
    true_attitudes : ndarray, shape (K, P, 3)
        Attitudes the true machine reaches, rad.
    rows : dict
        Raw rows (``modules_mm`` (N, 3), ``attitudes`` (N, P, 3), ``group``, ``repeat``),
        the arguments of :func:`hipcal.data.write_dataset`.
    dataset : Dataset
        The rows grouped and averaged.
    settings : dict
        Seed, noise and repeats, recorded in the truth file.
    """

    truth: Model
    targets: np.ndarray
    commanded_mm: np.ndarray
    true_attitudes: np.ndarray
    rows: dict
    dataset: Dataset
    settings: dict


def simulate(machine: Machine, errors: ErrorParameters, targets: np.ndarray, *,
             noise_deg: float = 0.003, noise_mm: float = 0.001, repeats: int = 1,
             seed: int = 0, platforms: tuple[int, ...] | None = None,
             imu_mount_deg: float = 0.0, runs: int | None = None,
             drift_deg_per_s: float = 0.0, base_tilt_deg: float = 0.0,
             reference: str | None = None, reference_sigma_deg: float = 0.01,
             dynamic: bool = False, law: str = "iso14242-paper", frequency_hz: float = 1.0,
             latency_ms: float | tuple[float, ...] | None = None) -> Simulation:
    """Simulate measurements of the true machine ``(machine, errors)`` (SPEC §8, §7.7).

    Parameters
    ----------
    targets : array-like, shape (K, 3)
        Target platform-1 attitudes, rad; the commands are their nominal IK.
    noise_deg, noise_mm : float
        Std of the attitude noise per angle (deg) and of the displacement noise (mm)
        of every row.
    repeats : int
        Rows per group (the paper: 5).
    platforms : tuple of int, optional
        Platforms carrying a sensor (default all).
    imu_mount_deg : float
        Std of each mount angle of each IMU (drawn once per IMU), deg.
    runs : int, optional
        Split the groups into this many runs (contiguous blocks), each with its own
        random heading per IMU (uniform in -180..180 deg); None = no ``run`` column.
    drift_deg_per_s : float
        Std of the linear heading drift per run and IMU, deg/s (adds ``t_s``: a group
        every 10 s, a repeat every 1 s, from the start of its run).
    base_tilt_deg : float
        Std of the two base tilt angles, deg.
    reference : {"home"}, optional
        Add one reference row per platform at the home pose (absolute attitude,
        no sensor errors) with std ``reference_sigma_deg``.
    dynamic : bool
        Measure while the machine runs the gait ``law`` at ``frequency_hz`` (SPEC §12):
        ``targets`` must be the K gait samples of one cycle (``gait:K``); group k is the
        phase k / K of every cycle, repeat c is cycle c (``t_s`` = (c - 1 + k / K) / f),
        and the rows carry the commanded module velocities (``v1_mm_s``...). Reference
        rows stay at rest.
    latency_ms : float or tuple of float, optional
        With ``dynamic``: the latency of each IMU (one value for all), ms; IMU j reports
        the attitude the true machine has at t - latency_j (no linearisation).
    """
    for name, v in (("noise_deg", noise_deg), ("noise_mm", noise_mm),
                    ("imu_mount_deg", imu_mount_deg), ("drift_deg_per_s", drift_deg_per_s),
                    ("base_tilt_deg", base_tilt_deg)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"must be >= 0, got {v}", option=name)
    if int(repeats) != repeats or repeats < 1:
        raise InputError(f"must be a positive integer, got {repeats}", option="repeats")
    if reference not in (None, "home"):
        raise InputError(f"must be 'home', got {reference!r}", option="reference")
    if not (math.isfinite(reference_sigma_deg) and reference_sigma_deg > 0):
        raise InputError(f"must be > 0, got {reference_sigma_deg}", option="reference_sigma_deg")
    P = machine.n_platforms
    platforms = platforms or tuple(range(1, P + 1))
    targets = np.atleast_2d(np.asarray(targets, dtype=float))
    K = targets.shape[0]
    latency = _latencies(latency_ms, P, dynamic)
    phase_s = np.arange(K) / (K * frequency_hz) if dynamic else None
    if dynamic and not np.allclose(targets, gait_attitudes(phase_s, law, frequency_hz),
                                   rtol=0.0, atol=1e-9):
        raise InputError(f"a dynamic run samples the gait {law}: the poses must be gait:K "
                         "(the law at t = 0, 1/K, ..., (K-1)/K of a cycle)", option="dynamic")
    if runs is not None and not (int(runs) == runs and 1 <= runs <= K):
        raise InputError(f"must be an integer from 1 to the number of poses ({K}), "
                         f"got {runs}", option="runs")
    ref_targets = np.zeros((P, 3)) if reference == "home" else np.zeros((0, 3))
    all_targets = np.vstack([targets, ref_targets])
    ik = inverse_kinematics(machine, None, all_targets, platform=1)
    ik.raise_on_failure("target pose")
    commanded = ik.modules
    true_att = np.full((all_targets.shape[0], P, 3), np.nan)
    for j in range(1, P + 1):
        fk = forward_kinematics(machine, errors, commanded, platform=j, guess=all_targets)
        if not fk.success:
            bad = int(np.flatnonzero(fk.status != 0)[0])
            raise InputError(f"target pose {bad + 1}: the true machine cannot reach the "
                             f"commanded displacements (platform {j})")
        true_att[:, j - 1] = fk.attitudes
    rng = np.random.default_rng(seed)
    # Sensor truth (SPEC §7.7), drawn before the noise so the noise stream is unchanged
    # when no sensor errors are simulated.
    run_of_group = (np.arange(K) * (runs or 1)) // K + 1
    mounts = np.zeros((P, 3))
    if imu_mount_deg > 0:
        mounts = np.deg2rad(imu_mount_deg) * rng.standard_normal((P, 3))
    n_runs = runs or 1
    headings = np.zeros((n_runs, P))
    if runs is not None:
        headings = rng.uniform(-np.pi, np.pi, (n_runs, P))
    drifts = np.deg2rad(drift_deg_per_s) * rng.standard_normal((n_runs, P)) \
        if drift_deg_per_s > 0 else np.zeros((n_runs, P))
    tilt = np.deg2rad(base_tilt_deg) * rng.standard_normal(2) if base_tilt_deg > 0 \
        else np.zeros(2)

    n = K * repeats
    group = np.repeat(np.arange(1, K + 1), repeats)
    repeat = np.tile(np.arange(1, repeats + 1), K)
    run = np.repeat(run_of_group, repeats)
    first = np.array([np.flatnonzero(run_of_group == r)[0] for r in range(1, n_runs + 1)])
    t_s = (10.0 * (np.repeat(np.arange(K) - first[run_of_group - 1], repeats))
           + (repeat - 1).astype(float))
    modules = np.repeat(commanded[:K], repeats, axis=0) + noise_mm * rng.standard_normal((n, 3))
    att = np.repeat(true_att[:K], repeats, axis=0)
    velocities = None
    if dynamic:
        att, velocities = _dynamic_rows(machine, errors, phase_s, law, frequency_hz,
                                        1e-3 * latency, att, repeats)
        t_s = np.repeat(phase_s, repeats) + (repeat - 1) / frequency_hz
    sensor_truth: dict[str, float] = {}
    if mounts.any() or headings.any() or drifts.any() or tilt.any():
        # What the IMUs read: the sensor model's own forward model, row by row (each row
        # its own group, so that the drift sees the row's time).
        imu = _imu_model(drift=drift_deg_per_s > 0, tilt=base_tilt_deg > 0)
        measured = np.isin(np.arange(1, P + 1), platforms)
        placeholder = np.broadcast_to(np.where(measured[:, None], 0.0, np.nan), att.shape)
        rows_ds = dataset_from_arrays(modules_mm=modules, attitudes=placeholder, run=run,
                                      t_s=t_s if imu.drift else None, source="<simulation>")
        layout = imu.layout(rows_ds)
        values, given = imu.values(
            layout, rows_ds.run, mount=mounts if imu_mount_deg > 0 else None,
            heading=headings if runs is not None else None,
            drift=drifts if drift_deg_per_s > 0 else None,
            tilt=tilt if base_tilt_deg > 0 else None)
        sensor_truth = {name: float(np.rad2deg(v))
                        for name, v, g in zip(layout.names, values, given, strict=True) if g}
        for j in np.flatnonzero(measured):
            rows = PlatformRows(j, np.arange(n), att[:, j],
                                rotations_from_euler(att[:, j]).as_matrix())
            att[:, j] = euler_from_matrices(imu.reading(layout, values, rows,
                                                        jacobian=False).rotations)
    att += math.radians(noise_deg) * rng.standard_normal((n, P, 3))
    for j in range(1, P + 1):
        if j not in platforms:
            att[:, j - 1] = np.nan
    rows = {"modules_mm": modules, "attitudes": att, "group": group, "repeat": repeat}
    if dynamic:
        rows["velocities_mm_s"] = velocities
    sigma = None
    if reference == "home":
        ref_att = np.full((P, P, 3), np.nan)
        for j in range(P):
            ref_att[j, j] = true_att[K + j, j] + math.radians(reference_sigma_deg) * \
                rng.standard_normal(3)
        rows = {"modules_mm": np.vstack([modules, commanded[K:]]),
                "attitudes": np.concatenate([att, ref_att]),
                "group": np.concatenate([group, K + 1 + np.arange(P)]),
                "repeat": np.concatenate([repeat, np.ones(P, dtype=int)])}
        sigma = np.concatenate([np.full(n, np.nan), np.full(P, math.radians(reference_sigma_deg))])
        rows["reference"] = np.concatenate([np.zeros(n, dtype=int), np.ones(P, dtype=int)])
        rows["sigma"] = sigma
        if dynamic:         # the fixture holds the machine at rest
            rows["velocities_mm_s"] = np.vstack([velocities, np.zeros((P, 3))])
        run = np.concatenate([run, np.ones(P, dtype=int)])
        t_s = np.concatenate([t_s, np.zeros(P)])
    if runs is not None or reference is not None:
        rows["run"] = run
    if drift_deg_per_s > 0 or dynamic:
        rows["t_s"] = t_s
    settings = {"seed": seed, "noise_deg": noise_deg, "noise_mm": noise_mm,
                "repeats": int(repeats), "groups": K, "platforms": list(platforms)}
    if sensor_truth or reference:
        settings["sensor"] = sensor_truth
        settings["imu_mount_deg"] = imu_mount_deg
        settings["runs"] = runs
        settings["drift_deg_per_s"] = drift_deg_per_s
        settings["base_tilt_deg"] = base_tilt_deg
        settings["reference"] = reference
        settings["reference_sigma_deg"] = reference_sigma_deg if reference else None
    if dynamic:
        settings["dynamic"] = {"law": law, "frequency_hz": frequency_hz,
                               "latency_ms": {str(j + 1): float(latency[j])
                                              for j in range(P)}}
    return Simulation(Model(machine, errors), targets, commanded[:K], true_att[:K], rows,
                      dataset_from_arrays(**rows, source="<simulation>"), settings)


def write_simulation(sim: Simulation, dataset_path: str, truth_path: str) -> None:
    """Write the dataset CSV (SPEC §10.2) and the truth model JSON (SPEC §10.3)."""
    write_dataset(dataset_path, **sim.rows)
    write_model(truth_path, Model(sim.truth.machine, sim.truth.errors,
                                  simulation=dict(sim.settings)))


def _latencies(latency_ms: float | tuple[float, ...] | None, n_platforms: int,
               dynamic: bool) -> np.ndarray:
    """Latency per platform's IMU (P,), ms."""
    if latency_ms is None:
        return np.zeros(n_platforms)
    if not dynamic:
        raise InputError("a latency changes nothing while the machine is at rest: it needs a "
                         "dynamic run", option="latency_ms")
    lat = np.atleast_1d(np.asarray(latency_ms, dtype=float))
    if lat.size == 1:
        lat = np.repeat(lat, n_platforms)
    if lat.shape != (n_platforms,) or not np.all(np.isfinite(lat) & (lat >= 0)):
        raise InputError(f"expected {n_platforms} latencies >= 0 (ms, one per IMU) or one "
                         f"for all, got {np.asarray(latency_ms).tolist()}", option="latency_ms")
    return lat


def _dynamic_rows(machine: Machine, errors: ErrorParameters, phase_s: np.ndarray, law: str,
                  frequency_hz: float, latency: np.ndarray, att: np.ndarray,
                  repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """What a run of the gait gives at the K sample phases: the true attitudes the IMUs
    see, at t - latency_j (N, P, 3) rad, and the commanded module velocities (N, 3) mm/s
    (:func:`hipcal.latency.gait_velocities`)."""
    v = gait_velocities(machine, phase_s, law, frequency_hz)
    att = att.copy()
    for j in np.flatnonzero(latency > 0):
        fk = forward_kinematics(machine, errors, gait_commands(machine, phase_s - latency[j],
                                                               law, frequency_hz),
                                platform=j + 1, guess=gait_attitudes(phase_s, law,
                                                                     frequency_hz))
        if not fk.success:
            raise InputError(f"the true machine cannot follow the gait {law} (platform {j + 1})")
        att[:, j] = np.repeat(fk.attitudes, repeats, axis=0)
    return att, np.repeat(v, repeats, axis=0)


def _imu_model(*, drift: bool, tilt: bool) -> ImuSensor:
    """The registered IMU model with a drift and/or a tilt, or one with both (a
    simulation may draw both at once; no estimation model has both)."""
    for model in SENSOR_MODELS.values():
        if isinstance(model, ImuSensor) and (model.drift, model.tilt) == (drift, tilt):
            return model
    return ImuSensor("imu+drift+tilt", "heading drift per run and base tilt", drift=drift,
                     tilt=tilt)
