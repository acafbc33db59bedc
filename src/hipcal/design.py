"""A calibration experiment design and its noise-free dataset (issue 4, issue 9; SPEC §7.7).

A :class:`Design` says what a lab commands and how it measures: the target
attitudes of platform 1, the module displacements commanded for them, where
every platform then sits at the nominal machine, the attitude noise and rows
per group, the sensor model and the reference rows. :func:`design_dataset` is
the one way to turn it into the noise-free :class:`hipcal.data.Dataset` at the
nominal machine that Jacobians, identifiability and predicted accuracy are
computed on (the planner, ``hipcal identifiability --poses`` and the prediction
for a measured dataset all use it).

A design is built from poses (:func:`design_from_poses`), read off a measured
dataset (:func:`design_from_dataset`: its groups, counts, sigma, runs, times and
reference rows are kept, its measured attitudes replaced by nominal FK), or
chosen by :func:`hipcal.plan.plan_poses`.

The sensor part of a design (which sensor models exist, which can be planned,
the parameter layout on a dataset, the sensor errors a simulated calibration
draws) is at the end of this module: the one place the planner and the
prediction use :mod:`hipcal.sensor`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

# hipcal.sensor by its module name: every use is in the last section of this module.
from hipcal import sensor as sensor_model
from hipcal.data import Dataset, dataset_from_arrays
from hipcal.errors import InputError, check_noise_deg
from hipcal.kinematics import OK, forward_kinematics, inverse_kinematics
from hipcal.machine import Machine

__all__ = ["REFERENCE_SIGMA_DEG", "PLAN_SENSORS", "Design", "design_dataset", "design_from_poses",
           "design_from_dataset", "nominal_platform_attitudes", "home_pose", "check_noise",
           "check_sensor", "check_settings", "sensor_part", "simulated_sensor"]

#: Std of a reference row (an absolute attitude from a fixture), deg (SPEC §7.7).
REFERENCE_SIGMA_DEG = 0.01


@dataclass(frozen=True, eq=False)
class Design:
    """A calibration experiment design: the poses to command and how they are measured.

    Attributes
    ----------
    targets : ndarray, shape (K, 3)
        Target attitudes of platform 1, rad (read off a dataset: the nominal FK of
        platform 1, NaN where it was not measured).
    modules : ndarray, shape (K, 3)
        Module displacements commanded, mm.
    platform_attitudes : ndarray, shape (K, P, 3)
        Attitude of each platform at these displacements, nominal machine, rad; NaN
        where a platform is not measured.
    noise_deg : float
        Attitude std of one measurement row, deg.
    repeats : int
        Rows measured and averaged per group.
    sensor : str
        Attitude sensor model of the calibration (SPEC §7.7).
    reference : {"home", "rows"} or None
        ``"home"``: one reference row per platform at home is added (a fixture pins
        one platform at a time); ``"rows"``: the dataset's own reference rows.
    reference_sigma_deg : float
        Std of a ``"home"`` reference row, deg.
    rows : Dataset or None
        The measured dataset a design was read off (:func:`design_from_dataset`):
        its groups, counts, sigma, runs, times and reference rows are the design's.
    """

    targets: np.ndarray
    modules: np.ndarray
    platform_attitudes: np.ndarray
    noise_deg: float
    repeats: int = 1
    sensor: str = "ideal"
    reference: str | None = None
    reference_sigma_deg: float = REFERENCE_SIGMA_DEG
    rows: Dataset | None = None

    @property
    def groups(self) -> int:
        """Pose groups K (reference rows at home not counted)."""
        return int(self.modules.shape[0])

    @property
    def noise(self) -> float:
        """Attitude std of a group mean, rad: ``noise_deg / sqrt(repeats)``."""
        return math.radians(self.noise_deg) / math.sqrt(self.repeats)


def nominal_platform_attitudes(machine: Machine, modules: np.ndarray, guess: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Where every platform sits at ``modules`` on the nominal machine.

    Platform 1 is taken at ``guess`` (its target: the displacements are its nominal
    IK); platforms 2..P at nominal FK started from ``guess``.

    Parameters
    ----------
    machine : Machine
    modules : ndarray, shape (N, 3)
        Module displacements, mm (non-finite rows count as unreachable).
    guess : ndarray, shape (N, 3)
        Platform-1 attitudes, rad.

    Returns
    -------
    attitudes : ndarray, shape (N, P, 3)
        Rad; NaN where not reached.
    ok : ndarray of bool, shape (N,)
        Every platform reached.
    """
    n, P = modules.shape[0], machine.n_platforms
    out = np.full((n, P, 3), np.nan)
    ok = np.isfinite(modules).all(axis=1)
    out[:, 0] = np.where(ok[:, None], guess, np.nan)
    for j in range(2, P + 1):
        if ok.any():
            fk = forward_kinematics(machine, None, modules[ok], platform=j, guess=guess[ok])
            out[ok, j - 1] = fk.attitudes
        ok &= np.isfinite(out[:, j - 1]).all(axis=1)
    return out, ok


def home_pose(machine: Machine, *, strict: bool = False
              ) -> tuple[np.ndarray, np.ndarray, bool]:
    """The home pose (platform 1 at zero attitude) on the nominal machine.

    Parameters
    ----------
    machine : Machine
    strict : bool
        Raise :class:`InputError` when a platform cannot reach it.

    Returns
    -------
    modules : ndarray, shape (1, 3)
        Its nominal IK, mm (NaN when unreachable).
    attitudes : ndarray, shape (1, P, 3)
        Every platform's attitude there, rad.
    ok : bool
        Every platform reaches it.
    """
    ik = inverse_kinematics(machine, None, np.zeros((1, 3)), platform=1)
    if strict:
        ik.raise_on_failure("home pose")
    att, ok = nominal_platform_attitudes(machine, ik.modules, np.zeros((1, 3)))
    if strict and not ok.all():
        raise InputError("the home pose is not reachable for every platform")
    return ik.modules, att, bool(ok.all())


def design_from_poses(machine: Machine, poses: np.ndarray, *, modules: bool = False,
                      noise_deg: float, repeats: int = 1, sensor: str = "ideal",
                      reference: str | None = None, what: str = "design pose") -> Design:
    """A design measuring every platform at each of ``poses`` (nominal machine).

    Parameters
    ----------
    machine : Machine
    poses : array-like, shape (K, 3)
        Target attitudes of platform 1 (rad), or with ``modules=True`` module
        displacements (mm).
    modules : bool
        ``poses`` holds module displacements (the targets are their nominal FK).
    noise_deg, repeats, sensor, reference :
        As :class:`Design` (not checked here: :func:`check_noise`, :func:`check_sensor`).
    what : str
        How error messages name a pose (``design pose 3: ...``).

    Raises
    ------
    InputError
        Not (K, 3) finite numbers, or a pose some platform cannot reach.
    """
    arr = np.atleast_2d(np.asarray(poses, dtype=float))
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise InputError(f"a design is (K, 3) {'module displacements' if modules else 'attitudes'}"
                         f", got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError("a design must hold finite numbers")
    if modules:
        mod = arr
        fk = forward_kinematics(machine, None, mod, platform=1)
        fk.raise_on_failure(what)
        att = fk.attitudes
    else:
        att = arr
        ik = inverse_kinematics(machine, None, att, platform=1)
        ik.raise_on_failure(what)
        mod = ik.modules
    plat, ok = nominal_platform_attitudes(machine, mod, att)
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        raise InputError(f"{what} {k + 1}: a platform cannot reach the module displacements")
    return Design(targets=att, modules=mod, platform_attitudes=plat, noise_deg=noise_deg,
                  repeats=repeats, sensor=sensor, reference=reference)


def design_from_dataset(machine: Machine, dataset: Dataset, *, noise_deg: float,
                        sensor: str = "ideal") -> Design:
    """The design of a measured dataset: its displacements, groups and reference rows.

    Keeps the dataset's module displacements, measured-platform mask, counts,
    ``sigma_deg``, runs, times and reference rows; the attitudes are those nominal
    FK gives for the displacements (the measured ones are not used).

    Parameters
    ----------
    machine : Machine
    dataset : Dataset
    noise_deg : float
        Attitude std of one row where the dataset gives no ``sigma_deg``, deg.
    sensor : {"ideal", "imu", "imu+drift", "imu+tilt"}

    Raises
    ------
    InputError
        A bad noise or sensor, or a platform count that is not the machine's.
        Also the nominal machine that cannot reach a group's displacements.
    """
    check_noise_deg(noise_deg)
    check_sensor(sensor, planned=False)
    if dataset.n_platforms != machine.n_platforms:
        raise InputError(f"the dataset has {dataset.n_platforms} platform(s), the machine "
                         f"{machine.n_platforms}", file=dataset.source)
    att = np.full_like(dataset.attitudes, np.nan)
    for j in range(machine.n_platforms):
        sel = dataset.measured[:, j]
        if sel.any():
            fk = forward_kinematics(machine, None, dataset.modules_mm[sel], platform=j + 1)
            if not fk.success:
                k = int(np.flatnonzero(sel)[np.flatnonzero(fk.status != OK)[0]])
                raise InputError(f"group {dataset.group[k]}: the nominal machine cannot reach "
                                 f"the module displacements (platform {j + 1})",
                                 file=dataset.source)
            att[sel, j] = fk.attitudes
    return Design(targets=att[:, 0], modules=dataset.modules_mm, platform_attitudes=att,
                  noise_deg=float(noise_deg), repeats=1, sensor=sensor,
                  reference="rows" if bool(dataset.reference.any()) else None, rows=dataset)


def design_dataset(machine: Machine, design: Design) -> Dataset:
    """The noise-free dataset of ``design`` at the nominal machine.

    One group per pose (one row each: ``repeats`` enters the noise of a group,
    :attr:`Design.noise`), every platform measured at its nominal attitude, then
    with ``reference="home"`` one reference row per platform at home (std
    ``reference_sigma_deg``). A run column (all 1) when the sensor model or the
    reference rows need one. A design read off a dataset keeps that dataset's rows,
    with the nominal attitudes.

    Returns
    -------
    Dataset
        Source ``"<design>"``.

    Raises
    ------
    InputError
        Reference rows at a home pose some platform cannot reach.
    """
    if design.rows is not None:
        return dataclasses.replace(design.rows, attitudes=design.platform_attitudes)
    P = machine.n_platforms
    mod = np.asarray(design.modules, float)
    att = np.asarray(design.platform_attitudes, float)
    n = mod.shape[0]
    ref = np.zeros(n, dtype=int)
    sigma = np.full(n, np.nan)
    if design.reference == "home":
        home, hatt, _ = home_pose(machine, strict=True)
        ref_att = np.full((P, P, 3), np.nan)
        for j in range(P):
            ref_att[j, j] = hatt[0, j]
        mod = np.vstack([mod, np.repeat(home, P, axis=0)])
        att = np.concatenate([att, ref_att])
        ref = np.concatenate([ref, np.ones(P, dtype=int)])
        sigma = np.concatenate([sigma, np.full(P, math.radians(design.reference_sigma_deg))])
    use_run = design.sensor != "ideal" or design.reference is not None
    return dataset_from_arrays(modules_mm=mod, attitudes=att, reference=ref, sigma=sigma,
                               run=np.ones(mod.shape[0], dtype=int) if use_run else None,
                               source="<design>")


def check_noise(noise_deg: float, repeats: int) -> tuple[float, int]:
    """``(noise_deg, repeats)`` as float and int, checked (> 0, a positive integer)."""
    check_noise_deg(noise_deg)          # the estimator's own check, floor included
    if isinstance(repeats, bool) or int(repeats) != repeats or repeats < 1:
        raise InputError(f"must be a positive integer, got {repeats}", option="repeats")
    return float(noise_deg), int(repeats)



def check_settings(noise_deg: float, repeats: int, sensor: str, reference: str | None
                   ) -> tuple[float, int]:
    """Check the settings of a design to plan or predict: :func:`check_noise`, then
    :func:`check_sensor`; returns ``(noise_deg, repeats)`` as float and int."""
    noise_deg, repeats = check_noise(noise_deg, repeats)
    check_sensor(sensor, reference)
    return noise_deg, repeats

# ----------------------------------------------------------------------------------------
# the sensor part of a design: the one place hipcal.design, hipcal.predict and hipcal.plan
# use hipcal.sensor


#: Sensor models a plan can assume (drift needs the timing of a real run).
PLAN_SENSORS: tuple[str, ...] = tuple(n for n, m in sensor_model.SENSOR_MODELS.items()
                                      if m.plannable)


def check_sensor(sensor: str, reference: str | None = None, *, planned: bool = True) -> None:
    """Check a design's sensor model (and reference rows).

    Parameters
    ----------
    sensor : str
        One of :data:`hipcal.sensor.SENSOR_MODELS`; with ``planned`` one of
        :data:`PLAN_SENSORS`.
    reference : {"home"}, optional
    planned : bool
        The design is to be planned or simulated (no drift: it needs the timing of a
        real run); False for a design read off a dataset.
    """
    kinds = sensor_model.SENSOR_MODELS
    if sensor not in kinds:
        raise InputError(f"must be one of {', '.join(kinds)}, got {sensor!r}", option="sensor")
    if not planned:
        return
    if sensor not in PLAN_SENSORS:
        raise InputError(f"{sensor} cannot be planned: the drift depends on the timing "
                         f"of a real run; plan with one of {', '.join(PLAN_SENSORS)}",
                         option="sensor")
    if reference not in (None, "home"):
        raise InputError(f"must be 'home', got {reference!r}", option="reference")


def sensor_part(sensor: str, dataset: Dataset) -> sensor_model.SensorLayout:
    """The sensor parameters of model ``sensor`` on a design's ``dataset`` (their layout)."""
    return sensor_model.sensor_layout(sensor, dataset)


def simulated_sensor(sensor: str) -> dict[str, float | int | None]:
    """Sensor errors a simulated calibration of a design draws, as
    :func:`hipcal.simulate.simulate` arguments: mounts from their prior and one run (a
    random heading) with an IMU; a base tilt from its prior for ``imu+tilt``."""
    return {"imu_mount_deg": 0.0, "runs": None, "base_tilt_deg": 0.0,
            **sensor_model.sensor_model(sensor).simulate_options()}
