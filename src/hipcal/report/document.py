"""Assemble the report and write its files: ``report.md``, ``report.html``, figures (SPEC §9)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from hipcal.csvio import atomic_write_bytes, atomic_write_text
from hipcal.errors import InputError
from hipcal.report.blocks import Block, Heading, Table
from hipcal.report.render import render_html, render_markdown
from hipcal.report.sections import (
    FIGURE_FILES,
    figures,
    header,
    identifiability,
    paper_comparison,
    prediction,
    priors,
    sensors,
    statement,
    timings,
)
from hipcal.report.tables import table_iii, table_iv, table_v
from hipcal.report.trust import accuracy_section, verdict_section, write_summary
from hipcal.report.workers import render

if TYPE_CHECKING:
    from hipcal.calibrate import Calibration
    from hipcal.report.workers import FigureWorkers

__all__ = ["write_report"]


def write_report(cal: Calibration, out_dir: str | Path, *,
                 trajectory_law: str | None = None,
                 workers: FigureWorkers | None = None) -> list[Path]:
    """Write the calibration report into an existing folder (SPEC §9).

    Writes ``report.md``, a self-contained ``report.html`` (inline CSS, figures
    as base64 ``data:`` URIs, no external resources, no JavaScript) and the PNG
    figures ``fig4_trajectory.png`` (gait law, nominal and compensated module
    commands), ``fig6_errors.png`` (identified errors with posterior-std bars),
    ``fig7_attitude_errors.png`` (attitude errors per group before/after,
    in-sample and held-out), ``spectrum.png`` (singular values) and
    ``joint_usage.png`` (every limit along the compensated gait). Files are
    written one by one, each atomically; making the whole folder appear at once
    is the caller's business (the CLI writes into a temporary folder and renames).

    The report formats what ``cal`` holds and computes nothing: Fig. 4 and the
    joint usage show :attr:`Calibration.gait`. A figure whose data could not be
    computed is left out and the report says why.

    Parameters
    ----------
    cal : Calibration
        The result of :func:`hipcal.calibrate.calibrate`.
    out_dir : str or Path
        Existing output folder.
    trajectory_law : str, optional
        Gait law of Fig. 4 and the joint usage (one of
        :data:`hipcal.motion.GAIT_LAWS`); default the law of ``cal.gait``. Another
        law is checked first by :meth:`Calibration.with_gait_law`.
    workers : FigureWorkers, optional
        Started :class:`hipcal.report.workers.FigureWorkers` that render the figures
        while this process writes the text (the CLI starts them before calibrating);
        default: rendered here, one after the other. The files are the same.

    Also writes ``summary.json`` (:func:`hipcal.report.trust.summary_dict`; strict
    JSON, documented in docs/formats.md): the verdict, the accuracy, the two-station
    trade-off and the shim advice for machines.

    Returns
    -------
    list of Path
        The files written: report.md, report.html, then the figures, then summary.json.

    Raises
    ------
    InputError
        The folder does not exist, or an unknown gait law.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise InputError("output folder does not exist", file=str(out))
    if trajectory_law is not None and (cal.gait is None or trajectory_law != cal.gait.law):
        cal = cal.with_gait_law(trajectory_law)   # unknown law -> InputError, before any file
    fig_blocks, fig_warnings, jobs = figures(cal)
    if workers is not None:
        workers.submit(jobs)        # the workers draw while the text is assembled
    # What to do with the result first (issue 11): the verdict and the accuracy to expect,
    # then what the data determine, then tables and figures; Table III last (collapsed).
    title, *provenance = header(cal)
    blocks: list[Block] = [title]
    blocks += verdict_section(cal)
    blocks += accuracy_section(cal)
    blocks += [Heading(2, "Provenance", "provenance"), *provenance]
    blocks += statement(cal, fig_warnings)
    blocks += prediction(cal)
    blocks += sensors(cal)
    blocks += identifiability(cal)
    blocks += priors(cal)
    blocks += paper_comparison(cal)
    blocks += table_iv(cal)
    blocks += table_v(cal)
    blocks += fig_blocks
    blocks += timings(cal)
    blocks += [replace(b, collapsed=True) if isinstance(b, Table) else b
               for b in table_iii(cal)]
    md_path, html_path = out / "report.md", out / "report.html"
    markdown = render_markdown(blocks)
    images = dict(zip((j.file for j in jobs), render(jobs, workers), strict=True))
    files = [out / f for f in FIGURE_FILES.values() if f in images]
    for p in files:
        atomic_write_bytes(p, images[p.name])
    atomic_write_text(md_path, markdown)
    atomic_write_text(html_path, render_html(
        blocks, images, f"hipcal calibration report: {cal.dataset.source}"))
    summary = write_summary(cal, out)
    return [md_path, html_path, *files, summary]
