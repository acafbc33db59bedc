"""The result of a limit check: one margin row per limit, the violations, the table
(SPEC §10.1; the quantities and their definitions: :mod:`hipcal.limits`).

:func:`combine_checks` joins the results of consecutive blocks of one long input
(``hipcal ik`` on 10^6 poses checks them block by block in bounded memory) into
the result of the whole: the same margins, counts and first violations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from hipcal.machine import Machine

if TYPE_CHECKING:
    from hipcal.limits import JointUsage

__all__ = ["LIMIT_NAMES", "LimitMargin", "Violation", "CheckResult", "combine_checks"]

#: Names of the rows of :attr:`CheckResult.margins`, in order.
LIMIT_NAMES: tuple[str, ...] = (
    "reachability", "S-joint rotation", "U-joint deflection", "U-joint theta1",
    "U-joint theta2", "stroke", "velocity", "acceleration", "conditioning",
)


@dataclass(frozen=True)
class LimitMargin:
    """The worst case of one limit along a trajectory (a row of the check table).

    Values are in display units (``unit``: deg, mm, mm/s, mm/s^2 or 1).

    Attributes
    ----------
    name : str
        One of :data:`LIMIT_NAMES`.
    unit : str
    lower, upper : float or None
        Allowed range; both None = reported only (no limit set).
    minimum, maximum : float
        Range of the quantity along the trajectory (NaN if never computed).
    margin : float or None
        Smallest distance inside the allowed range over all samples and legs
        (negative = exceeded); None when reported only.
    sample : int or None
        0-based sample index where the margin is smallest (or, reported only, where
        the largest magnitude occurs).
    t_s : float or None
        Time of that sample, s.
    where : str
        Leg ("leg 12"), module ("module 2") or platform ("platform 1") of that case.
    exceeded : int
        Number of (sample, leg/module/platform) cases outside the range.
    magnitude : bool
        The range applies to the absolute value (velocity, acceleration).
    """

    name: str
    unit: str
    lower: float | None
    upper: float | None
    minimum: float
    maximum: float
    margin: float | None
    sample: int | None
    t_s: float | None
    where: str
    exceeded: int
    magnitude: bool = False

    @property
    def limited(self) -> bool:
        return self.lower is not None or self.upper is not None

    def allowed(self) -> str:
        """The allowed range as text ("<= 30", ">= 0.02", "450..800", "|value| <= 200", "-")."""
        if self.magnitude and self.upper is not None:
            return f"|value| <= {self.upper:g}"
        if self.lower is not None and self.upper is not None:
            return f"{self.lower:g}..{self.upper:g}"
        if self.upper is not None:
            return f"<= {self.upper:g}"
        if self.lower is not None:
            return f">= {self.lower:g}"
        return "-"


@dataclass(frozen=True)
class Violation:
    """One sample where one leg (module, platform) exceeds one limit.

    Attributes
    ----------
    sample : int
        0-based sample index.
    t_s : float
        Its time, s.
    leg : str
        "leg 12", "module 2" or "platform 1".
    limit : str
        Limit name (:data:`LIMIT_NAMES`).
    value : float
        The quantity there, display units (for reachability the reach margin, mm).
    allowed : str
        The allowed range, display units (:meth:`LimitMargin.allowed`).
    unit : str
    note : str
        Extra text (the IK status message for reachability), else "".
    """

    sample: int
    t_s: float
    leg: str
    limit: str
    value: float
    allowed: str
    unit: str
    note: str = ""

    def message(self) -> str:
        """One line: limit, time and sample, leg, value against the allowed range."""
        text = (f"{self.limit} exceeded at t = {self.t_s:.4g} s (sample {self.sample + 1}), "
                f"{self.leg}: {self.value:.4g} {self.unit}, allowed {self.allowed} {self.unit}")
        return f"{text} ({self.note})" if self.note else text


@dataclass(frozen=True)
class CheckResult:
    """Result of :func:`check_trajectory`.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Sample times, s.
    modules : ndarray, shape (N, 3)
        Module displacement commands, mm.
    velocity, acceleration : ndarray, shape (N, 3)
        Module velocity (mm/s) and acceleration (mm/s^2), :func:`module_rates`.
    usage : dict of int to JointUsage
        Joint usage of each checked platform at the attitude it reaches.
    margins : tuple of LimitMargin
        One row per limit, in :data:`LIMIT_NAMES` order.
    violations : tuple of Violation
        Every (sample, leg, limit) outside its range, sorted by sample.
    machine : Machine
        The machine whose limits were checked.
    """

    t_s: np.ndarray
    modules: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    usage: dict[int, JointUsage]
    margins: tuple[LimitMargin, ...]
    violations: tuple[Violation, ...]
    machine: Machine

    @property
    def ok(self) -> bool:
        """True when every sample is within every limit."""
        return not self.violations

    def margin(self, name: str) -> LimitMargin:
        """The row of limit ``name``."""
        for m in self.margins:
            if m.name == name:
                return m
        raise KeyError(name)

    def first_violations(self) -> list[Violation]:
        """The earliest violation of each exceeded limit, in :data:`LIMIT_NAMES` order."""
        out = []
        for name in LIMIT_NAMES:
            v = [x for x in self.violations if x.limit == name]
            if v:
                out.append(v[0])
        return out

    def table(self) -> str:
        """The margins as a fixed-width text table (one row per limit).

        Never prints NaN or inf: a limit that no sample has a value for (every leg's
        IK failed there) shows "n/a" and the status "unchecked", explained below the
        table.
        """
        head = ("limit", "unit", "min", "max", "allowed", "worst margin", "t_s", "where",
                "status")
        rows = [head]
        blank = False
        for m in self.margins:
            valued = math.isfinite(m.minimum) and math.isfinite(m.maximum)
            if m.limited:
                status = "EXCEEDED" if m.exceeded else "ok" if valued else "unchecked"
                if m.exceeded:
                    status += f" ({m.exceeded} samples)"
            else:
                status = "reported"
            blank = blank or not valued
            rows.append((m.name, m.unit, _fmt(m.minimum), _fmt(m.maximum), m.allowed(),
                         "-" if m.margin is None else _fmt(m.margin),
                         "-" if m.t_s is None else f"{m.t_s:.4g}", m.where or "-", status))
        widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                 for r in rows]
        if blank:
            lines.append("n/a: no sample has a value for this limit (every leg's IK failed "
                         "there; see reachability)")
        return "\n".join(lines) + "\n"

    def summary(self) -> CheckResult:
        """This result without its per-sample arrays (times, modules, rates, usage): the
        margins and violations, all :func:`combine_checks` needs of a block."""
        empty = np.empty((0, 3))
        return replace(self, t_s=np.empty(0), modules=empty, velocity=empty,
                       acceleration=empty, usage={})


def _fmt(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:.4g}"


def _legs(platforms: Sequence[int]) -> list[str]:
    return [f"leg {j}{i}" for j in platforms for i in (1, 2, 3)]


def _row(name: str, unit: str, values: np.ndarray, labels: Sequence[str], t: np.ndarray,
         lower: float | None, upper: float | None, *, magnitude: bool = False,
         extra_bad: np.ndarray | None = None, notes: np.ndarray | None = None,
         offset: int = 0) -> tuple[LimitMargin, list[Violation]]:
    """Margin row and violations of ``values`` (N, K) with column labels ``labels``.

    ``magnitude``: the limit applies to |value| (velocity, acceleration).
    ``extra_bad``: (N, K) cases that violate whatever the value (IK failures).
    ``offset``: index of the first sample in the whole input (a block of it).
    """
    v = np.asarray(values, dtype=float)
    finite = np.isfinite(v)
    any_finite = bool(finite.any())
    a = np.abs(v) if magnitude else v
    if any_finite:
        vmin, vmax = float(np.nanmin(v)), float(np.nanmax(v))
    else:
        vmin = vmax = math.nan
    limited = lower is not None or upper is not None
    # Distance inside the range per case, +inf where the value is not finite (or there
    # is no limit); -inf never occurs (a finite value minus a finite limit).
    if limited:
        with np.errstate(invalid="ignore", over="ignore"):
            if lower is not None and upper is not None:
                m = np.fmin(a - lower, upper - a)
            elif lower is not None:
                m = a - lower
            else:
                m = upper - a
        np.copyto(m, np.inf, where=~finite)
    else:
        m = np.full(v.shape, np.inf) if extra_bad is not None else None
    if extra_bad is not None:
        m = np.where(extra_bad, np.minimum(m, 0.0), m)
        bad = (m < 0) | extra_bad
    elif m is not None:
        bad = m < 0
    else:
        bad = None                         # reported only: nothing can be exceeded
    k: tuple[int, ...] | None
    margin: float | None
    first = int(np.argmin(m)) if limited and m.size else 0
    if limited and m.size and m.flat[first] < np.inf:
        k = tuple(int(x) for x in np.unravel_index(first, m.shape))
        margin = float(m[k])
    elif limited:
        k, margin = None, math.nan
    elif any_finite:
        mag = np.where(finite, np.abs(v), -np.inf)
        k = tuple(int(x) for x in np.unravel_index(int(np.argmax(mag)), v.shape))
        margin = None
    else:
        k, margin = None, None
    exceeded = 0 if bad is None else int(np.count_nonzero(bad))
    shown = LimitMargin(name=name, unit=unit, lower=lower, upper=upper, minimum=vmin,
                        maximum=vmax, margin=margin,
                        sample=None if k is None else int(k[0]) + offset,
                        t_s=None if k is None else float(t[k[0]]),
                        where="" if k is None else labels[int(k[1])],
                        exceeded=exceeded, magnitude=magnitude)
    allowed = shown.allowed()
    viol = [Violation(int(n) + offset, float(t[n]), labels[int(c)], name, float(v[n, c]), allowed,
                      unit,
                      "" if notes is None else str(notes[n, c]))
            for n, c in (np.argwhere(bad) if exceeded else ())]
    return shown, viol


def combine_checks(parts: Sequence[CheckResult]) -> CheckResult:
    """One check result of consecutive blocks of one input, as if checked whole.

    Each part is the check of the samples that follow the previous part's, made with
    ``sample_offset`` = the number of samples before it (:func:`hipcal.limits.check_poses`),
    so that its violations and margins already name samples of the whole input.
    Margins, counts and the first violation of each limit are those of the whole
    (the smallest margin at its earliest sample); per-sample arrays are concatenated
    (empty for parts reduced by :meth:`CheckResult.summary`), ``usage`` too when every
    part has it. Velocity and acceleration are those of each block (untimed poses only
    report them).
    """
    if not parts:
        raise ValueError("combine_checks needs at least one part")
    first = parts[0]
    margins = tuple(_combine_margin([p.margins[k] for p in parts])
                    for k in range(len(first.margins)))
    violations = tuple(v for p in parts for v in p.violations)

    def cat(attr: str) -> np.ndarray:
        return np.concatenate([getattr(p, attr) for p in parts])

    usage = {}
    if all(p.usage for p in parts):
        usage = {j: _combine_usage([p.usage[j] for p in parts]) for j in first.usage}
    return CheckResult(t_s=cat("t_s"), modules=cat("modules"), velocity=cat("velocity"),
                       acceleration=cat("acceleration"), usage=usage, margins=margins,
                       violations=violations, machine=first.machine)


def _combine_usage(parts: Sequence[JointUsage]) -> JointUsage:
    from dataclasses import fields

    arrays = {f.name: np.concatenate([getattr(u, f.name) for u in parts])
              for f in fields(parts[0]) if f.name != "platform"}
    return replace(parts[0], **arrays)


def _combine_margin(parts: Sequence[LimitMargin]) -> LimitMargin:
    """One margin row of consecutive blocks (see :func:`combine_checks`)."""
    m0 = parts[0]
    lows = [m.minimum for m in parts if math.isfinite(m.minimum)]
    highs = [m.maximum for m in parts if math.isfinite(m.maximum)]
    exceeded = sum(m.exceeded for m in parts)
    at = [m for m in parts if m.sample is not None]
    if m0.limited:
        # min() keeps the first of equal margins: the earliest block, as argmin would.
        best = min(at, key=lambda m: m.margin, default=None)
        margin = math.nan if best is None else best.margin
    else:
        # the largest magnitude, first of equals (argmax over the whole)
        best = max(at, key=lambda m: max(abs(m.minimum), abs(m.maximum)), default=None)
        margin = None
    return replace(m0, minimum=min(lows) if lows else math.nan,
                   maximum=max(highs) if highs else math.nan, margin=margin,
                   sample=None if best is None else best.sample,
                   t_s=None if best is None else best.t_s,
                   where="" if best is None else best.where, exceeded=exceeded)
