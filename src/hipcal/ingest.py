"""Raw rig logs to a calibration dataset (``hipcal ingest``; SPEC §7.1, §10.2, §12).

Inputs: the transducer log (the reference clock) and one log per IMU, read and
cleaned by :mod:`hipcal.rawlogs` (which also has the timing model and a
simulator); docs/ingest.md has the formats and the method at length. The steps:

1. **Clock.** The reading of IMU j stamped s is the platform attitude of transducer
   time s - d_j, d_j = o_j + τ_j (clock offset plus latency). The logs show only
   that sum, the *apparent shift* d_j, found by fitting the measured |ω|²
   (invariant to the IMU's mount and heading) to the |ω|² the transducers imply
   through the kinematics, θ̇ = (∂L/∂θ)⁻¹ v, ω = B(θ) θ̇ (SPEC §12): a correlation
   search on a 0.5 ms grid, then Gauss-Newton on (gain, offset, shift). The clock
   offset c_j removed from the IMU stamps is
   ``clock_offset_ms`` as given (a sync event; the data keep the latency d_j - c_j
   for ``calibrate --sensor imu+latency``); or d_j - ``latency_ms`` (the offset
   *found*; the data keep the declared latency); or d_j with ``align_clocks``
   (no delay left); by default 0 (one clock), with a warning when d_j is not a
   plausible latency. Removing d_j by default would remove the latency with the
   offset: nothing in the logs tells the two apart.
2. **Sample times.** Gait mode: ``groups`` equally spaced phases per cycle from
   the law's phase 0 (first harmonic of the transducer log against the law's
   nominal-IK commands), cycles -> ``repeat``; per IMU the sample nearest each
   time, within half a period (none across a dropout). Dwell mode: each span where
   every module rests for ``dwell_s`` is a group, its IMU samples the repeats.
3. **Transducers at the IMU stamps** (the readings are never resampled): module
   displacements and velocities by a local quadratic least-squares fit.
4. **Outliers and scatter.** Per group and platform, each repeat's deviation
   from the repeats' median (of the reading minus the nominal FK at its own
   displacements, so module jitter between cycles is not taken for sensor
   error); beyond ``outlier_k`` robust std (1.4826 MAD pooled over the data, at
   least the floor) it is rejected and reported. ``sigma_deg`` of a group: the
   pooled std of its kept repeats, never below ``sigma_floor_deg``; the pooled
   value of all groups for a group of one.

Two IMUs sampled at the same times share rows; otherwise each IMU's samples make
their own groups (g for IMU 1, ``groups`` + g for IMU 2), because every attitude
of a group must belong to the group's module displacements.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hipcal.csvio import Table
from hipcal.data import Dataset, dataset_from_arrays, write_dataset
from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, ik_jacobians, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.model import Model
from hipcal.motion import gait_attitudes
from hipcal.rawlogs import MIN_ROWS, TimeSeries, read_imu_log, read_transducer_log
from hipcal.transforms import body_rates, wrap_angle

__all__ = ["ClockEstimate", "Outlier", "MissingRepeat", "IngestResult", "local_fit",
           "apparent_shift", "ingest", "parse_per_imu", "SIGMA_FLOOR_DEG"]

#: Default floor of ``sigma_deg`` (deg): the paper's best repeatability.
SIGMA_FLOOR_DEG = 0.001
_MIN_CORRELATION = 0.9
_CHUNK = 4096  # poses per ik_jacobians call
_DWELL_TRIM_S = 0.05  # dwell ends dropped (settling, IMU latency)


# ----------------------------------------------------------------------------- fitting


def local_fit(t: np.ndarray, y: np.ndarray, q: np.ndarray, half_width_s: float, *,
              period_s: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value and rate of samples ``y`` at query times ``q`` by local quadratic least squares.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Increasing sample times, s.
    y : ndarray, shape (N, C)
        Samples.
    q : ndarray, shape (Q,)
        Query times, s.
    half_width_s : float
        The fit uses the samples within ``half_width_s`` of the query time.
    period_s : float, optional
        Sample period (default the median interval): a window with fewer than half
        the samples it should hold (a long gap) is refused.

    Returns
    -------
    value, rate : ndarray, shape (Q, C)
        Fitted value and first derivative (per s); NaN where refused.
    ok : ndarray of bool, shape (Q,)
        The window lies inside the samples, holds at least two samples on each
        side of the query time and half the samples it should.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    q = np.atleast_1d(np.asarray(q, dtype=float))
    h = float(half_width_s)
    period = float(np.median(np.diff(t))) if period_s is None else period_s
    lo = np.searchsorted(t, q - h, "left")
    hi = np.searchsorted(t, q + h, "right")
    width = int((hi - lo).max()) if q.size else 0
    idx = lo[:, None] + np.arange(width)[None, :]
    use = idx < hi[:, None]
    idx = np.minimum(idx, t.size - 1)
    x = np.where(use, (t[idx] - q[:, None]) / h, 0.0)  # (Q, W), scaled to [-1, 1]
    ok = ((q - h >= t[0]) & (q + h <= t[-1]) & ((use & (x < 0)).sum(1) >= 2)
          & ((use & (x > 0)).sum(1) >= 2) & (use.sum(1) >= 0.5 * (2 * h / period)))
    value = np.full((q.size, y.shape[1]), np.nan)
    rate = value.copy()
    if ok.any():
        xo, uo, io = x[ok], use[ok], idx[ok]
        v = np.stack([np.ones_like(xo), xo, xo * xo], axis=-1)  # (Q', W, 3)
        vw = v * uo[..., None]
        coef = np.linalg.solve(np.einsum("qwa,qwb->qab", vw, v),
                               np.einsum("qwa,qwc->qac", vw, y[io]))  # (Q', 3, C)
        value[ok], rate[ok] = coef[:, 0], coef[:, 1] / h
    return value, rate, ok


def _speed2(att: np.ndarray, rate: np.ndarray) -> np.ndarray:
    """|ω|² of Euler attitudes (M, 3) and rates (M, 3): ω = B(θ) θ̇, body axes (SPEC §12)."""
    w = np.einsum("mab,mb->ma", body_rates(att), rate)
    return np.einsum("ma,ma->m", w, w)


def _implied_speed2(model: Model, tr: TimeSeries, platform: int, half_width_s: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """|ω|² of ``platform`` that the transducers imply through the model's kinematics, on a
    grid of transducer times about 2 ms apart (|ω|² is smooth: linear interpolation on it
    errs by < 1e-4 relative): (times (M,), |ω|² (M,))."""
    grid = tr.t_s[::max(1, int(round(2e-3 / tr.period_s)))]
    pos, vel, ok = local_fit(tr.t_s, tr.values, grid, half_width_s, period_s=tr.period_s)
    fk = forward_kinematics(model.machine, model.errors, pos[ok], platform=platform)
    good = fk.status == 0
    t, att, vel = grid[ok][good], fk.attitudes[good], vel[ok][good]
    out = np.empty(t.size)
    for a in range(0, t.size, _CHUNK):  # ik_jacobians also makes dL/deps: bound the memory
        b = slice(a, a + _CHUNK)
        _, dl_dtheta, _ = ik_jacobians(model.machine, model.errors, att[b], platform=platform)
        out[b] = _speed2(att[b], np.linalg.solve(dl_dtheta, vel[b][..., None])[..., 0])
    return t, out


def _measured_speed2(imu: TimeSeries) -> tuple[np.ndarray, np.ndarray]:
    """|ω|² the IMU log shows, at its samples: (times (M,), |ω|² (M,))."""
    half = max(0.015, 3.5 * imu.period_s)
    att, rate, ok = local_fit(imu.t_s, np.unwrap(imu.values, axis=0), imu.t_s, half,
                              period_s=imu.period_s)
    return imu.t_s[ok], _speed2(att[ok], rate[ok])


def apparent_shift(model: Model, tr: TimeSeries, imu: TimeSeries, platform: int, *,
                   center_s: float = 0.0, search_s: float = 0.1, half_width_s: float = 0.01
                   ) -> tuple[float, float, float]:
    """Apparent shift d (s) of an IMU log behind the transducer log: reading at stamp s is
    the attitude of transducer time s - d (d = clock offset + latency, SPEC §12).

    Searches ``center_s ± search_s`` on a 0.5 ms grid for the best correlation of
    the measured |ω|² with the transducer-implied |ω|², then fits gain, offset and
    d by Gauss-Newton. Returns (d, formal std of d, correlation); d is NaN when
    there is too little motion or no clear peak (correlation below 0.9 or at the
    end of the search range).
    """
    tb, b = _implied_speed2(model, tr, platform, half_width_s)
    ta, a = _measured_speed2(imu)
    nan = (math.nan, math.nan, math.nan)
    if tb.size < MIN_ROWS or ta.size < MIN_ROWS or np.ptp(b) < 1e-6:
        return nan
    inside = (ta - center_s - search_s >= tb[0]) & (ta - center_s + search_s <= tb[-1])
    ta, a = ta[inside], a[inside]
    if ta.size < MIN_ROWS:
        return nan
    grid = center_s + np.arange(-search_s, search_s + 1e-12, 5e-4)
    bb = np.interp(ta[None, :] - grid[:, None], tb, b)  # (G, M)
    am = a - a.mean()
    bm = bb - bb.mean(axis=1, keepdims=True)
    rho = (bm @ am) / np.sqrt((bm * bm).sum(axis=1) * (am @ am) + 1e-300)
    k = int(np.argmax(rho))
    if rho[k] < _MIN_CORRELATION or k in (0, grid.size - 1):
        return (math.nan, math.nan, float(rho[k]))
    den = rho[k - 1] - 2 * rho[k] + rho[k + 1]
    d0 = d = grid[k] + (0.5 * (rho[k - 1] - rho[k + 1]) / den * 5e-4 if den < 0 else 0.0)
    db = np.gradient(b, tb)
    gain, off = float(np.std(a) / np.std(bb[k])), 0.0
    use = np.ones(ta.size, dtype=bool)
    for it in range(12):  # a ≈ gain b(s - d) + off, Gauss-Newton
        bi = np.interp(ta - d, tb, b)
        r = a - gain * bi - off
        if it == 6:  # one robust pass: spikes (an outlier's neighbourhood) left out
            use = np.abs(r) <= 5 * 1.4826 * np.median(np.abs(r)) + 1e-12
        jac = np.column_stack([bi, np.ones_like(bi), -gain * np.interp(ta - d, tb, db)])
        step, *_ = np.linalg.lstsq(jac[use], r[use], rcond=None)
        gain, off, d = gain + step[0], off + step[1], d + step[2]
    if not abs(d - d0) <= 1e-3:  # the fit ran off: keep the correlation peak, std unknown
        return (float(d0), math.nan, float(rho[k]))
    r = (a - gain * np.interp(ta - d, tb, b) - off)[use]
    cov = np.linalg.inv(jac[use].T @ jac[use]) * (r @ r) / max(r.size - 3, 1)
    return float(d), float(math.sqrt(cov[2, 2])), float(rho[k])


def _law_start(model: Model, tr: TimeSeries, law: str, f: float
               ) -> tuple[float, float]:
    """Transducer time (in the first cycle of the log) at which the gait law's time is 0,
    from the first harmonic, and the RMS (mm) of the log about the law's commands."""
    phase = np.arange(1000) / 1000.0
    cmd = inverse_kinematics(model.machine, None, gait_attitudes(phase / f, law, f))
    cmd.raise_on_failure("gait law pose")
    law_c = (cmd.modules * np.exp(-2j * np.pi * phase)[:, None]).mean(axis=0)
    n_cyc = int(math.floor((tr.t_s[-1] - tr.t_s[0]) * f + 1e-9))
    t0 = tr.t_s[0]
    use = tr.t_s <= t0 + n_cyc / f
    t, y = tr.t_s[use], tr.values[use]
    z = y * np.exp(-2j * np.pi * f * t)[:, None]
    log_c = (0.5 * (z[1:] + z[:-1]) * np.diff(t)[:, None]).sum(axis=0) * f / n_cyc  # trapezoid
    start = -np.angle(np.sum(log_c * np.conj(law_c))) / (2 * np.pi * f)
    start = t0 + (start - t0) % (1.0 / f)
    ph = ((tr.t_s - start) * f) % 1.0
    pred = np.column_stack([np.interp(ph, phase, cmd.modules[:, m], period=1.0)
                            for m in range(3)])
    return float(start), float(np.sqrt(np.mean((pred - tr.values) ** 2)))


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ClockEstimate:
    """Timing of one IMU log against the transducer log (ms; see the module docstring).

    Attributes
    ----------
    platform : int
    apparent_shift_ms, apparent_shift_std_ms : float
        d = clock offset + latency, from the |ω|² fit, and its formal std (NaN
        when not found).
    correlation : float
        Peak correlation of the fit (1 = identical shapes).
    offset_ms : float
        The clock offset removed from the IMU's time stamps.
    latency_ms : float
        The delay left in the data, d - offset (what ``imu+latency`` should find).
    method : str
        How ``offset_ms`` was obtained.
    """

    platform: int
    apparent_shift_ms: float
    apparent_shift_std_ms: float
    correlation: float
    offset_ms: float
    latency_ms: float
    method: str


@dataclass(frozen=True)
class Outlier:
    """A repeat rejected from a group: its attitude of ``platform`` left out."""

    group: int
    repeat: int
    platform: int
    t_s: float
    deviation_deg: float
    threshold_deg: float


@dataclass(frozen=True)
class MissingRepeat:
    """A (group, repeat) with no usable sample of ``platform``, and why."""

    group: int
    repeat: int
    platform: int
    reason: str


@dataclass(frozen=True, eq=False)
class IngestResult:
    """What :func:`ingest` found.

    Attributes
    ----------
    rows : dict
        Keyword arguments of :func:`hipcal.data.write_dataset` and
        :func:`hipcal.data.dataset_from_arrays`: ``modules_mm`` (N, 3),
        ``attitudes`` (N, P, 3) rad, ``group``, ``repeat``, ``t_s`` (transducer
        clock), ``run``, ``sigma`` (rad) and ``velocities_mm_s`` (N, 3) (absent in
        dwell mode).
    clocks : tuple of ClockEstimate
    logs : tuple of TimeSeries
        The transducer log, then the IMU logs, as cleaned (gaps = dropped samples).
    outliers : tuple of Outlier
    missing : tuple of MissingRepeat
    warnings : tuple of str
    settings : dict
        Mode, law, frequency, groups, cycle start, windows, floors, thresholds.
    """

    rows: dict
    clocks: tuple[ClockEstimate, ...]
    logs: tuple[TimeSeries, ...]
    outliers: tuple[Outlier, ...]
    missing: tuple[MissingRepeat, ...]
    warnings: tuple[str, ...]
    settings: dict = field(default_factory=dict)

    def dataset(self, source: str = "<ingest>") -> Dataset:
        """The rows grouped and averaged."""
        return dataset_from_arrays(**self.rows, source=source)

    def write(self, path: str | Path | None) -> None:
        """Write the dataset CSV (SPEC §10.2); None or ``"-"`` is standard output."""
        write_dataset(path, **self.rows)

    def summary(self) -> list[str]:
        """One line per finding, for printing."""
        out = [f"{self.rows['group'].size} rows in {np.unique(self.rows['group']).size} groups"
               f" ({self.settings.get('mode')} mode)"]
        for log in self.logs:
            out.append(f"{log.name}: {log.t_s.size} samples, period "
                       f"{log.period_s * 1e3:.3g} ms, {log.dropped} dropped in "
                       f"{len(log.gaps)} gap(s)")
        for c in self.clocks:
            out.append(f"IMU {c.platform}: apparent shift {c.apparent_shift_ms:.3f} ± "
                       f"{c.apparent_shift_std_ms:.3f} ms (correlation {c.correlation:.4f}); "
                       f"clock offset removed {c.offset_ms:.3f} ms ({c.method}); latency left "
                       f"in the data {c.latency_ms:.3f} ms")
        out += [f"outlier rejected: group {o.group} repeat {o.repeat} platform {o.platform} "
                f"(t = {o.t_s:.4f} s) off by {o.deviation_deg:.4f} deg > "
                f"{o.threshold_deg:.4f} deg" for o in self.outliers]
        if self.missing:
            out.append(f"{len(self.missing)} repeat(s) without a usable sample: " + "; ".join(
                f"group {m.group} repeat {m.repeat} platform {m.platform}: {m.reason}"
                for m in self.missing[:5]) + ("; …" if len(self.missing) > 5 else ""))
        return out + [f"warning: {w}" for w in self.warnings]


# ----------------------------------------------------------------------------- ingest


def parse_per_imu(text: str, option: str) -> float | dict[int, float] | dict[int, str]:
    """Parse a per-IMU command-line value: ``"18"`` (every IMU) -> 18.0, ``"1=18,2=-9.5"``
    -> {1: 18.0, 2: -9.5}; ``option="--imu"`` keeps the values as text (file names)."""
    if "=" not in text:
        return text if option == "--imu" else _option(text, option, positive=None)
    out: dict = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip().isdigit() or not value.strip():
            raise InputError(f"{option}: expected PLATFORM=VALUE, got {item!r}")
        out[int(key)] = value.strip() if option == "--imu" else \
            _option(value, f"{option} {key}", positive=None)
    return out


def _per_imu(value: float | Mapping[int, float] | None, platforms: list[int],
             name: str) -> dict[int, float] | None:
    if value is None:
        return None
    if isinstance(value, Mapping):
        missing = [j for j in platforms if j not in value]
        if missing:
            raise InputError(f"{name}: no value for IMU {missing[0]}")
    return {j: _option(value[j] if isinstance(value, Mapping) else value,
                       f"{name} of IMU {j}", positive=None) for j in platforms}


def _option(v: float | str, name: str, *, positive: bool | None = True) -> float:
    """A finite number, > 0 (``positive``), >= 0 (False) or any (None)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    bad = not math.isfinite(f) or (positive is True and f <= 0) or (positive is False and f < 0)
    if bad:
        cond = {True: " > 0", False: " >= 0", None: " finite"}[positive]
        raise InputError(f"{name} must be{cond}, got {v!r}")
    return f


def _clocks(model: Model, tr: TimeSeries, imus: dict[int, TimeSeries], given: dict | None,
            latency: dict | None, align: bool, search_s: float, half_width_s: float,
            max_latency_ms: float, warnings: list[str]) -> dict[int, ClockEstimate]:
    """The apparent shift of every IMU and the clock offset to remove (module docstring)."""
    out = {}
    for j, imu in imus.items():
        center = (given[j] / 1e3 if given else latency[j] / 1e3 if latency else 0.0)
        d, sd, rho = apparent_shift(model, tr, imu, j, center_s=center, search_s=search_s,
                                    half_width_s=half_width_s)
        d_ms, sd_ms = d * 1e3, sd * 1e3
        if given is not None:
            off, method = given[j], "given"
        elif math.isnan(d):
            off, method = 0.0, "assumed 0: the apparent shift was not found"
            warnings.append(f"IMU {j}: no clear correlation with the transducers (peak "
                            f"{rho:.3f}); clocks assumed synchronised")
        elif latency is not None:
            off, method = d_ms - latency[j], f"apparent shift - declared latency {latency[j]:g} ms"
        elif align:
            off, method = d_ms, "aligned to the apparent shift (latency removed with it)"
        else:
            off, method = 0.0, "assumed 0 (one clock)"
        left = d_ms - off
        if not math.isnan(left) and not (-0.5 <= left <= max_latency_ms):
            warnings.append(
                f"IMU {j}: the delay left in the data, {left:.2f} ms, is not a plausible IMU "
                f"latency (0…{max_latency_ms:g} ms): the clocks are probably offset; give "
                f"the clock offset (a sync event) or the latency, or align the clocks")
        out[j] = ClockEstimate(j, d_ms, sd_ms, rho, off, left, method)
    return out


def _pick(imu: TimeSeries, offset_s: float, targets: np.ndarray) -> np.ndarray:
    """Index of the IMU sample nearest each target time (transducer clock), -1 if none
    within half a sample period."""
    u = imu.t_s - offset_s
    i = np.clip(np.searchsorted(u, targets), 1, u.size - 1)
    i = np.where(np.abs(u[i - 1] - targets) <= np.abs(u[i] - targets), i - 1, i)
    return np.where(np.abs(u[i] - targets) <= 0.5 * imu.period_s * (1 + 1e-6), i, -1)


def _dwells(tr: TimeSeries, half: float, rest: float, dwell_s: float) -> list[tuple[float, float]]:
    """(start, end) transducer times of the spans where every module rests for >= dwell_s."""
    _, vel, ok = local_fit(tr.t_s, tr.values, tr.t_s, half, period_s=tr.period_s)
    still = ok & (np.abs(np.nan_to_num(vel, nan=np.inf)) <= rest).all(axis=1)
    edges = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(tr.t_s[a]), float(tr.t_s[b])) for a, b in zip(starts, ends, strict=True)
            if tr.t_s[b] - tr.t_s[a] >= dwell_s]


def ingest(
    transducer_log: str | Path | Table,
    imu_logs: Mapping[int, str | Path | Table],
    *,
    model: Model | None = None,
    law: str | None = "iso14242-paper",
    frequency_hz: float = 1.0,
    groups: int = 10,
    dwell_s: float | None = None,
    clock_offset_ms: float | Mapping[int, float] | None = None,
    latency_ms: float | Mapping[int, float] | None = None,
    align_clocks: bool = False,
    run: int = 1,
    fit_window_s: float = 0.02,
    rest_mm_s: float = 0.5,
    sigma_floor_deg: float = SIGMA_FLOOR_DEG,
    outlier_k: float = 6.0,
    search_ms: float = 100.0,
    max_latency_ms: float = 20.0,
) -> IngestResult:
    """Turn the rig's raw logs into dataset rows (module docstring for the method).

    Parameters
    ----------
    transducer_log : path or Table
        CSV ``t_s, L1_mm, L2_mm, L3_mm``; its clock is the dataset's ``t_s``.
    imu_logs : mapping platform -> path or Table
        One IMU log per instrumented platform (1 and/or 2).
    model : Model, optional
        Kinematics for the implied rates, the outlier test and the law's commands
        (default: the nominal default machine).
    law : str or None
        Gait law whose phase 0 starts the cycles; None starts them at the first
        transducer sample.
    frequency_hz, groups : float, int
        Gait frequency and sample times per cycle (gait mode).
    dwell_s : float, optional
        Dwell mode: minimum rest time, s; ``law``, ``frequency_hz`` and ``groups``
        are then not used.
    clock_offset_ms, latency_ms : float or mapping platform -> float, optional
        The clock offset o (IMU clock minus transducer clock) or the latency τ of
        each IMU, ms; at most one of them (and not with ``align_clocks``).
    align_clocks : bool
        Remove the whole apparent shift.
    run : int
        Run number written to every row (a session; SPEC §7.7).
    fit_window_s : float
        Width of the local fit of the transducers (s), centred on the IMU stamp.
    rest_mm_s : float
        Dwell mode: a module is at rest below this speed.
    sigma_floor_deg, outlier_k : float
        Floor of ``sigma_deg``; rejection threshold in robust standard deviations.
    search_ms, max_latency_ms : float
        Search half-range of the apparent shift around the given offset (or
        latency, or 0); the largest delay left in the data without a warning.

    Raises
    ------
    InputError
        An unusable log (see the module docstring), a missing IMU log, bad
        options, or no usable sample at all.
    """
    model = model or Model.nominal(default_machine())
    P = model.machine.n_platforms
    if not isinstance(imu_logs, Mapping) or not imu_logs:
        raise InputError("no IMU log given (one per instrumented platform)")
    plats = sorted(imu_logs)
    for j in plats:
        if j not in range(1, P + 1):
            raise InputError(f"IMU log for platform {j!r}: the machine has platforms 1..{P}")
    if sum(x is not None and x is not False for x in (clock_offset_ms, latency_ms,
                                                       align_clocks or None)) > 1:
        raise InputError("give at most one of the clock offset, the latency and align_clocks")
    given = _per_imu(clock_offset_ms, plats, "clock offset (ms)")
    lat = _per_imu(latency_ms, plats, "latency (ms)")
    half = 0.5 * _option(fit_window_s, "fit window (s)")
    floor = math.radians(_option(sigma_floor_deg, "sigma floor (deg)"))
    k_out = _option(outlier_k, "outlier threshold")
    if int(run) != run:
        raise InputError(f"run must be an integer, got {run!r}")
    gait = dwell_s is None
    if gait:
        f = _option(frequency_hz, "frequency (Hz)")
        if int(groups) != groups or groups < 1:
            raise InputError(f"groups must be a positive integer, got {groups!r}")
    else:
        dwell = _option(dwell_s, "dwell time (s)")
        rest = _option(rest_mm_s, "rest speed (mm/s)")

    tr = read_transducer_log(transducer_log)
    imus = {j: read_imu_log(imu_logs[j]) for j in plats}
    warnings = [n for log in (tr, *imus.values()) for n in log.notes]
    clocks = _clocks(model, tr, imus, given, lat, align_clocks, _option(search_ms, "search (ms)")
                     / 1e3, half, _option(max_latency_ms, "max latency (ms)"), warnings)
    settings: dict = {"mode": "gait" if gait else "dwell", "fit_window_s": 2 * half,
                      "sigma_floor_deg": math.degrees(floor), "outlier_k": k_out, "run": int(run)}

    # --- target times (transducer clock) per (group, repeat), or the dwells
    if gait:
        targets = _gait_targets(model, tr, law, f, int(groups), half, warnings, settings)
    else:
        spans = _dwells(tr, half, rest, dwell)
        if not spans:
            raise InputError(f"no dwell: the modules never rest (|v| <= {rest:g} mm/s) for "
                             f"{dwell:g} s", file=tr.name)
        settings.update(dwell_s=dwell, rest_mm_s=rest, dwells=[list(s) for s in spans])
    # --- rows: IMU samples at the targets, transducers fitted at their stamps
    per, missing = _samples(imus, clocks, targets if gait else None, None if gait else spans,
                            half)
    if not per:
        raise InputError("no IMU sample at the sample times (do the logs overlap?)", file=tr.name)
    t_row = np.array([imus[e["p"]].t_s[e["i"]] - clocks[e["p"]].offset_ms / 1e3 for e in per])
    pos, vel, ok = local_fit(tr.t_s, tr.values, t_row, half, period_s=tr.period_s)
    for e, good in zip(per, ok, strict=True):
        if not good:
            missing.append(MissingRepeat(e["g"], e["r"], e["p"], "transducer gap around the "
                                                                 "sample time"))
    per = [e for e, good in zip(per, ok, strict=True) if good]
    t_row, pos, vel = t_row[ok], pos[ok], vel[ok]
    if not per:
        raise InputError("no IMU sample with transducer data around it", file=tr.name)
    att = np.array([imus[e["p"]].values[e["i"]] for e in per])
    plat = np.array([e["p"] for e in per])
    grp = np.array([e["g"] for e in per])
    rep = np.array([e["r"] for e in per])
    # Rows of different IMUs merge only at identical times (then one row carries both).
    shared = len(plats) == 2 and _shared(t_row, plat, grp, rep)
    if len(plats) == 2 and not shared:
        ngroups = int(groups) if gait else len(spans)
        grp = np.where(plat == plats[1], grp + ngroups, grp)
        missing = [MissingRepeat(m.group + ngroups, m.repeat, m.platform, m.reason)
                   if m.platform == plats[1] else m for m in missing]
        settings["platform_groups"] = {str(plats[0]): [1, ngroups],
                                       str(plats[1]): [ngroups + 1, 2 * ngroups]}
    # --- outliers and scatter on the deviation from the nominal FK at each row
    dev = np.empty_like(att)
    for j in plats:
        m = plat == j
        fk = forward_kinematics(model.machine, model.errors, pos[m], platform=j)
        dev[m] = wrap_angle(att[m] - np.nan_to_num(fk.attitudes))
    keep, outliers, sig = _scatter(dev, plat, grp, rep, t_row, floor, k_out)
    rows = _rows(per, shared, P, att, pos, vel, t_row, grp, rep, keep, sig, run, gait)
    return IngestResult(rows, tuple(clocks[j] for j in plats), (tr, *imus.values()),
                        tuple(outliers), tuple(missing), tuple(warnings), settings)


def _gait_targets(model: Model, tr: TimeSeries, law: str | None, f: float, groups: int,
                  half: float, warnings: list[str], settings: dict
                  ) -> list[tuple[int, int, float]]:
    """(group, repeat, transducer time) of every sample time inside the transducer log."""
    span = tr.t_s[-1] - tr.t_s[0]
    if span * f < 1.0 - 1e-9:
        raise InputError(f"log too short: covers {span:.3g} s, one gait cycle "
                         f"({1 / f:g} s) is needed", file=tr.name)
    start, rms = (tr.t_s[0], math.nan) if law is None else _law_start(model, tr, law, f)
    if law is not None and rms > 1.0:
        warnings.append(f"the transducer log does not follow the {law} law at {f:g} Hz "
                        f"(RMS {rms:.3g} mm from its commands): check law and frequency")
    k = np.arange(-1, int(math.ceil(span * f)) + 1)
    tt = start + (k[:, None] + np.arange(groups)[None, :] / groups) / f  # (cycles, groups)
    inside = (tt - half >= tr.t_s[0]) & (tt + half <= tr.t_s[-1])
    first = int(np.flatnonzero(inside.any(axis=1))[0])
    cyc, grp = np.nonzero(inside)
    settings.update(law=law, frequency_hz=f, groups=groups, cycle_start_s=float(start),
                    law_rms_mm=rms, cycles=int(cyc.max() - first + 1))
    return [(int(g) + 1, int(c - first) + 1, float(tt[c, g]))
            for c, g in zip(cyc, grp, strict=True)]


def _samples(imus: dict[int, TimeSeries], clocks: dict[int, ClockEstimate],
             targets: list[tuple[int, int, float]] | None,
             spans: list[tuple[float, float]] | None, half: float
             ) -> tuple[list[dict], list[MissingRepeat]]:
    """The IMU samples of every (group, repeat): dicts of platform ``p``, group ``g``,
    repeat ``r`` and sample index ``i``; and the repeats that have none."""
    per: list[dict] = []
    missing: list[MissingRepeat] = []
    for j, imu in imus.items():
        off = clocks[j].offset_ms / 1e3
        if targets is not None:
            tgt = np.array([t for _, _, t in targets])
            idx = _pick(imu, off, tgt)
            outside = (tgt < imu.t_s[0] - off) | (tgt > imu.t_s[-1] - off)
            for (g, r, _), i, out in zip(targets, idx, outside, strict=True):
                if i < 0:
                    missing.append(MissingRepeat(g, r, j, "outside the IMU log" if out else
                                                 "no IMU sample within half a period (dropped)"))
                else:
                    per.append({"p": j, "g": g, "r": r, "i": int(i)})
        else:
            assert spans is not None
            u = imu.t_s - off
            for g, (a, b) in enumerate(spans, start=1):
                sel = np.flatnonzero((u >= a + half + _DWELL_TRIM_S)
                                     & (u <= b - half - _DWELL_TRIM_S))
                per += [{"p": j, "g": g, "r": n + 1, "i": int(i)} for n, i in enumerate(sel)]
    return per, missing


def _shared(t: np.ndarray, plat: np.ndarray, grp: np.ndarray, rep: np.ndarray) -> bool:
    """Whether the two IMUs' samples fall at the same times wherever both have one."""
    a = {(g, r): x for g, r, x, p in zip(grp, rep, t, plat, strict=True) if p == plat.min()}
    both = [(a[(g, r)], x) for g, r, x, p in zip(grp, rep, t, plat, strict=True)
            if p != plat.min() and (g, r) in a]
    return bool(both) and max(abs(x - y) for x, y in both) < 1e-6


def _scatter(dev: np.ndarray, plat: np.ndarray, grp: np.ndarray, rep: np.ndarray,
             t: np.ndarray, floor: float, k_out: float
             ) -> tuple[np.ndarray, list[Outlier], dict[int, float]]:
    """Outlier rejection (median/MAD) and the repeat scatter per group (rad)."""
    keys = sorted(set(zip(grp.tolist(), plat.tolist(), strict=True)))
    med = np.zeros_like(dev)
    for g, p in keys:
        m = (grp == g) & (plat == p)
        med[m] = np.median(dev[m], axis=0)
    counts = {key: int(((grp == key[0]) & (plat == key[1])).sum()) for key in keys}
    n3 = np.array([counts[(g, p)] >= 3 for g, p in zip(grp, plat, strict=True)])
    resid = np.abs(dev - med)
    robust = 1.4826 * float(np.median(resid[n3])) if n3.any() else 0.0
    thr = k_out * max(robust, floor)
    worst = resid.max(axis=1)
    bad = n3 & (worst > thr)
    outliers = [Outlier(int(grp[i]), int(rep[i]), int(plat[i]), float(t[i]),
                        math.degrees(worst[i]), math.degrees(thr)) for i in np.flatnonzero(bad)]
    keep = ~bad
    ss: dict[int, float] = {}
    dof: dict[int, int] = {}
    for g, p in keys:
        m = (grp == g) & (plat == p) & keep
        if m.sum() >= 2:
            d = dev[m] - dev[m].mean(axis=0)
            ss[g] = ss.get(g, 0.0) + float((d * d).sum())
            dof[g] = dof.get(g, 0) + 3 * (int(m.sum()) - 1)
    pooled = math.sqrt(sum(ss.values()) / sum(dof.values())) if dof else floor
    sig = {int(g): max(math.sqrt(ss[g] / dof[g]) if dof.get(g) else pooled, floor)
           for g in set(grp.tolist())}
    return keep, outliers, sig


def _rows(per: list[dict], shared: bool, P: int, att: np.ndarray,
          pos: np.ndarray, vel: np.ndarray, t: np.ndarray, grp: np.ndarray, rep: np.ndarray,
          keep: np.ndarray, sig: dict[int, float], run: int, gait: bool) -> dict:
    """Dataset rows (write_dataset keywords) from the per-IMU samples."""
    if shared:
        key = {}
        for n, (g, r) in enumerate(zip(grp.tolist(), rep.tolist(), strict=True)):
            key.setdefault((g, r), []).append(n)
        order = sorted(key, key=lambda k: (k[1], k[0]))
        src = [key[k] for k in order]
    else:
        src = [[n] for n in np.lexsort((grp, rep))]
    n_rows = len(src)
    out_att = np.full((n_rows, P, 3), np.nan)
    first = np.array([s[0] for s in src])
    for r, s in enumerate(src):
        for n in s:
            if keep[n]:
                out_att[r, per[n]["p"] - 1] = att[n]
    has = ~np.isnan(out_att).all(axis=(1, 2))
    first = first[has]
    rows = {"modules_mm": pos[first], "attitudes": out_att[has], "group": grp[first],
            "repeat": rep[first], "t_s": t[first], "run": np.full(first.size, int(run)),
            "sigma": np.array([sig[int(g)] for g in grp[first]])}
    if gait:
        rows["velocities_mm_s"] = vel[first]
    return rows
