"""Short human descriptions of sets of error-parameter names, for the report's prose."""

from __future__ import annotations

import re
from collections.abc import Sequence

from hipcal.names import LEG_PARAMETERS

__all__ = ["compact_names"]


def _split(name: str) -> tuple[str, str]:
    base, _, suffix = name.rpartition("_")
    return (base, suffix) if base else (name, "")


def _runs(bases: list[str]) -> list[str]:
    """Compress consecutive numbered bases: da2, da3, da4 -> 'da2–da4' (runs of 3 or more)."""
    out: list[str] = []
    k = 0
    while k < len(bases):
        m = re.fullmatch(r"(.*?)(\d+)", bases[k])
        j = k
        if m:
            while j + 1 < len(bases):
                n = re.fullmatch(r"(.*?)(\d+)", bases[j + 1])
                if not (n and n.group(1) == m.group(1)
                        and int(n.group(2)) == int(m.group(2)) + (j + 1 - k)):
                    break
                j += 1
        if j - k >= 2:
            out.append(f"{bases[k]}–{bases[j]}")
        else:
            out.extend(bases[k:j + 1])
        k = j + 1
    return out


def compact_names(names: Sequence[str], all_names: Sequence[str]) -> str:
    """A short human description of a set of parameter names.

    Leg parameters are grouped by base name and legs, e.g. ``"da2–da4, dal1–dal5
    of every leg"``; platform and module parameters are listed by name.

    Parameters
    ----------
    names : sequence of str
        The names to describe.
    all_names : sequence of str
        Every parameter of the machine (to tell "every leg").

    Returns
    -------
    str
        "none" for an empty set.
    """
    chosen = set(names)
    if not chosen:
        return "none"
    leg_bases = set(LEG_PARAMETERS)
    all_legs = sorted({s for n in all_names for b, s in [_split(n)] if b in leg_bases})
    legs_of: dict[str, list[str]] = {}
    others: list[str] = []
    for n in all_names:
        if n not in chosen:
            continue
        b, s = _split(n)
        if b in leg_bases:
            legs_of.setdefault(b, []).append(s)
        else:
            others.append(n)

    def where(legs: tuple[str, ...]) -> str:
        if list(legs) == all_legs:
            return "of every leg"
        for p in sorted({leg[0] for leg in all_legs}):
            if list(legs) == [leg for leg in all_legs if leg[0] == p] and len(all_legs) > 3:
                return f"of every leg of platform {p}"
        return ("of leg " if len(legs) == 1 else "of legs ") + ", ".join(legs)

    # (1) by identical leg sets
    by_set: dict[tuple[str, ...], list[str]] = {}
    for b in LEG_PARAMETERS:
        if b in legs_of:
            by_set.setdefault(tuple(sorted(legs_of[b])), []).append(b)
    parts1 = [f"{', '.join(_runs(bases))} {where(legs)}" for legs, bases in by_set.items()]
    # (2) by leg
    per_leg: dict[str, list[str]] = {}
    for b in LEG_PARAMETERS:
        for s in legs_of.get(b, []):
            per_leg.setdefault(s, []).append(b)
    parts2 = [f"leg {s}: {', '.join(_runs(per_leg[s]))}" for s in sorted(per_leg)]
    text1, text2 = "; ".join(parts1), "; ".join(parts2)
    text = text1 if len(text1) <= len(text2) else text2
    return "; ".join(p for p in (text, ", ".join(others)) if p)
