"""Measurement simulation (SPEC §8): datasets from a known machine, with noise.

The controller commands the nominal IK of platform 1 for each target
attitude; the true machine (nominal geometry plus the true error vector) then
takes the attitudes its FK gives at those module displacements. Every repeat
adds attitude noise (the IMU) and displacement noise (the encoders).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.data import Dataset, dataset_from_arrays, write_dataset
from hipcal.errors import InputError, SolveError
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import Machine
from hipcal.params import ErrorParameters, Model, parameter_names, prior_std, write_model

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
             seed: int = 0, platforms: tuple[int, ...] | None = None) -> Simulation:
    """Simulate measurements of the true machine ``(machine, errors)`` (SPEC §8).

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
    """
    for name, v in (("--noise-deg", noise_deg), ("--noise-mm", noise_mm)):
        if not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be >= 0, got {v}")
    if int(repeats) != repeats or repeats < 1:
        raise InputError(f"--repeats must be a positive integer, got {repeats}")
    P = machine.n_platforms
    platforms = platforms or tuple(range(1, P + 1))
    targets = np.atleast_2d(np.asarray(targets, dtype=float))
    ik = inverse_kinematics(machine, None, targets, platform=1)
    ik.raise_on_failure("target pose")
    commanded = ik.modules
    K = commanded.shape[0]
    true_att = np.full((K, P, 3), np.nan)
    for j in range(1, P + 1):
        fk = forward_kinematics(machine, errors, commanded, platform=j, guess=targets)
        if not fk.success:
            bad = int(np.flatnonzero(fk.status != 0)[0])
            raise SolveError(f"target pose {bad + 1}: the true machine cannot reach the "
                             f"commanded displacements (platform {j})")
        true_att[:, j - 1] = fk.attitudes
    rng = np.random.default_rng(seed)
    n = K * repeats
    group = np.repeat(np.arange(1, K + 1), repeats)
    repeat = np.tile(np.arange(1, repeats + 1), K)
    modules = np.repeat(commanded, repeats, axis=0) + noise_mm * rng.standard_normal((n, 3))
    att = np.repeat(true_att, repeats, axis=0) + math.radians(noise_deg) * \
        rng.standard_normal((n, P, 3))
    for j in range(1, P + 1):
        if j not in platforms:
            att[:, j - 1] = np.nan
    rows = {"modules_mm": modules, "attitudes": att, "group": group, "repeat": repeat}
    settings = {"seed": seed, "noise_deg": noise_deg, "noise_mm": noise_mm,
                "repeats": int(repeats), "groups": K, "platforms": list(platforms)}
    return Simulation(Model(machine, errors), targets, commanded, true_att, rows,
                      dataset_from_arrays(**rows, source="<simulation>"), settings)


def write_simulation(sim: Simulation, dataset_path: str, truth_path: str) -> None:
    """Write the dataset CSV (SPEC §10.2) and the truth model JSON (SPEC §10.3)."""
    write_dataset(dataset_path, **sim.rows)
    write_model(truth_path, Model(sim.truth.machine, sim.truth.errors,
                                  simulation=dict(sim.settings)))
