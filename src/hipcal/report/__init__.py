"""The calibration report: ``report.md``, self-contained ``report.html``, PNG figures (SPEC §9).

:func:`write_report` turns a :class:`hipcal.calibrate.Calibration` into files.
The report only formats: every number and every figure's data come from the
calibration result (the gait check included); nothing here evaluates the model.

Modules, in the order the data pass through them:

- :mod:`~hipcal.report.blocks`: document blocks (heading, paragraph, alert,
  table, figure) and the formatting of numbers in mm and deg;
- :mod:`~hipcal.report.sections` and :mod:`~hipcal.report.tables`: the sections,
  each a function of the calibration returning its blocks;
- :mod:`~hipcal.report.figures`: the PNG figures, one function each (drawn with
  the helpers of :mod:`~hipcal.report.marks`);
- :mod:`~hipcal.report.workers`: the figures rendered in forked processes, started
  before the calibration (:class:`FigureWorkers`);
- :mod:`~hipcal.report.render`: the Markdown and HTML renderers;
- :mod:`~hipcal.report.document`: :func:`write_report`, which assembles them.
"""

from __future__ import annotations

import importlib

#: Public names and their modules; imported on first use, so that a caller of one
#: figure (``hipcal trajectory --plot``) does not load the calibration machinery.
_WHERE = {"write_report": "document", "summary_dict": "trust", "compact_names": "compact",
          "FigureWorkers": "workers",
          "FIGURE_FILES": "sections", "PAPER_PARAMETERS": "sections",
          "PAPER_MEASUREMENTS": "sections"}

__all__ = list(_WHERE)


def __getattr__(name: str) -> object:
    if name in _WHERE:
        return getattr(importlib.import_module(f"hipcal.report.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hipcal.report' has no attribute {name!r}")
