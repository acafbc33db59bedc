"""Strict JSON in and out: what hipcal writes every JSON parser reads.

:func:`dumps_strict` writes absent values (NaN, inf) as ``null`` and never the
``NaN``/``Infinity`` tokens Python's json module emits by default. :func:`loads_checked`
reads a file's JSON text with one-line errors for everything the json module would
raise as something else (huge integers, deep nesting, duplicate keys, NaN tokens).
"""

from __future__ import annotations

import json
import math
from typing import Any

from hipcal.errors import InputError

__all__ = ["dumps_strict", "loads_checked", "NonFinite", "MAX_DEPTH"]

#: Deepest nesting :func:`loads_checked` accepts (hipcal's files nest 4 levels).
MAX_DEPTH = 64
_MAX_INT_DIGITS = 30


def _plain(obj: Any) -> Any:
    """``obj`` with NaN/inf floats as None, numpy scalars/arrays as Python values."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, NonFinite):
        return None
    tolist = getattr(obj, "tolist", None)      # numpy scalars and arrays
    if tolist is not None:
        return _plain(tolist())
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def dumps_strict(obj: Any, *, indent: int | None = 2) -> str:
    """JSON text of ``obj`` that strict parsers accept (RFC 8259).

    NaN and infinities become ``null`` (hipcal's "absent"); numpy values become
    numbers and lists. Raises TypeError for anything else that JSON cannot hold.
    """
    return json.dumps(_plain(obj), indent=indent, allow_nan=False)


class NonFinite:
    """Stands for a ``NaN``/``Infinity`` token read from a file (not a number).

    Numeric checks reject it (it is not a float), so the error names the token;
    provenance fields can map it to None.
    """

    __slots__ = ("token",)

    def __init__(self, token: str) -> None:
        self.token = token

    def __repr__(self) -> str:
        return self.token

    def __eq__(self, other: object) -> bool:
        return isinstance(other, NonFinite) and other.token == self.token

    def __hash__(self) -> int:
        return hash(self.token)


class _Bad(Exception):
    pass


def _int(text: str) -> int:
    if len(text.lstrip("-")) > _MAX_INT_DIGITS:
        raise _Bad(f"an integer of {len(text.lstrip('-'))} digits is too large")
    return int(text)


def _float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise _Bad(f"the number {text[:40]} is out of range")
    return v


def _pairs(pairs: list[tuple[str, Any]]) -> dict:
    d: dict = {}
    for k, v in pairs:
        if k in d:
            raise _Bad(f"duplicate key {k!r}")
        d[k] = v
    return d


def _depth(obj: Any, limit: int) -> int:
    """Nesting depth of ``obj``, stopping once it exceeds ``limit``."""
    stack = [(obj, 1)]
    worst = 0
    while stack:
        o, d = stack.pop()
        if d > limit:
            return d
        worst = max(worst, d)
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values())
        elif isinstance(o, list):
            stack.extend((v, d + 1) for v in o)
    return worst


def loads_checked(text: str, source: str | None = None) -> Any:
    """Parse JSON ``text`` from file ``source``; every failure is an :class:`InputError`.

    ``NaN``, ``Infinity`` and ``-Infinity`` tokens (not JSON, but written by older
    hipcal versions) are returned as :class:`NonFinite` objects so that the caller
    decides: a number field rejects them, a provenance field reads them as absent.

    Raises
    ------
    InputError
        Not JSON (with line and column), an integer over 30 digits, a number out of
        the float range, a duplicate key, nesting deeper than :data:`MAX_DEPTH`.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        obj = json.loads(text, parse_int=_int, parse_float=_float,
                         parse_constant=NonFinite, object_pairs_hook=_pairs)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                         file=source) from None
    except _Bad as exc:
        raise InputError(f"not usable JSON: {exc}", file=source) from None
    except RecursionError:
        raise InputError(f"not usable JSON: nested deeper than {MAX_DEPTH} levels",
                         file=source) from None
    if _depth(obj, MAX_DEPTH) > MAX_DEPTH:
        raise InputError(f"not usable JSON: nested deeper than {MAX_DEPTH} levels", file=source)
    return obj
