"""Raw rig logs: their formats, reading and cleaning, and a simulator (SPEC §8, §12).

While the machine runs a gait the rig writes two kinds of logs:

- the **transducer log** (CSV ``t_s, L1_mm, L2_mm, L3_mm``): the module
  displacements (platform-1 sliders) at the transducer clock, typically 1 kHz;
- one **IMU log** per instrumented platform (CSV ``t_s`` and either
  ``qw, qx, qy, qz`` or ``alpha_deg, beta_deg, gamma_deg``), 50-1000 Hz.

Timing model (times in s; the transducer clock is the reference, "true" time t):

- the controller commands the nominal IK of the motion law, so the modules are
  at L(t) = IK_nominal(θ_law(t - lead)) and the true machine's platform j at
  θ_j(t) = FK_true,j(L(t)) (SPEC §8);
- IMU j takes sample i when its own clock reads s_i = i / rate_j; that clock
  reads t + o_j (the **clock offset** o_j), so the sample is taken at
  t_i = s_i - o_j, and it reports the attitude of t_i - τ_j (the **latency**
  τ_j, SPEC §12) through its mount and heading, R_meas = Rz(ψ_j) R_j M_j
  (SPEC §7.7), plus noise on the Euler angles (as :func:`hipcal.simulate.simulate`).

The reading stamped s is therefore the attitude of transducer time s - (o_j + τ_j):
a clock offset and a latency shift the log alike, and the logs alone show only
their sum (see :mod:`hipcal.ingest`). Dropped samples, injected outliers and
quaternion sign flips make the logs as untidy as a rig's.

:func:`read_transducer_log` and :func:`read_imu_log` read such logs for
:mod:`hipcal.ingest`: every cell checked (file, row, column named); rows out of
time order are sorted and exact duplicates dropped, with a note, only where that
is unambiguous; two different readings at one time stamp, a log that jumps back
in time (a clock reset, two recordings joined), a quaternion of non-unit norm or
a log of fewer than 10 rows are errors; q and -q are the same rotation; gaps
(dropped samples) are counted.

All angles are radians in code, degrees in files; :func:`raw_example` builds the
bundled example (``python -m hipcal.rawlogs`` rewrites its files).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hipcal.csvio import Table, read_table, write_table
from hipcal.data import MODULE_COLUMNS
from hipcal.errors import InputError, SolveError
from hipcal.kinematics import forward_kinematics, ik_jacobians
from hipcal.machine import Machine, default_machine
from hipcal.model import Model, write_model
from hipcal.motion import gait_attitudes
from hipcal.params import ErrorParameters
from hipcal.simulate import random_errors
from hipcal.transforms import euler_from_matrices, matrices_from_euler, wrap_angle

__all__ = ["ImuLog", "RawLogs", "simulate_raw_logs", "write_raw_logs", "TimeSeries",
           "read_transducer_log", "read_imu_log", "QUATERNION_COLUMNS", "EULER_COLUMNS",
           "TRANSDUCER_COLUMNS", "QUATERNION_NORM_TOLERANCE", "MIN_ROWS", "RAW_EXAMPLE",
           "raw_example", "raw_example_path", "write_raw_example"]

#: Transducer log columns.
TRANSDUCER_COLUMNS: tuple[str, ...] = ("t_s", *MODULE_COLUMNS)
#: IMU log attitude columns: a unit quaternion, scalar first.
QUATERNION_COLUMNS: tuple[str, str, str, str] = ("qw", "qx", "qy", "qz")
#: IMU log attitude columns: Euler angles as in the dataset (SPEC §2), degrees.
EULER_COLUMNS: tuple[str, str, str] = ("alpha_deg", "beta_deg", "gamma_deg")

#: A quaternion whose norm is farther than this from 1 is refused (not a unit quaternion).
QUATERNION_NORM_TOLERANCE = 1e-3
#: Fewest rows a log may have.
MIN_ROWS = 10
_GAP = 1.5  # an interval over 1.5 sample periods is a gap (dropped samples)
_FORMATS = ("quaternion", "euler")
_MAX_SAMPLES = 10_000_000  # per log: a typo becomes an error, not a MemoryError
_DT_RATE = 1e-6  # s, central difference of the motion law (exact to ~1e-12 rad/s)
#: Decimals written: time to 1 us, displacement to 1 nm, quaternion to 1e-10 (6e-9 deg),
#: Euler angles to 1e-8 deg.
_DIGITS = {"t_s": 6, "mm": 6, "q": 10, "deg": 8}

#: Motion law: commanded platform-1 attitudes (N, 3) rad at law times (N,) s.
MotionLaw = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class ImuLog:
    """One IMU's log as simulated.

    Attributes
    ----------
    platform : int
        Platform the IMU sits on (1 or 2).
    t_s : ndarray, shape (M,), s
        Time stamps on the IMU's own clock.
    attitudes : ndarray, shape (M, 3), rad
        The readings as Euler angles (noise and outliers included).
    quaternions : ndarray, shape (M, 4), or None
        The readings as written, (w, x, y, z), signs as written; None for an
        Euler-angle log.
    """

    platform: int
    t_s: np.ndarray
    attitudes: np.ndarray
    quaternions: np.ndarray | None = None

    @property
    def format(self) -> str:
        return "euler" if self.quaternions is None else "quaternion"


@dataclass(frozen=True, eq=False)
class RawLogs:
    """Simulated raw logs and the truth behind them.

    Attributes
    ----------
    t_s : ndarray, shape (N,), s
        Transducer time stamps (the reference clock).
    modules_mm : ndarray, shape (N, 3), mm
        Transducer readings (noise included).
    imus : dict of int to ImuLog
        One log per instrumented platform.
    truth : Model
        The true machine; ``truth.simulation`` holds the injected values (JSON-ready).
    motion : callable
        Commanded platform-1 attitudes (N, 3) rad at law times (N,) s.
    lead_s : float
        Law time 0 is transducer time ``lead_s``.
    latency_s, clock_offset_s, heading : dict of int to float
        Per IMU: latency τ (s), clock offset o (s), heading ψ (rad).
    mounts : dict of int to ndarray (3, 3)
        Mount rotation M of each IMU.
    """

    t_s: np.ndarray
    modules_mm: np.ndarray
    imus: dict[int, ImuLog]
    truth: Model
    motion: MotionLaw = field(repr=False)
    lead_s: float
    latency_s: dict[int, float]
    clock_offset_s: dict[int, float]
    heading: dict[int, float]
    mounts: dict[int, np.ndarray] = field(repr=False)

    @property
    def settings(self) -> dict:
        """The injected values (the truth file's ``simulation`` object)."""
        return dict(self.truth.simulation or {})

    def commands(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Module displacements (N, 3) mm and velocities (N, 3) mm/s at transducer times."""
        return _commands(self.truth.machine, self.motion, np.asarray(t_s, float) - self.lead_s)

    def platform_attitudes(self, platform: int, t_s: np.ndarray) -> np.ndarray:
        """True attitudes (N, 3) rad of ``platform`` at transducer times ``t_s`` (N,)."""
        t = np.asarray(t_s, dtype=float)
        modules, _ = self.commands(t)
        fk = forward_kinematics(self.truth.machine, self.truth.errors, modules, platform=platform,
                                guess=self.motion(t - self.lead_s))
        if not fk.success:
            raise SolveError(f"the true machine cannot reach the commanded displacements "
                             f"(platform {platform})")
        return fk.attitudes

    def readings(self, platform: int, t_s: np.ndarray) -> np.ndarray:
        """Noise-free readings (N, 3) rad of IMU ``platform`` taken at transducer times ``t_s``:
        the attitude of t - τ through the mount and heading (SPEC §7.7, §12)."""
        att = self.platform_attitudes(platform, np.asarray(t_s, float) - self.latency_s[platform])
        rz = Rotation.from_euler("z", self.heading[platform]).as_matrix()
        return euler_from_matrices(rz @ matrices_from_euler(att) @ self.mounts[platform])

    def direct_rows(self, t_s: np.ndarray, measured: np.ndarray) -> dict:
        """The dataset rows the truth gives directly at transducer times ``t_s`` (N,).

        ``measured`` (N, P) bool says which platforms each row carries. Returns the
        keyword arguments ``modules_mm`` (N, 3), ``velocities_mm_s`` (N, 3) and
        ``attitudes`` (N, P, 3) rad (NaN where not measured) of
        :func:`hipcal.data.dataset_from_arrays`, without noise.
        """
        t = np.asarray(t_s, dtype=float)
        mask = np.asarray(measured, dtype=bool)
        modules, vel = self.commands(t)
        att = np.full(mask.shape + (3,), np.nan)
        for j in range(mask.shape[1]):
            if mask[:, j].any():
                att[mask[:, j], j] = self.readings(j + 1, t[mask[:, j]])
        return {"modules_mm": modules, "velocities_mm_s": vel, "attitudes": att}


def _commands(machine: Machine, motion: MotionLaw, t_law: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Nominal-IK module displacements (N, 3) and their rates (N, 3) at law times (N,)."""
    theta = motion(t_law)
    rate = (motion(t_law + _DT_RATE) - motion(t_law - _DT_RATE)) / (2.0 * _DT_RATE)
    ik, dl_dtheta, _ = ik_jacobians(machine, None, theta, platform=1)
    return ik.modules, np.einsum("nia,na->ni", dl_dtheta, rate)


def _per_imu(value: float | Mapping[int, float] | Sequence[float], platforms: Sequence[int],
             name: str) -> dict[int, float]:
    """A per-IMU option: one number for all, a mapping platform -> value, or a sequence."""
    if isinstance(value, Mapping):
        missing = [j for j in platforms if j not in value]
        if missing:
            raise InputError(f"{name}: no value for IMU {missing[0]}")
        out = {j: value[j] for j in platforms}
    elif isinstance(value, str | bytes) or not isinstance(value, Sequence):
        out = {j: value for j in platforms}
    else:
        if len(value) != len(platforms):
            raise InputError(f"{name}: {len(value)} values for {len(platforms)} IMU(s)")
        out = dict(zip(platforms, value, strict=True))
    return out  # type: ignore[return-value]


def _finite(v: object, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or (positive and f <= 0) or (nonneg and f < 0):
        cond = " > 0" if positive else " >= 0" if nonneg else " finite"
        raise InputError(f"{name} must be{cond}, got {v!r}")
    return f


def _indices(spec: float | Sequence[int] | None, n: int, rng: np.random.Generator,
             name: str) -> np.ndarray:
    """Sorted sample indices: a fraction of ``n`` drawn at random, or explicit indices."""
    if spec is None:
        return np.zeros(0, dtype=int)
    if np.ndim(spec) == 0:
        frac = _finite(spec, name, nonneg=True)
        if frac >= 1:
            raise InputError(f"{name} as a fraction must be below 1, got {spec!r}")
        return np.sort(rng.choice(n, size=int(round(frac * n)), replace=False))
    idx = np.unique(np.asarray(spec, dtype=int))
    if idx.size and (idx[0] < 0 or idx[-1] >= n):
        raise InputError(f"{name}: sample index out of range 0..{n - 1}")
    return idx


def simulate_raw_logs(
    machine: Machine,
    errors: ErrorParameters,
    *,
    law: str | MotionLaw = "iso14242-paper",
    frequency_hz: float = 1.0,
    cycles: float = 5.0,
    lead_s: float = 0.1,
    transducer_rate_hz: float = 1000.0,
    imu_rate_hz: float | Mapping[int, float] | Sequence[float] = 200.0,
    latency_ms: float | Mapping[int, float] | Sequence[float] = 0.0,
    clock_offset_ms: float | Mapping[int, float] | Sequence[float] = 0.0,
    mount_deg: Mapping[int, Sequence[float]] | None = None,
    heading_deg: float | Mapping[int, float] | Sequence[float] = 0.0,
    noise_deg: float = 0.003,
    noise_mm: float = 0.001,
    dropped: float | Mapping[str | int, float | Sequence[int]] = 0.0,
    outliers: Sequence[tuple[int, int, float]] = (),
    sign_flips: float | Mapping[int, float | Sequence[int]] = 0.0,
    imu_format: str | Mapping[int, str] = "quaternion",
    platforms: Sequence[int] | None = None,
    seed: int = 0,
) -> RawLogs:
    """Simulate the transducer log and the IMU logs of the true machine ``(machine, errors)``.

    Parameters
    ----------
    law : str or callable
        A gait law of :mod:`hipcal.motion` run at ``frequency_hz``, or a callable
        giving the commanded platform-1 attitudes (N, 3) rad at law times (N,) s.
    cycles, lead_s : float
        The logs cover ``cycles / frequency_hz + 2 lead_s`` s; law time 0 is
        transducer time ``lead_s`` (the machine runs before and after).
    transducer_rate_hz, imu_rate_hz : float
        Sample rates; ``imu_rate_hz`` (and every per-IMU option below) is one value
        for all IMUs, a mapping platform -> value, or a sequence in platform order.
    latency_ms, clock_offset_ms : float or per IMU
        τ and o of the timing model (module docstring), ms.
    mount_deg : mapping platform -> (m_x, m_y, m_z), optional
        Mount angles of each IMU, deg (SPEC §7.7); default none.
    heading_deg : float or per IMU
        Heading ψ of each IMU, deg.
    noise_deg, noise_mm : float
        Std of the noise on each Euler angle of every IMU sample and on every
        transducer reading.
    dropped : float or mapping
        Samples missing from the logs: a fraction of every log, or a mapping
        ``"transducers"`` / platform -> fraction or explicit sample indices.
    outliers : sequence of (platform, index, size_deg)
        ``size_deg`` added to the three Euler angles of that IMU sample.
    sign_flips : float or mapping platform -> fraction or indices
        Quaternions written as -q (the same rotation).
    imu_format : {"quaternion", "euler"} or per IMU
    platforms : sequence of int, optional
        Instrumented platforms (default all).
    seed : int
        Seeds the noise, the random drops and the sign flips.

    Returns
    -------
    RawLogs
        Indices in ``truth.simulation`` refer to the samples before dropping.
    """
    platforms = tuple(platforms or range(1, machine.n_platforms + 1))
    if not platforms or any(j not in range(1, machine.n_platforms + 1) for j in platforms):
        raise InputError(f"platforms must be among 1..{machine.n_platforms}, got {platforms}")
    f = _finite(frequency_hz, "frequency_hz", positive=True)
    duration = _finite(cycles, "cycles", positive=True) / f + 2 * _finite(lead_s, "lead_s",
                                                                          nonneg=True)
    rate_tr = _finite(transducer_rate_hz, "transducer_rate_hz", positive=True)
    rates = {j: _finite(v, "imu_rate_hz", positive=True)
             for j, v in _per_imu(imu_rate_hz, platforms, "imu_rate_hz").items()}
    tau = {j: _finite(v, "latency_ms") / 1e3
           for j, v in _per_imu(latency_ms, platforms, "latency_ms").items()}
    off = {j: _finite(v, "clock_offset_ms") / 1e3
           for j, v in _per_imu(clock_offset_ms, platforms, "clock_offset_ms").items()}
    psi = {j: math.radians(_finite(v, "heading_deg"))
           for j, v in _per_imu(heading_deg, platforms, "heading_deg").items()}
    if duration * max(rate_tr, *rates.values()) > _MAX_SAMPLES:
        raise InputError(f"{duration:g} s of logs give more than {_MAX_SAMPLES} samples")
    fmts = _per_imu(imu_format, platforms, "imu_format")
    for j, v in fmts.items():
        if v not in _FORMATS:
            raise InputError(f"imu_format of IMU {j} must be one of {', '.join(_FORMATS)}, "
                             f"got {v!r}")
    mount_deg = dict(mount_deg or {})
    mounts = {j: Rotation.from_euler("ZYX", np.asarray(mount_deg.get(j, (0, 0, 0)),
                                                       float)[::-1], degrees=True).as_matrix()
              for j in platforms}
    sd_deg = _finite(noise_deg, "noise_deg", nonneg=True)
    sd_mm = _finite(noise_mm, "noise_mm", nonneg=True)
    if isinstance(law, str):
        name = law
        gait_attitudes(0.0, law, f)  # checks the name

        def motion(t: np.ndarray) -> np.ndarray:
            return gait_attitudes(t, name, f)
    else:
        motion, name = law, getattr(law, "__name__", "callable")

    rng = np.random.default_rng(seed)
    model = Model(machine, errors)
    raw = RawLogs(np.zeros(0), np.zeros((0, 3)), {}, model, motion, float(lead_s), tau, off,
                  psi, mounts)
    t_tr = np.arange(int(round(duration * rate_tr))) / rate_tr
    modules, _ = raw.commands(t_tr)
    modules = modules + sd_mm * rng.standard_normal(modules.shape)
    drops = dict(dropped) if isinstance(dropped, Mapping) else \
        {k: dropped for k in ("transducers", *platforms)}
    flips = dict(sign_flips) if isinstance(sign_flips, Mapping) else \
        {j: sign_flips for j in platforms}
    gone_tr = _indices(drops.get("transducers"), t_tr.size, rng, "dropped transducers")
    keep = np.setdiff1d(np.arange(t_tr.size), gone_tr)
    imus: dict[int, ImuLog] = {}
    record: dict = {"dropped": {"transducers": gone_tr.tolist()}, "sign_flips": {},
                    "outliers": []}
    for j in platforms:
        stamps = np.arange(int(round(duration * rates[j]))) / rates[j]
        att = raw.readings(j, stamps - off[j]) + math.radians(sd_deg) * \
            rng.standard_normal((stamps.size, 3))
        for (jj, i, size) in outliers:
            if jj == j:
                if not 0 <= i < stamps.size:
                    raise InputError(f"outlier sample {i} of IMU {j} out of range")
                att[i] += math.radians(size)
                record["outliers"].append({"imu": j, "index": int(i), "t_s": float(stamps[i]),
                                           "size_deg": float(size)})
        gone = _indices(drops.get(j), stamps.size, rng, f"dropped samples of IMU {j}")
        kept = np.setdiff1d(np.arange(stamps.size), gone)
        record["dropped"][str(j)] = gone.tolist()
        q = None
        if fmts[j] == "quaternion":
            xyzw = Rotation.from_matrix(matrices_from_euler(att)).as_quat()
            q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
            q *= np.where(q[:, :1] < 0, -1.0, 1.0)  # canonical w >= 0, then the flips
            flip = _indices(flips.get(j), stamps.size, rng, f"sign flips of IMU {j}")
            q[flip] *= -1.0
            record["sign_flips"][str(j)] = flip.tolist()
            q = q[kept]
        imus[j] = ImuLog(j, stamps[kept], att[kept], q)

    def per(d: dict[int, float], scale: float) -> dict[str, float]:
        return {str(j): float(v) * scale for j, v in d.items()}

    settings = {
        "kind": "raw-logs", "law": name, "frequency_hz": f, "cycles": float(cycles),
        "lead_s": float(lead_s), "transducer_rate_hz": rate_tr,
        "imu_rate_hz": per(rates, 1.0), "latency_ms": per(tau, 1e3),
        "clock_offset_ms": per(off, 1e3),
        "apparent_shift_ms": {str(j): (tau[j] + off[j]) * 1e3 for j in platforms},
        "mount_deg": {str(j): [float(x) for x in mount_deg.get(j, (0.0, 0.0, 0.0))]
                      for j in platforms},
        "heading_deg": per(psi, 180.0 / math.pi), "imu_format": {str(j): fmts[j]
                                                                 for j in platforms},
        "noise_deg": sd_deg, "noise_mm": sd_mm, "seed": int(seed), **record,
    }
    return RawLogs(t_tr[keep], modules[keep], imus, Model(machine, errors, simulation=settings),
                   motion, float(lead_s), tau, off, psi, mounts)


def _cells(values: np.ndarray, digits: int) -> list[str]:
    """Fixed-decimal text cells without '-0'."""
    cells = np.char.mod(f"%.{digits}f", np.asarray(values, dtype=float)).tolist()
    zero = "-0." + "0" * digits
    return [c[1:] if c == zero else c for c in cells]


def write_raw_logs(raw: RawLogs, folder: str | Path, *, truth: bool = True) -> dict[str, Path]:
    """Write ``transducers.csv``, ``imu<j>.csv`` and (with ``truth``) ``truth.json``.

    Returns the paths by name (``"transducers"``, ``"1"``, ``"2"``, ``"truth"``).
    """
    folder = Path(folder)
    paths = {"transducers": folder / "transducers.csv"}
    write_table(paths["transducers"], TRANSDUCER_COLUMNS,
                [_cells(raw.t_s, _DIGITS["t_s"])] +
                [_cells(raw.modules_mm[:, m], _DIGITS["mm"]) for m in range(3)])
    for j, log in raw.imus.items():
        paths[str(j)] = folder / f"imu{j}.csv"
        if log.quaternions is not None:
            header, cols = QUATERNION_COLUMNS, [_cells(log.quaternions[:, c], _DIGITS["q"])
                                                for c in range(4)]
        else:
            header, cols = EULER_COLUMNS, [_cells(np.rad2deg(log.attitudes[:, a]),
                                                  _DIGITS["deg"]) for a in range(3)]
        write_table(paths[str(j)], ("t_s", *header), [_cells(log.t_s, _DIGITS["t_s"]), *cols])
    if truth:
        paths["truth"] = folder / "truth.json"
        write_model(paths["truth"], raw.truth)
    return paths


# ----------------------------------------------------------------------------- reading


@dataclass(frozen=True, eq=False)
class TimeSeries:
    """A log as read and cleaned.

    Attributes
    ----------
    name : str
        The file (or table) it came from.
    t_s : ndarray, shape (N,), s
        Strictly increasing time stamps (the log's own clock).
    values : ndarray, shape (N, 3)
        Module displacements (mm), or attitudes (alpha, beta, gamma) in rad.
    period_s : float
        Median sample interval.
    gaps : tuple of (float, int)
        (time before the gap, samples missing) for every interval over 1.5 periods.
    notes : tuple of str
        What cleaning did (rows sorted, duplicates dropped).
    """

    name: str
    t_s: np.ndarray
    values: np.ndarray
    period_s: float
    gaps: tuple[tuple[float, int], ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def dropped(self) -> int:
        """Samples missing in the gaps."""
        return int(sum(n for _, n in self.gaps))


def _table(source: str | Path | Table) -> Table:
    return source if isinstance(source, Table) else read_table(source)


def _clean(name: str, t: np.ndarray, values: np.ndarray, same: float) -> TimeSeries:
    """Sort, drop exact duplicates, refuse what cannot be sorted out; find gaps.

    ``same`` is the tolerance under which two rows' values are one reading.
    """
    notes: list[str] = []
    rows = np.arange(t.size) + 1  # file rows, for messages
    t_file = t
    steps = np.diff(t)
    back = np.flatnonzero(steps < 0)
    forward = steps[steps > 0]
    period_file = float(np.median(forward)) if forward.size else 0.0
    if back.size:
        order = np.argsort(t, kind="stable")
        t, values, rows = t[order], values[order], rows[order]
    dup = np.flatnonzero(np.diff(t) == 0)
    if dup.size:
        differ = np.abs(values[dup + 1] - values[dup]).max(axis=1) > same
        if differ.any():
            i = int(dup[np.argmax(differ)])
            raise InputError(f"two different readings at t_s = {t[i]:g} s (also row "
                             f"{rows[i]}); cannot tell which is right", file=name,
                             row=int(rows[i + 1]), column="t_s")
        notes.append(f"{name}: dropped {dup.size} duplicate row(s) (same time stamp and "
                     f"values), first row {rows[dup[0] + 1]}")
        keep = np.ones(t.size, dtype=bool)
        keep[dup + 1] = False
        t, values, rows = t[keep], values[keep], rows[keep]
    if t.size < MIN_ROWS:
        raise InputError(f"log too short: {t.size} rows, at least {MIN_ROWS} are needed",
                         file=name)
    dt = np.diff(t)
    period = float(np.median(dt))
    if back.size:
        # A few rows swapped sort back into the log's own period; a clock reset or two
        # recordings joined jump far back or interleave into short intervals.
        if -steps[back].min() > 10 * period_file or dt.min() < 0.5 * period_file:
            i = int(back[np.argmin(steps[back])])
            raise InputError(f"time stamps jump back from {t_file[i]:g} to {t_file[i + 1]:g} s; "
                             f"sorted, they leave intervals of {dt.min():.3g} s (the period is "
                             f"{period:.3g} s): the log seems to join two recordings", file=name,
                             row=i + 2, column="t_s")
        notes.append(f"{name}: {back.size} row(s) out of time order (first row {back[0] + 2}); "
                     f"sorted by t_s")
    big = np.flatnonzero(dt > _GAP * period)
    gaps = tuple((float(t[i]), int(round(dt[i] / period)) - 1) for i in big)
    return TimeSeries(name, t, values, period, gaps, tuple(notes))


def read_transducer_log(source: str | Path | Table) -> TimeSeries:
    """Read a transducer log (CSV ``t_s, L1_mm, L2_mm, L3_mm``; other columns ignored)."""
    table = _table(source)
    table.require(("t_s", *MODULE_COLUMNS))
    t = table.column("t_s")
    values = np.column_stack([table.column(c) for c in MODULE_COLUMNS])
    return _clean(table.path, t, values, 0.0)


def read_imu_log(source: str | Path | Table) -> TimeSeries:
    """Read an IMU log: ``t_s`` and a unit quaternion ``qw, qx, qy, qz`` (either sign) or
    Euler angles ``alpha_deg, beta_deg, gamma_deg`` (SPEC §2); values returned as Euler
    angles in rad."""
    table = _table(source)
    table.require(("t_s",))
    has_q = [c for c in QUATERNION_COLUMNS if table.has(c)]
    has_e = [c for c in EULER_COLUMNS if table.has(c)]
    if has_q and has_e:
        raise InputError("both quaternion and Euler-angle columns; give one set",
                         file=table.path)
    cols = QUATERNION_COLUMNS if has_q else EULER_COLUMNS
    if not has_q and not has_e:
        raise InputError(f"missing attitude columns: need {', '.join(QUATERNION_COLUMNS)} or "
                         f"{', '.join(EULER_COLUMNS)}; the header has {', '.join(table.header)}",
                         file=table.path)
    table.require(cols)
    t = table.column("t_s")
    v = np.column_stack([table.column(c) for c in cols])
    if has_q:
        norm = np.linalg.norm(v, axis=1)
        bad = np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"quaternion norm {norm[i]:.6g}, expected 1 (a unit quaternion "
                             f"w, x, y, z)", file=table.path, row=i + 1, column="qw")
        # q and -q are one rotation: scipy's Euler angles do not depend on the sign.
        att = Rotation.from_quat(v[:, [1, 2, 3, 0]]).as_euler("ZYX")[:, ::-1]
    else:
        att = wrap_angle(np.deg2rad(v))
    return _clean(table.path, t, att, 1e-9)


# ----------------------------------------------------------------------------- bundled example

#: The bundled raw-log example (``src/hipcal/examples/raw/``): the truth and what was injected.
RAW_EXAMPLE: dict = {
    "error_seed": 12, "seed": 12, "cycles": 5, "lead_s": 0.1,
    "transducer_rate_hz": 1000.0, "imu_rate_hz": {1: 200.0, 2: 150.0},
    "latency_ms": {1: 4.0, 2: 6.5}, "clock_offset_ms": {1: 18.0, 2: -9.5},
    "mount_deg": {1: (0.8, -1.1, 0.6), 2: (-0.7, 0.9, 1.2)},
    "heading_deg": {1: 37.0, 2: -112.0},
    "imu_format": {1: "quaternion", 2: "euler"},
    # Dropped: transducers 0.2 % at random and a burst of 5 (t = 2.500-2.504 s); each IMU
    # 1 % at random, IMU 1 also the sample at law time 3.4 s (group 5, repeat 4 when
    # ingest removes the clock offset).
    "dropped": {"transducers": 0.002, "burst": (2500, 5), 1: 0.01, 2: 0.01},
    "drop_at_s": {1: 3.4},
    # One outlier of 0.4 deg on each Euler angle of IMU 1 at law time 1.7 s (group 8, repeat 2).
    "outlier_at_s": {1: (1.7, 0.4)},
    "sign_flips": {1: 0.3},
}


def raw_example() -> RawLogs:
    """The bundled raw-log example (deterministic): :data:`RAW_EXAMPLE` on the default machine,
    errors drawn from the priors, iso14242-paper gait at 1 Hz."""
    ex = RAW_EXAMPLE
    m = default_machine()
    rng = np.random.default_rng(ex["seed"])
    n_tr = int(round((ex["cycles"] + 2 * ex["lead_s"]) * ex["transducer_rate_hz"]))
    start, length = ex["dropped"]["burst"]
    tr = np.union1d(rng.choice(n_tr, int(round(ex["dropped"]["transducers"] * n_tr)),
                               replace=False), np.arange(start, start + length))
    dropped: dict = {"transducers": tr}
    outliers = []
    for j in (1, 2):
        rate, o = ex["imu_rate_hz"][j], ex["clock_offset_ms"][j] / 1e3
        n = int(round((ex["cycles"] + 2 * ex["lead_s"]) * rate))
        idx = rng.choice(n, int(round(ex["dropped"][j] * n)), replace=False)
        if j in ex["drop_at_s"]:  # the sample ingest would pick at this time
            idx = np.append(idx, int(round((ex["lead_s"] + ex["drop_at_s"][j] + o) * rate)))
        if j in ex["outlier_at_s"]:
            t, size = ex["outlier_at_s"][j]
            at = int(round((ex["lead_s"] + t + o) * rate))
            idx = idx[idx != at]
            outliers.append((j, at, size))
        dropped[j] = idx
    return simulate_raw_logs(
        m, random_errors(m, ex["error_seed"]), cycles=ex["cycles"], lead_s=ex["lead_s"],
        transducer_rate_hz=ex["transducer_rate_hz"], imu_rate_hz=ex["imu_rate_hz"],
        latency_ms=ex["latency_ms"], clock_offset_ms=ex["clock_offset_ms"],
        mount_deg=ex["mount_deg"], heading_deg=ex["heading_deg"], dropped=dropped,
        outliers=outliers, sign_flips=ex["sign_flips"], imu_format=ex["imu_format"],
        seed=ex["seed"])


def raw_example_path(name: str = "transducers") -> Path:
    """Path of a bundled raw-log file: ``transducers``, ``1``, ``2`` (IMU logs) or ``truth``."""
    files = {"transducers": "transducers.csv", "1": "imu1.csv", "2": "imu2.csv",
             "truth": "truth.json"}
    if str(name) not in files:
        raise InputError(f"raw example file must be one of {', '.join(files)}, got {name!r}")
    return Path(str(resources.files("hipcal").joinpath("examples", "raw", files[str(name)])))


def write_raw_example(folder: str | Path) -> dict[str, Path]:
    """Write the bundled raw-log example (logs and truth) into ``folder``."""
    return write_raw_logs(raw_example(), folder)


if __name__ == "__main__":  # pragma: no cover
    write_raw_example(Path(__file__).parent / "examples" / "raw")
