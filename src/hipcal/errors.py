"""Errors that hipcal raises for bad input (the CLI turns them into exit code 2)."""

from __future__ import annotations

__all__ = ["InputError", "SolveError"]


class InputError(ValueError):
    """Bad user input: a file, a row, a column or a value that hipcal cannot use.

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


class SolveError(InputError):
    """A kinematic or estimation solve that failed for the given input
    (unreachable pose, non-converging Newton or least-squares run)."""
