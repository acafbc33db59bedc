"""Errors that hipcal raises: bad input (CLI exit 2) and failed solves (CLI exit 1).

Both name where the problem is (file, row, column, key) the same way. A solve
that does not converge is normally a *result* (``Estimate.success`` is False,
with a message, as in ``scipy.optimize.OptimizeResult``); :class:`SolveError`
is for the places that must raise, and is not an :class:`InputError`: the input
may be fine.
"""

from __future__ import annotations

__all__ = ["HipcalError", "InputError", "SolveError", "MIN_NOISE_DEG", "check_noise_deg"]

#: Smallest attitude noise std (deg) a calibration or an identifiability analysis
#: accepts: smaller (or denormal) values overflow the weights 1/sigma.
MIN_NOISE_DEG = 1e-6


class HipcalError(Exception):
    """An expected failure, stated in one line that names where it happened.

    The message names things in library words (the parameter ``noise_deg``, ``pose 3``
    of an array); the command line renders the same error with its flag and file row
    (``--noise-deg``, ``att.csv, row 3``) from ``option`` and ``index``.

    Parameters
    ----------
    reason : str
        What is wrong, in one line ("expected a number, got 'abc'"); with ``option``
        it continues the parameter's name ("must be > 0, got -1").
    file : str, optional
        The file the input came from.
    row : int, optional
        1-based data row, counted as the
        user sees it in a spreadsheet: the first data row is row 1.
    column : str, optional
        Column or field name (CSV, JSON).
    key : str, optional
        Key of a TOML file, as ``[table] name``.
    option : str, optional
        Name of the library parameter that is wrong ("noise_deg"); the message
        starts with it.
    index : int, optional
        0-based index of the offending pose (row) in the input array; the message
        names it as ``item`` ``index + 1`` ("pose 3").
    count : int, optional
        How many poses failed in all, the first at ``index``; above 1 the message
        ends with "(count poses failed)".
    item : str
        What ``index`` counts, in words (default "pose").

    Attributes
    ----------
    detail : str
        ``reason`` as given (without the option, pose and count).
    reason : str
        The message without the file location: pose, option, detail and count.
    message : str
        The whole one-line message.
    """

    def __init__(self, reason: str, *, file: str | None = None, row: int | None = None,
                 column: str | None = None, key: str | None = None, option: str | None = None,
                 index: int | None = None, count: int | None = None, item: str = "pose"
                 ) -> None:
        self.detail = reason
        self.file = file
        self.row = row
        self.column = column
        self.key = key
        self.option = option
        self.index = index
        self.count = count
        self.item = item
        super().__init__(self.message)

    @property
    def reason(self) -> str:
        text = self.detail if self.option is None else f"{self.option} {self.detail}"
        if self.count is not None and self.count > 1:
            text += f" ({self.count} poses failed)"
        return text if self.index is None else f"{self.item} {self.index + 1}: {text}"

    @property
    def message(self) -> str:
        where = []
        if self.file is not None:
            where.append(str(self.file))
        if self.row is not None:
            where.append(f"row {self.row}")
        if self.column is not None:
            where.append(f"column {self.column!r}")
        if self.key is not None:
            where.append(f"key {self.key}")
        return (": ".join([", ".join(where), self.reason])) if where else self.reason


class InputError(HipcalError, ValueError):
    """Bad user input: a file, a row, a column or a value that hipcal cannot use
    (including data that no model can reach: wrong units or machine file)."""


class SolveError(HipcalError, RuntimeError):
    """A numerical solve that did not converge where a result cannot carry it
    (e.g. compensated commands for both platforms, a Monte-Carlo accuracy study)."""


def check_noise_deg(noise_deg: float, option: str = "noise_deg") -> float:
    """``noise_deg`` (deg) if it is a finite number >= :data:`MIN_NOISE_DEG`, else
    :class:`InputError` naming ``option``."""
    import math

    if not (isinstance(noise_deg, (int, float)) and math.isfinite(noise_deg)
            and noise_deg > 0):
        raise InputError(f"must be > 0, got {noise_deg}", option=option)
    if noise_deg < MIN_NOISE_DEG:
        raise InputError(f"must be at least {MIN_NOISE_DEG:g} deg, got {noise_deg:g}",
                         option=option)
    return float(noise_deg)
