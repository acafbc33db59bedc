"""Document blocks of the report and the formatting of their cells.

The report is a list of blocks (:data:`Block`); :mod:`hipcal.report.render`
writes one list as Markdown and as HTML, so both documents carry the same
content. Text may use two inline markups, ``**bold**`` and ```code```.

Library units are mm and rad; every number in a block is in mm or deg (the
helpers here convert), and every column header names its unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hipcal.names import is_angle_name

__all__ = ["Heading", "Para", "Alert", "ALERT_LEVELS", "Table", "Figure", "Block", "fixed",
           "small", "deg", "unit_of", "in_file_units"]


@dataclass
class Heading:
    """A section heading; ``anchor`` makes it a target of the HTML table of contents."""

    level: int
    text: str
    anchor: str = ""


@dataclass
class Para:
    """A paragraph; ``lead`` marks the report's main statement (larger type in HTML);
    ``anchor`` is its HTML id."""

    text: str
    lead: bool = False
    anchor: str = ""


#: Alert levels, most severe first: red, amber, grey.
ALERT_LEVELS = ("severe", "caution", "info")


@dataclass
class Alert:
    """A note, or a warning when ``severe`` (the result itself is in doubt).

    ``level`` is one of :data:`ALERT_LEVELS`; empty means "severe" when ``severe``,
    else "info" (a plain note).
    """

    text: str
    severe: bool = False
    level: str = ""

    @property
    def kind(self) -> str:
        """The effective level: "severe", "caution" or "info"."""
        if self.severe:
            return "severe"
        if self.level and self.level not in ALERT_LEVELS:
            raise ValueError(f"unknown alert level {self.level!r}")
        return self.level or "info"


@dataclass
class Table:
    """A table of text cells; ``align`` is "l" or "r" per column (default all "l");
    ``anchor`` is its HTML id; ``collapsed`` folds it in HTML (``<details>``)."""

    caption: str
    header: list[str]
    rows: list[list[str]]
    align: list[str] = field(default_factory=list)
    wide: bool = False
    anchor: str = ""
    collapsed: bool = False


@dataclass
class Figure:
    """A PNG figure of the report folder (by file name) with its caption."""

    file: str
    caption: str


Block = Heading | Para | Alert | Table | Figure


def deg(x: float) -> float:
    """Radians to degrees."""
    return math.degrees(x)


def fixed(x: float | None, digits: int = 4) -> str:
    """Fixed-point number ("-0.0000" shown as "0.0000"), "—" for None or NaN."""
    if x is None or not np.isfinite(x):
        return "—"
    s = f"{x:.{digits}f}"
    return "0." + "0" * digits if s.lstrip("-") == "0." + "0" * digits else s


def small(x: float | None) -> str:
    """A std or other positive quantity: 4 decimals, or 3 significant digits when tiny."""
    if x is None or not np.isfinite(x):
        return "—"
    return f"{x:.4f}" if x == 0 or abs(x) >= 1e-3 else f"{x:.2e}"


def unit_of(name: str) -> str:
    """File unit of error parameter ``name``: "deg" or "mm"."""
    return "deg" if is_angle_name(name) else "mm"


def in_file_units(name: str, value: float) -> float:
    """Value of error parameter ``name`` in file units (deg for angles, mm)."""
    return deg(value) if is_angle_name(name) else float(value)
