"""Measured calibration datasets (SPEC §7.1, §7.7, §8, §10.2).

A dataset CSV holds one row per measurement: the three module displacements
``L1_mm, L2_mm, L3_mm`` (platform-1 slider positions) and the measured attitude
of each platform that carries a sensor, as Euler angles in degrees
(``p1_alpha_deg, p1_beta_deg, p1_gamma_deg`` and, for two platforms, ``p2_*``).
Rows that share a ``group`` id are repeats of one configuration and are averaged
into one entry of a :class:`Dataset`. Optional columns: ``repeat`` (integer
label of the repeat), ``t_s`` (time, s), ``run`` (integer, default 1; each run
has its own IMU heading, §7.7), ``reference`` (0/1, default 0; an absolute
attitude from a fixture or optical instrument, §7.7), ``sigma_deg`` (attitude
std of that row; empty = the default noise) and ``v1_mm_s, v2_mm_s, v3_mm_s``
(module velocities of that row, mm/s of the platform-1 sliders, for readings
taken while the machine moves, §12; absent or empty = 0 = at rest; all three or
none). Columns may come in any order;
unknown columns are ignored and listed in :attr:`Dataset.ignored_columns`.

Files use degrees, :class:`Dataset` and all array arguments use radians.
:func:`read_dataset` parses the file and hands the raw rows to
:func:`dataset_from_arrays`, so files and simulated arrays share one code path
for validation, grouping and averaging.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from hipcal.csvio import Table, format_number, read_table, write_table
from hipcal.errors import InputError
from hipcal.transforms import wrap_angle

__all__ = [
    "Dataset",
    "read_dataset",
    "write_dataset",
    "dataset_from_arrays",
    "MODULE_COLUMNS",
    "ANGLE_NAMES",
    "L_REPEAT_TOLERANCE_MM",
    "attitude_columns",
    "VELOCITY_COLUMNS",
]

log = logging.getLogger(__name__)

#: Module displacement columns, platform-1 slider positions (mm).
MODULE_COLUMNS: tuple[str, str, str] = ("L1_mm", "L2_mm", "L3_mm")
#: Module velocity columns, platform-1 sliders (mm/s; SPEC §12).
VELOCITY_COLUMNS: tuple[str, str, str] = ("v1_mm_s", "v2_mm_s", "v3_mm_s")
#: Euler angle names in file order (rotations about X, Y, Z; SPEC §2).
ANGLE_NAMES: tuple[str, str, str] = ("alpha", "beta", "gamma")
#: Rows of one group must have module displacements within this range (mm).
L_REPEAT_TOLERANCE_MM: float = 1.0

#: Smallest ``sigma_deg`` accepted (deg): below it the weights overflow the solver.
MIN_SIGMA_DEG = 1e-6

_OPTIONAL_COLUMNS: tuple[str, ...] = ("repeat", "t_s", "run", "reference", "sigma_deg")
_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi


def attitude_columns(platform: int) -> tuple[str, str, str]:
    """Attitude column names of platform ``platform`` (1-based), e.g. ``p1_alpha_deg``."""
    return tuple(f"p{platform}_{a}_deg" for a in ANGLE_NAMES)  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class Dataset:
    """A calibration dataset: one entry per group of repeated rows, averaged.

    K groups, P platforms (1 or 2). Angles are in radians, lengths in mm.

    Attributes
    ----------
    group : ndarray of int, shape (K,)
        Group ids in order of first appearance in the rows.
    modules_mm : ndarray, shape (K, 3), mm
        Mean module displacements L1..L3 (platform-1 slider positions).
    attitudes : ndarray, shape (K, P, 3), rad
        Mean measured Euler angles (alpha, beta, gamma) per platform; NaN where
        that platform was not measured in the group.
    repeats : ndarray of int, shape (K,)
        Number of rows averaged into the group.
    spread : ndarray, shape (K, P, 3), rad
        Repeatability range, max - min over the rows that measured the platform
        (0 for a single row, NaN where unmeasured).
    modules_spread_mm : ndarray, shape (K, 3), mm
        Range (max - min) of the module displacements over the group's rows.
    t_s : ndarray, shape (K,), s, or None
        Mean time of the group's rows; None when the data has no time.
    run : ndarray of int, shape (K,)
        Run number (each run has its own IMU heading, SPEC §7.7); default 1.
    reference : ndarray of bool, shape (K,)
        True for reference rows: absolute attitude against the base, no mount,
        heading or tilt (SPEC §7.7).
    sigma : ndarray, shape (K,), rad
        Attitude std of one row of the group (root mean square of the rows'
        ``sigma_deg``); NaN means "use the default noise". The std of the group
        mean of platform j is ``sigma / sqrt(counts[:, j])``.
    source : str
        File the data came from ("<arrays>" when built from arrays).
    sha256 : str
        SHA-256 of the file bytes (hex); empty when built from arrays.
    n_rows : int
        Raw data rows behind the groups.
    ignored_columns : tuple of str
        Columns of the file that hipcal does not use.
    counts : ndarray of int, shape (K, P)
        Rows averaged into ``attitudes[k, j]`` (0 where unmeasured). Derived from
        ``repeats`` and ``attitudes`` when not given.
    has_run : bool
        The data came with a ``run`` column (then the IMU sensor model is the
        default, SPEC §7.7).
    velocities_mm_s : ndarray, shape (K, 3), mm/s
        Mean module velocities of the group's rows (SPEC §12); zeros (at rest) when
        the data have none. Repeats of a moving machine are taken at the same
        phase of its cycle, so their velocities are averaged like the modules.
    has_velocities : bool
        The data came with velocity columns (without them a latency is undetermined).
    """

    group: np.ndarray
    modules_mm: np.ndarray
    attitudes: np.ndarray
    repeats: np.ndarray
    spread: np.ndarray
    modules_spread_mm: np.ndarray
    t_s: np.ndarray | None
    run: np.ndarray
    reference: np.ndarray
    sigma: np.ndarray
    source: str
    sha256: str
    n_rows: int
    ignored_columns: tuple[str, ...] = ()
    counts: np.ndarray | None = None
    has_run: bool = False
    velocities_mm_s: np.ndarray | None = None
    has_velocities: bool = False

    def __post_init__(self) -> None:
        k = self.group.shape[0]
        if self.attitudes.ndim != 3 or self.attitudes.shape[0] != k or \
                self.attitudes.shape[2] != 3 or self.attitudes.shape[1] not in (1, 2):
            raise ValueError(f"attitudes must have shape (K, P, 3) with K={k} and P in (1, 2), "
                             f"got {self.attitudes.shape}")
        if self.modules_mm.shape != (k, 3):
            raise ValueError(f"modules_mm must have shape ({k}, 3), got {self.modules_mm.shape}")
        if self.counts is None:
            counts = np.where(self.measured, self.repeats[:, None], 0).astype(int)
            object.__setattr__(self, "counts", counts)
        if self.velocities_mm_s is None:
            object.__setattr__(self, "velocities_mm_s", np.zeros((k, 3)))
        elif self.velocities_mm_s.shape != (k, 3):
            raise ValueError(f"velocities_mm_s must have shape ({k}, 3), "
                             f"got {self.velocities_mm_s.shape}")

    @property
    def n_groups(self) -> int:
        """Number of groups K."""
        return int(self.group.shape[0])

    @property
    def n_platforms(self) -> int:
        """Number of platforms P (1 or 2)."""
        return int(self.attitudes.shape[1])

    @property
    def measured(self) -> np.ndarray:
        """Mask of measured platform attitudes, shape (K, P), bool."""
        return ~np.isnan(self.attitudes).any(axis=2)

    def subset(self, mask_or_indices: ArrayLike) -> Dataset:
        """The groups selected by a boolean mask (K,) or by integer indices.

        Provenance (``source``, ``sha256``, ``ignored_columns``) is kept;
        ``n_rows`` becomes the number of raw rows behind the selected groups.
        Used for leave-one-group-out cross-validation (SPEC §7.5).
        """
        sel = np.asarray(mask_or_indices)
        if sel.dtype == bool:
            if sel.shape != (self.n_groups,):
                raise ValueError(f"boolean mask must have shape ({self.n_groups},), "
                                 f"got {sel.shape}")
            idx = np.flatnonzero(sel)
        else:
            if sel.size and not np.issubdtype(sel.dtype, np.integer):
                raise ValueError("subset needs a boolean mask or integer indices")
            idx = np.atleast_1d(sel).astype(int)
        assert self.counts is not None and self.velocities_mm_s is not None
        return dataclasses.replace(
            self, group=self.group[idx], modules_mm=self.modules_mm[idx],
            attitudes=self.attitudes[idx], repeats=self.repeats[idx], spread=self.spread[idx],
            modules_spread_mm=self.modules_spread_mm[idx],
            t_s=None if self.t_s is None else self.t_s[idx], run=self.run[idx],
            reference=self.reference[idx], sigma=self.sigma[idx],
            n_rows=int(self.repeats[idx].sum()), counts=self.counts[idx],
            velocities_mm_s=self.velocities_mm_s[idx])

    def repeatability_range_deg(self) -> tuple[float, float]:
        """Smallest and largest repeatability range over all measured angles, degrees.

        Only platform attitudes averaged from two or more rows count (a single
        row says nothing about repeatability); ``(nan, nan)`` when there are none.
        The paper reports 0.001–0.005°.
        """
        assert self.counts is not None
        s = self.spread[self.counts >= 2]
        if s.size == 0:
            return (math.nan, math.nan)
        s = np.rad2deg(s)
        return (float(s.min()), float(s.max()))


# ----------------------------------------------------------------------------- reading


def read_dataset(path: str | os.PathLike[str], n_platforms: int | None = None) -> Dataset:
    """Read a dataset CSV (SPEC §10.2) and average repeated rows.

    Parameters
    ----------
    path : path-like
        CSV file; ``"-"`` reads standard input.
    n_platforms : {1, 2}, optional
        Platforms of the machine. None infers it from the header: 2 when any
        ``p2_*`` column exists, else 1. When given as 2, absent ``p2_*`` columns
        mean platform 2 is not measured; with 1, ``p2_*`` columns are ignored (and
        listed in ``ignored_columns``).

    Returns
    -------
    Dataset

    Raises
    ------
    InputError
        Unreadable or empty file, missing or partial columns, a bad cell (file,
        1-based data row and column named), or groups that are not repeats of
        one configuration. See :func:`dataset_from_arrays` for the row checks.
    """
    if n_platforms not in (None, 1, 2):
        raise InputError(f"n_platforms must be 1 or 2, got {n_platforms!r}")
    name = "<stdin>" if str(path) == "-" else str(path)
    data = _read_bytes(path)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("not a text (UTF-8) file", file=name) from None
    table = read_table(path, text=text)

    table.require(("group",) + MODULE_COLUMNS)
    p = _platforms_in_header(table, n_platforms)
    angle_cols = [c for j in range(1, p + 1) for c in attitude_columns(j)]
    used = {"group", *MODULE_COLUMNS, *angle_cols, *_OPTIONAL_COLUMNS, *VELOCITY_COLUMNS}
    ignored = tuple(h for h in table.header if h not in used)
    if ignored:
        log.info("%s: ignoring column(s) %s", name, ", ".join(ignored))

    group = table.integer_column("group")
    modules = np.column_stack([table.column(c) for c in MODULE_COLUMNS])
    # A platform without its columns (a lab with one IMU on a two-platform machine) is
    # simply not measured (SPEC §10.2: empty means not measured).
    att_deg = np.stack(
        [np.column_stack([table.column(c, allow_empty=True) if table.has(c)
                          else np.full(len(table), np.nan) for c in attitude_columns(j)])
         for j in range(1, p + 1)],
        axis=1,
    )
    repeat = table.integer_column("repeat") if table.has("repeat") else None
    t_s = table.column("t_s") if table.has("t_s") else None
    run = table.integer_column("run", default=1) if table.has("run") else None
    reference = table.integer_column("reference", default=0) if table.has("reference") else None
    sigma_deg = table.column("sigma_deg", allow_empty=True) if table.has("sigma_deg") else None
    velocities = None
    if _column_set(table, VELOCITY_COLUMNS, "velocity"):
        velocities = np.column_stack([table.column(c, allow_empty=True)
                                      for c in VELOCITY_COLUMNS])

    try:
        ds = dataset_from_arrays(
            modules_mm=modules, attitudes=np.deg2rad(att_deg), group=group, repeat=repeat,
            t_s=t_s, run=run, reference=reference,
            sigma=None if sigma_deg is None else np.deg2rad(sigma_deg),
            velocities_mm_s=velocities, source=name, sha256=hashlib.sha256(data).hexdigest(),
            ignored_columns=ignored)
    except InputError as exc:
        # Data row k of the arrays is the file's row table.row_number(k): blank lines count.
        if exc.row is None or exc.file != name or exc.row > len(table):
            raise
        raise InputError(exc.detail, file=exc.file, row=table.row_number(exc.row - 1),
                         column=exc.column, key=exc.key, option=exc.option, index=exc.index,
                         count=exc.count, item=exc.item) from None
    log.info("%s: %d rows, %d groups, %d platform(s)", name, ds.n_rows, ds.n_groups,
             ds.n_platforms)
    return ds


def _read_bytes(path: str | os.PathLike[str]) -> bytes:
    if str(path) == "-":
        buf = getattr(sys.stdin, "buffer", None)
        return buf.read() if buf is not None else sys.stdin.read().encode("utf-8")
    try:
        return Path(path).read_bytes()
    except OSError:
        read_table(path)  # raises the standard InputError for a missing/unreadable file
        raise


def _platforms_in_header(table: Table, n_platforms: int | None) -> int:
    """Number of platforms whose attitude columns the table carries; checks partial sets."""
    p2_present = [c for c in attitude_columns(2) if table.has(c)]
    if n_platforms is None:
        n_platforms = 2 if p2_present else 1
    elif n_platforms == 1 and p2_present:
        log.info("%s: one-platform machine, ignoring %s", table.path, ", ".join(p2_present))
    for j in range(1, n_platforms + 1):
        cols = attitude_columns(j)
        if _column_set(table, cols, f"platform-{j}") or j == 1:
            table.require(cols)
    return n_platforms


def _column_set(table: Table, cols: Sequence[str], what: str) -> bool:
    """Whether ``table`` has the columns ``cols``; an error when it has only some."""
    present = [c for c in cols if table.has(c)]
    missing = [c for c in cols if not table.has(c)]
    if present and missing:
        raise InputError(
            f"partial set of {what} columns: has {', '.join(present)} but not "
            f"{', '.join(missing)}; give all three or none",
            file=table.path, column=missing[0],
        )
    return bool(present)


# ----------------------------------------------------------------------------- building


def _int_array(values: ArrayLike, n: int, name: str, source: str) -> np.ndarray:
    a = np.asarray(values)
    if a.shape != (n,):
        raise InputError(f"{name} must have shape ({n},), got {a.shape}", file=source,
                         column=name)
    if a.dtype == bool:
        return a.astype(int)
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(int)
    f = a.astype(float)
    _raise_first(~np.isfinite(f) | (f != np.round(f)), source, name,
                 lambda i: f"expected an integer, got {a[i]!r}")
    return np.round(f).astype(int)


def _raise_first(bad: np.ndarray, source: str, column: str, reason: Callable[[int], str]) -> None:
    """Raise :class:`InputError` at the first row ``i`` where ``bad`` (N,) holds."""
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(reason(i), file=source, row=i + 1, column=column)


def _float_array(values: ArrayLike, n: int, name: str, source: str, *,
                 allow_nan: bool = False) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if a.shape != (n,):
        raise InputError(f"{name} must have shape ({n},), got {a.shape}", file=source,
                         column=name)
    _raise_first(np.isinf(a) | (np.isnan(a) if not allow_nan else False), source, name,
                 lambda i: f"expected a finite number, got {a[i]!r}")
    return a


def dataset_from_arrays(
    *,
    modules_mm: ArrayLike,
    attitudes: ArrayLike,
    group: ArrayLike | None = None,
    repeat: ArrayLike | None = None,
    t_s: ArrayLike | None = None,
    run: ArrayLike | None = None,
    reference: ArrayLike | None = None,
    sigma: ArrayLike | None = None,
    velocities_mm_s: ArrayLike | None = None,
    source: str = "<arrays>",
    sha256: str = "",
    ignored_columns: Sequence[str] = (),
) -> Dataset:
    """Build a :class:`Dataset` from raw rows, checking and averaging them.

    The same checks and averaging as :func:`read_dataset` (which calls this);
    errors name the 1-based row and the dataset column.

    Parameters
    ----------
    modules_mm : array_like, shape (N, 3), mm
        Module displacements L1..L3 of each row.
    attitudes : array_like, shape (N, P, 3) or (N, 3), rad
        Measured Euler angles (alpha, beta, gamma) of each platform; NaN = not
        measured (a platform's three angles all NaN or none). (N, 3) means P = 1.
    group : array_like of int, shape (N,), optional
        Group id of each row; rows with the same id are repeats. Default: each
        row is its own group, numbered 1..N.
    repeat : array_like of int, shape (N,), optional
        Repeat label; must be unique within a group. Only checked.
    t_s : array_like, shape (N,), s, optional
        Time of each row.
    run : array_like of int, shape (N,), optional
        Run number; default 1. All rows of a group must agree.
    reference : array_like of bool or 0/1, shape (N,), optional
        Reference rows (SPEC §7.7); default False. All rows of a group must agree.
    sigma : array_like, shape (N,), rad, optional
        Attitude std of each row, > 0; NaN = the default noise. Rows of a group
        must all give it or all leave it out.
    velocities_mm_s : array_like, shape (N, 3), mm/s, optional
        Module velocities of each row (SPEC §12); NaN = empty = 0 (at rest). Rows
        of a group are averaged, whatever their spread.
    source, sha256 : str
        Provenance recorded in the dataset and used in error messages.
    ignored_columns : sequence of str
        Recorded in the dataset.

    Returns
    -------
    Dataset

    Raises
    ------
    InputError
        A row with a partial platform attitude or no attitude at all, a
        non-finite value (NaN allowed for angles, sigma and velocities), |beta| >= 90°,
        reference not 0/1, sigma <= 0, or a
        group whose rows disagree on run, reference or the presence of sigma,
        repeat labels that repeat, or module displacements more than 1 mm apart.
    """
    src = source
    att, mod = _rows_arrays(attitudes, modules_mm, src)
    n, p = att.shape[:2]
    if n == 0:
        raise InputError("no data rows", file=src)
    for m, col in enumerate(MODULE_COLUMNS):
        _float_array(mod[:, m], n, col, src)
    vel = None if velocities_mm_s is None else _velocities(velocities_mm_s, n, src)
    if vel is not None:
        vel = np.where(np.isnan(vel), 0.0, vel)

    # --- per-row checks
    angle_cols = [attitude_columns(j + 1) for j in range(p)]
    for j in range(p):
        for a in range(3):
            _float_array(att[:, j, a], n, angle_cols[j][a], src, allow_nan=True)
    nan = np.isnan(att)
    partial = nan.any(axis=2) & ~nan.all(axis=2)  # (N, P)
    if partial.any():
        i, j = (int(v) for v in np.argwhere(partial)[0])
        a = int(np.flatnonzero(nan[i, j])[0])
        raise InputError(
            f"platform {j + 1} angles must be all given or all empty, {angle_cols[j][a]} is empty",
            file=src, row=i + 1, column=angle_cols[j][a])
    meas = ~nan.any(axis=2)  # (N, P)
    _raise_first(~meas.any(axis=1), src, angle_cols[0][0],
                 lambda i: "no attitude measured in this row (all angle cells empty)")
    with np.errstate(invalid="ignore"):
        bad_beta = np.abs(att[:, :, 1]) >= _HALF_PI
    if bad_beta.any():
        i, j = (int(v) for v in np.argwhere(bad_beta)[0])
        raise InputError(f"|beta| must be below 90 deg, got {math.degrees(att[i, j, 1]):g} deg",
                         file=src, row=i + 1, column=angle_cols[j][1])

    grp = np.arange(1, n + 1) if group is None else _int_array(group, n, "group", src)
    rep = None if repeat is None else _int_array(repeat, n, "repeat", src)
    tim = None if t_s is None else _float_array(t_s, n, "t_s", src)
    run_ = np.ones(n, dtype=int) if run is None else _int_array(run, n, "run", src)
    if reference is None:
        ref = np.zeros(n, dtype=int)
    else:
        ref = _int_array(reference, n, "reference", src)
        _raise_first((ref != 0) & (ref != 1), src, "reference",
                     lambda i: f"reference must be 0 or 1, got {ref[i]}")
    if sigma is None:
        sig = np.full(n, np.nan)
    else:
        sig = _float_array(sigma, n, "sigma_deg", src, allow_nan=True)
        with np.errstate(invalid="ignore"):
            bad = sig <= 0
            tiny = sig < np.deg2rad(MIN_SIGMA_DEG)
        _raise_first(bad, src, "sigma_deg",
                     lambda i: f"sigma_deg must be > 0, got {math.degrees(sig[i]):g}")
        _raise_first(tiny, src, "sigma_deg",
                     lambda i: f"sigma_deg must be at least {MIN_SIGMA_DEG:g} deg, got "
                               f"{math.degrees(sig[i]):g}")
    if ref.all():
        raise InputError("every row is a reference row (reference = 1): no measured rows "
                         "remain to calibrate from; reference rows only pin the absolute "
                         "frame of measured ones", file=src, column="reference")

    # --- grouping, first-appearance order
    ids, first, inv = np.unique(grp, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    inv = rank[inv.ravel()]  # (N,) group index 0..K-1
    first = first[order]  # (K,) first row of each group
    ids = ids[order]
    k = ids.size
    nrep = np.bincount(inv, minlength=k)

    def _agree(values: np.ndarray, col: str, show: Callable[[int], str] | None = None) -> None:
        bad = values != values[first][inv]
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            i0 = int(first[inv[i]])
            v0, v = (values[i0], values[i]) if show is None else (show(i0), show(i))
            raise InputError(
                f"rows of group {ids[inv[i]]} disagree on {col}: row {i0 + 1} has "
                f"{v0}, this row has {v}",
                file=src, row=i + 1, column=col)

    _agree(run_, "run")
    _agree(ref, "reference")
    # sigma: all given or all empty within a group
    _agree(np.isnan(sig), "sigma_deg",
           lambda i: "empty" if math.isnan(sig[i]) else f"{math.degrees(sig[i]):g} deg")
    if rep is not None:
        seen: dict[tuple[int, int], int] = {}
        for i in range(n):
            key = (int(inv[i]), int(rep[i]))
            if key in seen:
                raise InputError(
                    f"repeat {rep[i]} of group {ids[inv[i]]} appears twice (also row "
                    f"{seen[key] + 1})", file=src, row=i + 1, column="repeat")
            seen[key] = i

    # --- module displacements: mean and range; rows of a group must be repeats
    mod_min = np.full((k, 3), np.inf)
    mod_max = np.full((k, 3), -np.inf)
    np.minimum.at(mod_min, inv, mod)
    np.maximum.at(mod_max, inv, mod)
    mod_spread = mod_max - mod_min
    if (mod_spread > L_REPEAT_TOLERANCE_MM).any():
        _raise_module_spread(mod, inv, int(np.argwhere(mod_spread > L_REPEAT_TOLERANCE_MM)[0, 0]),
                             ids, src)
    mod_mean = _sums(inv, mod, k) / nrep[:, None]

    # --- attitudes: mean of differences to the group's first measured row
    att_mean = np.full((k, p, 3), np.nan)
    spread = np.full((k, p, 3), np.nan)
    counts = np.zeros((k, p), dtype=int)
    for j in range(p):
        rows = np.flatnonzero(meas[:, j])
        g = inv[rows]
        first_j = np.full(k, n)
        np.minimum.at(first_j, g, rows)
        cnt = np.bincount(g, minlength=k)
        counts[:, j] = cnt
        have = cnt > 0
        x0 = att[first_j[have], j, :]  # (K', 3) reference per measured group
        x0_full = np.zeros((k, 3))
        x0_full[have] = x0
        d = wrap_angle(att[rows, j, :] - x0_full[g])  # (M, 3)
        dsum = _sums(g, d, k)
        dmin = np.full((k, 3), np.inf)
        dmax = np.full((k, 3), -np.inf)
        np.minimum.at(dmin, g, d)
        np.maximum.at(dmax, g, d)
        mean = x0 + dsum[have] / cnt[have, None]
        mean = np.where(mean > math.pi, mean - _TWO_PI, mean)
        mean = np.where(mean < -math.pi, mean + _TWO_PI, mean)
        att_mean[have, j, :] = mean
        spread[have, j, :] = dmax[have] - dmin[have]

    t_mean = None if tim is None else np.bincount(inv, weights=tim, minlength=k) / nrep
    vel_mean = None if vel is None else _sums(inv, vel, k) / nrep[:, None]
    sig_grp = np.full(k, np.nan)
    given = ~np.isnan(sig[first])
    if given.any():
        sq = np.bincount(inv, weights=np.where(np.isnan(sig), 0.0, sig) ** 2, minlength=k)
        sig_grp[given] = np.sqrt(sq[given] / nrep[given])

    return Dataset(
        group=ids.astype(int), modules_mm=mod_mean, attitudes=att_mean,
        repeats=nrep.astype(int), spread=spread, modules_spread_mm=mod_spread, t_s=t_mean,
        run=run_[first].astype(int), reference=ref[first].astype(bool), sigma=sig_grp,
        source=src, sha256=sha256, n_rows=int(n), ignored_columns=tuple(ignored_columns),
        counts=counts, has_run=run is not None, velocities_mm_s=vel_mean,
        has_velocities=vel is not None)


def _sums(idx: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """Column sums of the rows of ``x`` (M, C) per index ``idx`` (M,) in 0..k-1: (k, C)."""
    return np.column_stack([np.bincount(idx, weights=x[:, c], minlength=k)
                            for c in range(x.shape[1])])


def _velocities(values: ArrayLike, n: int, src: str) -> np.ndarray:
    """Module velocities (N, 3) mm/s, finite or NaN (empty)."""
    vel = np.asarray(values, dtype=float)
    if vel.shape != (n, 3):
        raise InputError(f"velocities_mm_s must have shape ({n}, 3), got {vel.shape}", file=src)
    for m, col in enumerate(VELOCITY_COLUMNS):
        _float_array(vel[:, m], n, col, src, allow_nan=True)
    return vel


def _rows_arrays(attitudes: ArrayLike, modules_mm: ArrayLike,
                 src: str) -> tuple[np.ndarray, np.ndarray]:
    """Attitudes as (N, P, 3) (an (N, 3) array is one platform) and modules (N, 3), checked."""
    att = np.array(attitudes, dtype=float)
    if att.ndim == 2 and att.shape[1:] == (3,):
        att = att[:, None, :]
    if att.ndim != 3 or att.shape[2] != 3 or att.shape[1] not in (1, 2):
        raise InputError(f"attitudes must have shape (N, P, 3) with P = 1 or 2, got {att.shape}",
                         file=src)
    mod = np.asarray(modules_mm, dtype=float)
    if mod.shape != (att.shape[0], 3):
        raise InputError(f"modules_mm must have shape ({att.shape[0]}, 3), got {mod.shape}",
                         file=src)
    return att, mod


def _raise_module_spread(mod: np.ndarray, inv: np.ndarray, kbad: int, ids: np.ndarray,
                         src: str) -> None:
    """Raise for the first row of group ``kbad`` whose L leaves the 1 mm window."""
    rows = np.flatnonzero(inv == kbad)
    x = mod[rows]
    span = np.maximum.accumulate(x) - np.minimum.accumulate(x)  # running range (R, 3)
    r, m = (int(v) for v in np.argwhere(span > L_REPEAT_TOLERANCE_MM)[0])
    raise InputError(
        f"rows of group {ids[kbad]} are not repeats of one configuration: "
        f"{MODULE_COLUMNS[m]} spans {span[r, m]:.3f} mm (rows {rows[0] + 1}..{rows[r] + 1}), "
        f"more than {L_REPEAT_TOLERANCE_MM:g} mm",
        file=src, row=int(rows[r]) + 1, column=MODULE_COLUMNS[m])


# ----------------------------------------------------------------------------- writing


def write_dataset(
    path: str | os.PathLike[str] | None,
    *,
    modules_mm: ArrayLike,
    attitudes: ArrayLike,
    group: ArrayLike | None = None,
    repeat: ArrayLike | None = None,
    t_s: ArrayLike | None = None,
    run: ArrayLike | None = None,
    reference: ArrayLike | None = None,
    sigma: ArrayLike | None = None,
    velocities_mm_s: ArrayLike | None = None,
) -> None:
    """Write raw rows as a dataset CSV (SPEC §10.2), atomically.

    Columns in SPEC order: ``group, L1_mm, L2_mm, L3_mm, p1_*_deg[, p2_*_deg]``,
    then those of ``repeat, t_s, run, reference, sigma_deg, v1_mm_s..v3_mm_s`` that
    are given (no velocity columns without ``velocities_mm_s``).
    Numbers get 10 decimals (angles in degrees); NaN angles and sigmas become
    empty cells. The rows are checked like :func:`dataset_from_arrays` (on the
    values as written) before anything is written, so the file always reads back
    with :func:`read_dataset`.

    Parameters
    ----------
    path : path-like or None
        Output file; None or ``"-"`` writes to standard output.
    modules_mm, attitudes, group, repeat, t_s, run, reference, sigma, velocities_mm_s
        As for :func:`dataset_from_arrays`: shapes (N, 3) mm, (N, P, 3) or
        (N, 3) rad, (N,) each and (N, 3) mm/s; angles and sigma in radians.
    """
    src = "<stdout>" if path is None or str(path) == "-" else str(path)
    att, mod = _rows_arrays(attitudes, modules_mm, src)
    n, p = att.shape[:2]

    def fmt(values: np.ndarray) -> list[str]:
        return ["" if math.isnan(v) else format_number(float(v)) for v in values]

    def parse(cells: list[str]) -> np.ndarray:
        return np.array([math.nan if c == "" else float(c) for c in cells])

    header: list[str] = ["group", *MODULE_COLUMNS]
    cols: list[list[str]] = []
    grp = np.arange(1, n + 1) if group is None else _int_array(group, n, "group", src)
    cols.append([str(int(v)) for v in grp])
    cols.extend(fmt(mod[:, m]) for m in range(3))
    for j in range(p):
        header.extend(attitude_columns(j + 1))
        cols.extend(fmt(np.rad2deg(att[:, j, a])) for a in range(3))
    rep = run_ = ref = None
    if repeat is not None:
        rep = _int_array(repeat, n, "repeat", src)
        header.append("repeat")
        cols.append([str(int(v)) for v in rep])
    if t_s is not None:
        header.append("t_s")
        cols.append(fmt(np.asarray(t_s, dtype=float).reshape(-1)))
    if run is not None:
        run_ = _int_array(run, n, "run", src)
        header.append("run")
        cols.append([str(int(v)) for v in run_])
    if reference is not None:
        ref = _int_array(reference, n, "reference", src)
        header.append("reference")
        cols.append([str(int(v)) for v in ref])
    if sigma is not None:
        header.append("sigma_deg")
        cols.append(fmt(np.rad2deg(np.asarray(sigma, dtype=float).reshape(-1))))
    if velocities_mm_s is not None:
        vel = _velocities(velocities_mm_s, n, src)
        header.extend(VELOCITY_COLUMNS)
        cols.extend(fmt(vel[:, m]) for m in range(3))

    # Check exactly what the file will contain (rounding to 10 decimals included).
    c = dict(zip(header, cols, strict=True))
    dataset_from_arrays(
        modules_mm=np.column_stack([parse(c[m]) for m in MODULE_COLUMNS]),
        attitudes=np.deg2rad(np.stack(
            [np.column_stack([parse(c[col]) for col in attitude_columns(j + 1)])
             for j in range(p)], axis=1)),
        group=grp, repeat=rep,
        t_s=None if t_s is None else parse(c["t_s"]),
        run=run_, reference=ref,
        sigma=None if sigma is None else np.deg2rad(parse(c["sigma_deg"])),
        velocities_mm_s=None if velocities_mm_s is None else np.column_stack(
            [parse(c[v]) for v in VELOCITY_COLUMNS]),
        source=src,
    )
    write_table(path, header, cols)
