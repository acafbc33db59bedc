"""Errors that hipcal raises: bad input (CLI exit 2) and failed solves (CLI exit 1).

Both name where the problem is (file, row, column, key) the same way. A solve
that does not converge is normally a *result* (``Estimate.success`` is False,
with a message, as in ``scipy.optimize.OptimizeResult``); :class:`SolveError`
is for the places that must raise, and is not an :class:`InputError`: the input
may be fine.
"""

from __future__ import annotations

__all__ = ["HipcalError", "InputError", "SolveError"]


class HipcalError(Exception):
    """An expected failure, stated in one line that names where it happened.

    Parameters
    ----------
    reason : str
        What is wrong, in one line ("expected a number, got 'abc'").
    file : str, optional
        The file the input came from.
    row : int, optional
        1-based data row, counted as the
        user sees it in a spreadsheet: the first data row is row 1.
    column : str, optional
        Column or field name (CSV, JSON).
    key : str, optional
        Key of a TOML file, as ``[table] name``.
    """

    def __init__(
        self,
        reason: str,
        *,
        file: str | None = None,
        row: int | None = None,
        column: str | None = None,
        key: str | None = None,
    ) -> None:
        self.reason = reason
        self.file = file
        self.row = row
        self.column = column
        self.key = key
        super().__init__(self.message)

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
