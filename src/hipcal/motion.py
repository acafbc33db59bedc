"""Motion of the moving platforms: the paper's gait laws, user trajectories, pose sets (SPEC §6).

Angles are radians in code and degrees in files. An attitude is
θ = (α, β, γ), the rotations about X, Y and Z (SPEC §2): α abduction/adduction,
β internal/external rotation, γ flexion/extension.

Gait laws are entries of the table :data:`GAIT_LAW_TABLE`: per angle an
amplitude, an offset and a phase of one cosine (:class:`GaitLaw`); a new law is
one entry (:func:`register_gait_law`). The built-in laws (t in s, degrees,
evaluated at the phase f·t for a frequency f in Hz):

``iso14242-paper`` (Eq. 22 as printed; ISO 14242-1 ranges AA −4…7°, IER −10…2°, FE −18…25°)
    α = 5.5 cos(2π(t − 0.21)) + 1.5,  β = 6 cos(2πt + π) − 4,  γ = 21.5 cos(2πt) + 3.5

``paper-table-iv`` (the law that reproduces the paper's Table IV theoretical attitudes)
    α = 6 cos(2π(t − 0.21)) + 1.508, β and γ as above.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hipcal.csvio import read_table
from hipcal.errors import InputError

__all__ = [
    "GAIT_LAWS",
    "GAIT_LAW_TABLE",
    "GaitAxis",
    "GaitLaw",
    "register_gait_law",
    "gait_law",
    "WORKSPACE_BOX_DEG",
    "Trajectory",
    "gait_attitudes",
    "sample_times",
    "read_trajectory_csv",
    "trajectory",
    "random_attitudes",
    "poses_from_spec",
    "read_pose_csv",
    "interpolate_attitudes",
]


@dataclass(frozen=True)
class GaitAxis:
    """One angle of a gait law: ``amplitude_deg · cos(2π(f·t + phase_cycles)) + offset_deg``.

    Attributes
    ----------
    amplitude_deg : float
        Amplitude, deg.
    offset_deg : float
        Mean value, deg.
    phase_cycles : float
        Phase added to f·t, in cycles (−0.21: the curve lags by 0.21 of a cycle;
        0.5: a half-cycle shift, i.e. cos(2πt + π)).
    """

    amplitude_deg: float
    offset_deg: float = 0.0
    phase_cycles: float = 0.0

    def __post_init__(self) -> None:
        for name in ("amplitude_deg", "offset_deg", "phase_cycles"):
            v = getattr(self, name)
            try:
                x = float(v)
            except (TypeError, ValueError):
                x = math.nan
            if isinstance(v, bool) or not math.isfinite(x):
                raise InputError(f"gait axis {name} must be a finite number, got {v!r}")
            object.__setattr__(self, name, x)

    def degrees(self, phase_rad: np.ndarray) -> np.ndarray:
        """The angle in deg at the phases 2π f t (rad) of the gait, same shape."""
        return self.amplitude_deg * np.cos(phase_rad + 2.0 * np.pi * self.phase_cycles) \
            + self.offset_deg


@dataclass(frozen=True)
class GaitLaw:
    """A periodic gait law (SPEC §6): one :class:`GaitAxis` per attitude angle.

    Attributes
    ----------
    alpha, beta, gamma : GaitAxis
        Rotations about X (abduction/adduction), Y (internal/external rotation)
        and Z (flexion/extension).
    description : str
        One line on where the law comes from.
    """

    alpha: GaitAxis
    beta: GaitAxis
    gamma: GaitAxis
    description: str = ""

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "gamma"):
            if not isinstance(getattr(self, name), GaitAxis):
                raise InputError(f"gait law {name} must be a GaitAxis, got "
                                 f"{getattr(self, name)!r}")

    def degrees(self, phase_rad: np.ndarray) -> np.ndarray:
        """Attitudes (α, β, γ) in deg, shape (N, 3), at the gait phases 2π f t (N,) rad."""
        out = np.empty((phase_rad.size, 3))
        for k, axis in enumerate((self.alpha, self.beta, self.gamma)):
            out[:, k] = axis.degrees(phase_rad)
        return out


# β and γ of Eq. 22, shared by the built-in laws.
_BETA_EQ22 = GaitAxis(amplitude_deg=6.0, offset_deg=-4.0, phase_cycles=0.5)
_GAMMA_EQ22 = GaitAxis(amplitude_deg=21.5, offset_deg=3.5)

GAIT_LAW_TABLE: dict[str, GaitLaw] = {
    "iso14242-paper": GaitLaw(
        alpha=GaitAxis(amplitude_deg=5.5, offset_deg=1.5, phase_cycles=-0.21),
        beta=_BETA_EQ22, gamma=_GAMMA_EQ22,
        description="Eq. 22 as printed (ISO 14242-1 ranges AA -4..7, IER -10..2, "
                    "FE -18..25 deg)"),
    "paper-table-iv": GaitLaw(
        alpha=GaitAxis(amplitude_deg=6.0, offset_deg=1.508, phase_cycles=-0.21),
        beta=_BETA_EQ22, gamma=_GAMMA_EQ22,
        description="the law that reproduces the paper's Table IV theoretical attitudes"),
}
"""The registry of gait laws by name (SPEC §6): add one with :func:`register_gait_law`."""

GAIT_LAWS: tuple[str, ...] = tuple(GAIT_LAW_TABLE)
"""Names of the built-in gait laws (SPEC §6), the first the default."""

WORKSPACE_BOX_DEG: tuple[tuple[float, float], ...] = ((-4.5, 7.5), (-10.0, 2.0), (-18.0, 25.0))
"""Workspace box (lower, upper) in degrees for (α, β, γ): the ``paper-table-iv`` ranges."""

#: Upper bound on generated sample counts, to turn a typo into an error, not a MemoryError.
_MAX_SAMPLES = 10_000_000

_CSV_COLUMNS = ("t_s", "alpha_deg", "beta_deg", "gamma_deg")


def _positive_finite(value: float, option: str) -> float:
    """Return ``value`` as float, or raise :class:`InputError` naming ``option``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"must be a number, got {value!r}", option=option) from None
    if not math.isfinite(v):
        raise InputError(f"must be finite, got {value!r}", option=option)
    if v <= 0.0:
        raise InputError(f"must be > 0, got {value!r}", option=option)
    return v


def register_gait_law(name: str, law: GaitLaw, *, replace: bool = False) -> None:
    """Add ``law`` to :data:`GAIT_LAW_TABLE` under ``name``.

    Every function that takes a law name (:func:`gait_attitudes`,
    :func:`trajectory`, :func:`poses_from_spec`, :func:`hipcal.limits.mean_gait_attitude`)
    then knows it. The CLI's ``--law`` choices are the built-in :data:`GAIT_LAWS`.

    Raises
    ------
    InputError
        An empty name, a name already taken (unless ``replace``), or ``law`` not a
        :class:`GaitLaw`.
    """
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"a gait law needs a non-empty name, got {name!r}")
    if not isinstance(law, GaitLaw):
        raise InputError(f"gait law {name!r} must be a GaitLaw, got {law!r}")
    if name in GAIT_LAW_TABLE and not replace:
        raise InputError(f"gait law {name!r} exists already (replace=True to redefine it)")
    GAIT_LAW_TABLE[name] = law


def gait_law(name: str) -> GaitLaw:
    """The registered gait law ``name`` (:data:`GAIT_LAW_TABLE`).

    Raises
    ------
    InputError
        Unknown name, listing the known ones.
    """
    try:
        return GAIT_LAW_TABLE[name]
    except (KeyError, TypeError):
        raise InputError(
            f"unknown gait law {name!r}; known laws: {', '.join(GAIT_LAW_TABLE)}"
        ) from None


def gait_attitudes(
    t_s: np.ndarray | float,
    law: str = "iso14242-paper",
    frequency_hz: float = 1.0,
) -> np.ndarray:
    """Attitudes of a gait law at the given times.

    Parameters
    ----------
    t_s : array_like, shape (N,) or scalar
        Times in s.
    law : str
        A name in :data:`GAIT_LAW_TABLE` (the built-in :data:`GAIT_LAWS` or a
        registered one).
    frequency_hz : float
        Gait frequency f in Hz: the law of Eq. 22 is evaluated at the phase f·t,
        so one cycle lasts 1/f s.

    Returns
    -------
    numpy.ndarray, shape (N,) + (3,)
        Attitudes (α, β, γ) in rad, rotations about X, Y, Z.

    Raises
    ------
    InputError
        Unknown law, non-positive or non-finite frequency, non-finite times.
    """
    table_law = gait_law(law)
    f = _positive_finite(frequency_hz, "frequency_hz")
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if t.ndim != 1:
        raise InputError(f"times must be a 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError("times must be finite numbers")
    return np.deg2rad(table_law.degrees(2.0 * np.pi * f * t))


def sample_times(rate_hz: float, cycles: float = 1.0, frequency_hz: float = 1.0) -> np.ndarray:
    """Sample times 0, 1/rate, 2/rate, … strictly below ``cycles / frequency_hz``.

    Parameters
    ----------
    rate_hz : float
        Sample rate in Hz, > 0.
    cycles : float
        Number of gait cycles, > 0 (need not be an integer).
    frequency_hz : float
        Gait frequency in Hz, > 0.

    Returns
    -------
    numpy.ndarray, shape (N,)
        Times in s, N ≥ 1. The end time is excluded (one cycle at 100 Hz gives
        100 samples, t = 0 … 0.99 s); a sample within 1e-9 of a sample period of
        the end counts as the end (floating-point rounding).

    Raises
    ------
    InputError
        A non-positive or non-finite option, or more than 10 000 000 samples.
    """
    rate = _positive_finite(rate_hz, "rate_hz")
    ncyc = _positive_finite(cycles, "cycles")
    f = _positive_finite(frequency_hz, "frequency_hz")
    n_float = ncyc / f * rate
    if not math.isfinite(n_float) or n_float > _MAX_SAMPLES:
        raise InputError(
            f"{rate_hz} over {ncyc} cycle(s) at {f} Hz gives too many samples "
            f"(at most {_MAX_SAMPLES})", option="rate_hz"
        )
    n = max(1, math.ceil(n_float - 1e-9))
    return np.arange(n) / rate


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A platform trajectory: times and attitudes.

    Attributes
    ----------
    t_s : numpy.ndarray, shape (N,)
        Times in s, strictly increasing (read-only array).
    attitudes : numpy.ndarray, shape (N, 3)
        Attitudes (α, β, γ) in rad (read-only array).
    name : str
        The gait-law name or the file path the trajectory came from.
    extra : dict of str to tuple of str
        Extra text columns of a trajectory CSV, carried through unchanged, each
        of length N, in file order (empty for gait laws).
    """

    t_s: np.ndarray
    attitudes: np.ndarray
    name: str
    extra: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.array(self.t_s, dtype=float).reshape(-1)
        att = np.array(self.attitudes, dtype=float)
        if att.shape != (t.size, 3):
            raise ValueError(f"attitudes must have shape ({t.size}, 3), got {att.shape}")
        extra = {str(k): tuple(v) for k, v in self.extra.items()}
        for k, v in extra.items():
            if len(v) != t.size:
                raise ValueError(f"extra column {k!r} has {len(v)} cells, expected {t.size}")
        t.flags.writeable = False
        att.flags.writeable = False
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "attitudes", att)
        object.__setattr__(self, "extra", extra)

    def __len__(self) -> int:
        return int(self.t_s.size)


def read_trajectory_csv(path: str | os.PathLike[str]) -> Trajectory:
    """Read a trajectory CSV with columns ``t_s,alpha_deg,beta_deg,gamma_deg``.

    Columns may come in any order; other columns are carried through as text in
    :attr:`Trajectory.extra`.

    Parameters
    ----------
    path : path-like
        CSV file (``"-"`` reads standard input).

    Returns
    -------
    Trajectory
        ``t_s`` in s, ``attitudes`` in rad, ``name`` the path.

    Raises
    ------
    InputError
        Missing file or column, empty file, non-numeric or empty cell (naming the
        row and column), ``t_s`` not strictly increasing (naming the row), or
        |β| ≥ 90° (naming the row and column).
    """
    table = read_table(path)
    table.require(_CSV_COLUMNS)
    t = table.column("t_s")
    deg = np.column_stack([table.column(c) for c in _CSV_COLUMNS[1:]])
    bad = np.flatnonzero(np.diff(t) <= 0.0)
    if bad.size:
        k = int(bad[0]) + 1  # 0-based index of the offending row
        raise InputError(
            f"t_s must be strictly increasing, got {table.text('t_s')[k]} after "
            f"{table.text('t_s')[k - 1]}",
            file=table.path, row=k + 1, column="t_s",
        )
    bad = np.flatnonzero(np.abs(deg[:, 1]) >= 90.0)
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"|beta| must be < 90 deg, got {table.text('beta_deg')[k]}",
            file=table.path, row=k + 1, column="beta_deg",
        )
    extra = {h: tuple(table.text(h)) for h in table.header if h not in _CSV_COLUMNS}
    return Trajectory(t_s=t, attitudes=np.deg2rad(deg), name=table.path, extra=extra)


def trajectory(
    source: str | os.PathLike[str],
    rate_hz: float = 100.0,
    cycles: float = 1.0,
    frequency_hz: float = 1.0,
) -> Trajectory:
    """A trajectory from a gait-law name or a trajectory CSV.

    Parameters
    ----------
    source : str or path-like
        A name in :data:`GAIT_LAW_TABLE`, or a CSV path (see :func:`read_trajectory_csv`).
    rate_hz, cycles, frequency_hz : float
        Sampling of a gait law (see :func:`sample_times`); ignored for a CSV,
        whose rows give the times.

    Returns
    -------
    Trajectory

    Raises
    ------
    InputError
        Bad options, or ``source`` neither a gait law nor a readable trajectory CSV.
    """
    if isinstance(source, str) and source in GAIT_LAW_TABLE:
        t = sample_times(rate_hz, cycles, frequency_hz)
        return Trajectory(t_s=t, attitudes=gait_attitudes(t, source, frequency_hz), name=source)
    if str(source) != "-" and not Path(source).exists():
        raise InputError(
            f"not a gait law ({', '.join(GAIT_LAW_TABLE)}) and no such file", file=str(source)
        )
    return read_trajectory_csv(source)


def random_attitudes(n: int, seed: int = 0) -> np.ndarray:
    """Attitudes drawn uniformly in :data:`WORKSPACE_BOX_DEG`.

    Parameters
    ----------
    n : int
        Number of attitudes, ≥ 0.
    seed : int
        Seed for ``numpy.random.default_rng``.

    Returns
    -------
    numpy.ndarray, shape (n, 3)
        Attitudes (α, β, γ) in rad. Rows are drawn in order, so the first m rows
        for a seed do not depend on n.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise InputError(f"the number of random attitudes must be an integer >= 0, got {n!r}")
    if n > _MAX_SAMPLES:
        raise InputError(f"at most {_MAX_SAMPLES} random attitudes, got {n}")
    box = np.asarray(WORKSPACE_BOX_DEG, dtype=float)
    rng = np.random.default_rng(seed)
    return np.deg2rad(rng.uniform(box[:, 0], box[:, 1], size=(int(n), 3)))


def _spec_count(spec: str, kind: str, text: str) -> int:
    reason = (f"bad pose set {spec!r}: the count after '{kind}:' must be a positive integer "
              f"(e.g. {kind}:10)")
    try:
        k = int(text.strip())
    except ValueError:
        raise InputError(reason) from None
    if k < 1:
        raise InputError(reason)
    if k > _MAX_SAMPLES:
        raise InputError(f"bad pose set {spec!r}: at most {_MAX_SAMPLES} poses")
    return k


def poses_from_spec(
    spec: str | os.PathLike[str],
    *,
    law: str = "iso14242-paper",
    seed: int = 0,
) -> np.ndarray:
    """A pose set from a short specification.

    Parameters
    ----------
    spec : str or path-like
        ``"gait:K"``: the gait ``law`` at t = 0, 1/K, …, (K−1)/K s (one 1 Hz cycle);
        ``"random:K"``: :func:`random_attitudes` (K, ``seed``);
        anything else: a CSV of poses (``alpha_deg,beta_deg,gamma_deg``, deg; a
        trajectory file qualifies, its ``t_s`` is not needed).
    law : str
        Gait law for ``gait:K``.
    seed : int
        Seed for ``random:K``.

    Returns
    -------
    numpy.ndarray, shape (K, 3)
        Attitudes (α, β, γ) in rad.

    Raises
    ------
    InputError
        Malformed count (``"gait:"``, ``"gait:-1"``, ``"random:abc"``), unknown
        law, or a bad trajectory file.
    """
    if isinstance(spec, str):
        kind, sep, rest = spec.partition(":")
        if sep and kind.strip().lower() == "gait":
            k = _spec_count(spec, "gait", rest)
            return gait_attitudes(np.arange(k) / k, law)
        if sep and kind.strip().lower() == "random":
            return random_attitudes(_spec_count(spec, "random", rest), seed)
    if str(spec) != "-" and not Path(spec).exists():
        raise InputError("not a pose set (gait:K, random:K) and no such file", file=str(spec))
    return read_pose_csv(spec)


def read_pose_csv(path: str | os.PathLike[str]) -> np.ndarray:
    """Attitudes of a pose-set CSV, shape (K, 3) rad: ``alpha_deg,beta_deg,gamma_deg``.

    Unlike a trajectory, a pose set needs no ``t_s`` (the poses need not be in time
    order); other columns are ignored. |beta| must be below 90 deg.
    """
    table = read_table(path)
    table.require(("alpha_deg", "beta_deg", "gamma_deg"))
    att = np.column_stack([table.column(c) for c in ("alpha_deg", "beta_deg", "gamma_deg")])
    bad = np.abs(att[:, 1]) >= 90.0
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"|beta| must be below 90 deg, got {att[k, 1]:g}", file=table.path,
                         row=k + 1, column="beta_deg")
    return np.deg2rad(att)


def interpolate_attitudes(tr: Trajectory, t_s: np.ndarray) -> np.ndarray:
    """Attitudes of trajectory ``tr`` at times ``t_s``, linear in each angle.

    Parameters
    ----------
    tr : Trajectory
    t_s : array-like, shape (M,)
        Times in s; before the first sample and after the last the end attitudes are
        held (:func:`numpy.interp`).

    Returns
    -------
    numpy.ndarray, shape (M, 3)
        Attitudes (α, β, γ) in rad.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    return np.column_stack([np.interp(t, tr.t_s, tr.attitudes[:, k]) for k in range(3)])
