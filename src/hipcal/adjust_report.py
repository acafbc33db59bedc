"""Files of a slider adjustment: adjust.json, the adjusted model, a short report (issue 14).

:func:`write_adjustment` writes the folder of ``hipcal adjust``: ``adjust.json``
(strict JSON, documented in ``docs/adjust.md``), ``model.json`` (the model after
the shims, SPEC §10.3), ``adjust.md`` and a self-contained ``adjust.html`` with one
figure (``adjust_errors.png``, embedded in the HTML as a base64 PNG). The folder
appears in one rename: a failure leaves no partial folder and any earlier one
untouched.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hipcal import __version__
from hipcal.adjust import CASES, SHIM_NAMES, Adjustment, ErrorStats
from hipcal.csvio import atomic_write_bytes, atomic_write_text
from hipcal.model import Model, model_json
from hipcal.outputs import write_folder

__all__ = ["write_adjustment", "adjustment_dict", "adjusted_model", "FILES", "FORMAT_VERSION"]

#: Files written into the output folder, in this order.
FILES: tuple[str, ...] = ("adjust.json", "model.json", "adjust.md", "adjust.html",
                          "adjust_errors.png")
#: ``"version"`` of ``adjust.json`` (``"format": "hipcal-adjust"``).
FORMAT_VERSION = 1

_AXES = ("alpha", "beta", "gamma")
_CASE_TEXT = {
    "platform_1_only": "--platform 1 (platform 1 corrected exactly)",
    "both_no_shims": "--platform both, no shims",
    "both_with_shims": "--platform both with the shims (adjusted model)",
}
_DPI = 120


def _num(x: float, digits: int = 6) -> float | None:
    """A finite float rounded to ``digits`` decimals, None for NaN/inf (strict JSON)."""
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def _stats_dict(s: ErrorStats) -> dict:
    out: dict = {}
    for j in range(s.max_deg.shape[0]):
        out[str(j + 1)] = {a: {"max_deg": _num(s.max_deg[j, k]), "rms_deg": _num(s.rms_deg[j, k])}
                           for k, a in enumerate(_AXES)}
    out["max_deg"] = _num(s.max_all_deg)
    out["rms_deg"] = _num(s.rms_all_deg)
    out["unreached_samples"] = {str(j + 1): int(n) for j, n in enumerate(s.unreached)}
    return out


def adjusted_model(model: Model, adjustment: Adjustment) -> Model:
    """The model after the shims: same machine, dL_2i + u_i; provenance in
    ``calibration["slider_adjustment"]`` (the simulation record of a truth model is
    dropped: the shimmed machine is not the one simulated)."""
    calibration = dict(model.calibration or {})
    calibration["slider_adjustment"] = {
        "shim_mm": {str(i + 1): float(u) for i, u in enumerate(adjustment.shim_mm)},
        "parameters": list(SHIM_NAMES), "tool": f"hipcal {__version__} adjust"}
    return Model(model.machine, adjustment.adjusted_errors, calibration, None)


def adjustment_dict(model: Model, adjustment: Adjustment, source: str | None = None) -> dict:
    """The content of ``adjust.json`` (every number finite; units mm and deg)."""
    a = adjustment
    tr = a.trajectory
    lo, hi = a.slider2_allowed_mm
    sens = a.sensitivity
    limits = a.limits
    return {
        "format": "hipcal-adjust", "version": FORMAT_VERSION,
        "units": {"length": "mm", "angle": "deg"},
        "hipcal_version": __version__,
        "model": {"source": source, "adjusted_model": "model.json"},
        "shim_mm": {str(i + 1): float(u) for i, u in enumerate(a.shim_mm)},
        "parameters": {str(i + 1): n for i, n in enumerate(SHIM_NAMES)},
        "adjusted_errors_mm": {n: a.adjusted_errors[n] for n in SHIM_NAMES},
        "success": a.success, "status": a.status, "message": a.message,
        "nfev": a.nfev, "njev": a.njev,
        "bounded": {str(i + 1): bool(b) for i, b in enumerate(a.bounded)},
        "bound_reasons": {str(i + 1): r or None for i, r in enumerate(a.bound_reasons)},
        "bounds_mm": {str(i + 1): [_num(a.bounds_mm[i, 0]), _num(a.bounds_mm[i, 1])]
                      for i in range(3)},
        "max_shim_mm": a.max_shim_mm,
        "weights": {ax: _num(w) for ax, w in zip(_AXES, a.weights, strict=True)},
        "trajectory": {
            "source": tr.name, "samples": len(tr),
            "t_start_s": _num(tr.t_s[0]), "t_end_s": _num(tr.t_s[-1]),
            "timed": tr.name != "poses", "period_s": None if a.period_s is None
            else _num(a.period_s),
            "range_deg": {ax: [_num(np.rad2deg(tr.attitudes[:, k].min())),
                               _num(np.rad2deg(tr.attitudes[:, k].max()))]
                          for k, ax in enumerate(_AXES)},
        },
        "predicted": {case: _stats_dict(a.stats[case]) for case in CASES},
        "gain": {"rms_ratio": _num(a.stats["both_with_shims"].rms_all_deg
                                   / a.stats["both_no_shims"].rms_all_deg)
                 if a.stats["both_no_shims"].rms_all_deg > 0 else None,
                 "max_ratio": _num(a.stats["both_with_shims"].max_all_deg
                                   / a.stats["both_no_shims"].max_all_deg)
                 if a.stats["both_no_shims"].max_all_deg > 0 else None},
        "sensitivity": {
            "shim_error_mm": sens.shim_error_mm,
            "method": "exact: each of the 8 sign combinations of the shim error on the 3 "
                      "modules, commands from the adjusted model; worst case reported",
            "max_deg": _num(sens.max_all_deg), "rms_deg": _num(sens.rms_all_deg),
            "per_platform": {str(j + 1): {ax: {"max_deg": _num(sens.max_deg[j, k]),
                                               "rms_deg": _num(sens.rms_deg[j, k])}
                                          for k, ax in enumerate(_AXES)}
                             for j in range(sens.max_deg.shape[0])},
            "worst_signs": list(sens.worst_signs),
        },
        "limits": {
            "ok": a.limits_ok,
            "joint_and_stroke_ok": limits.ok,
            "violations": [v.message() for v in limits.first_violations()],
            "slider2_stroke": {
                "ok": a.slider2_ok, "allowed_mm": [_num(lo), _num(hi)],
                "range_mm": {str(i + 1): [_num(a.slider2_mm[i, 0]), _num(a.slider2_mm[i, 1])]
                             for i in range(3)}},
        },
    }


# ----------------------------------------------------------------------------------------
# figure


def _figure_png(adjustment: Adjustment) -> bytes:
    """Both platforms' attitude errors along the trajectory for the three cases, PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    a = adjustment
    tr = a.trajectory
    timed = tr.name != "poses"
    x = tr.t_s if timed else np.arange(1, len(tr) + 1)
    fig = Figure(figsize=(11, 5.6), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3, sharex=True)
    style = {"platform_1_only": dict(color="0.55", ls="--", lw=1.1),
             "both_no_shims": dict(color="#d9771e", lw=1.3),
             "both_with_shims": dict(color="#2b5797", lw=1.8)}
    labels = (r"$\alpha$ (AA, about X)", r"$\beta$ (IER, about Y)", r"$\gamma$ (FE, about Z)")
    for case in CASES:
        r = np.rad2deg(a.commands[case].reached - a.commands[case].desired)
        for j in range(2):
            for k in range(3):
                axes[j, k].plot(x, r[:, j, k], label=_CASE_TEXT[case], **style[case])
    for j in range(2):
        for k in range(3):
            ax = axes[j, k]
            ax.axhline(0.0, color="k", lw=0.5)
            ax.grid(True, lw=0.4, alpha=0.5)
            if j == 0:
                ax.set_title(labels[k], fontsize=10)
            if k == 0:
                ax.set_ylabel(f"platform {j + 1} error (deg)")
            if j == 1:
                ax.set_xlabel("t (s)" if timed else "pose")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    fig.suptitle(f"Attitude errors along {tr.name} (model prediction, reached - desired)",
                 fontsize=11)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


# ----------------------------------------------------------------------------------------
# report


def _f(x: float, digits: int = 3) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}"


def _report_parts(adjustment: Adjustment, source: str | None) -> list[tuple[str, object]]:
    """The report as (kind, content) blocks: "h1"/"h2"/"p"/"table"/"figure"."""
    a = adjustment
    b, s = a.stats["both_no_shims"], a.stats["both_with_shims"]
    sens = a.sensitivity
    tr = a.trajectory
    out: list[tuple[str, object]] = [("h1", "Slider adjustment: two stations from one set of "
                                            "commands")]
    where = f"model `{source}`, " if source else ""
    out.append(("p", f"{where}trajectory `{tr.name}` ({len(tr)} samples). Predicted with the "
                     "model: its accuracy is the model's (a calibrated model predicts to "
                     "within its validation error)."))
    out.append(("p", "**Shims** (platform-2 slider of each module, + = moved up): "
                     + ", ".join(f"module {i + 1} **{u:+.3f} mm**" for i, u in
                                 enumerate(a.shim_mm))
                + f". Driving with `--platform both` from the adjusted model (`model.json`): "
                  f"max error {_f(b.max_all_deg)} -> {_f(s.max_all_deg)} deg, RMS "
                  f"{_f(b.rms_all_deg)} -> {_f(s.rms_all_deg)} deg over both platforms "
                  f"({a.gain:.1f}x lower RMS)."))
    if a.bounded.any():
        out.append(("p", "**Bounded:** " + "; ".join(
            f"module {i + 1} ({a.bound_reasons[i]})" for i in np.flatnonzero(a.bounded))
            + f". {a.message}"))
    rows = [[f"{i + 1}", f"{a.shim_mm[i]:+.4f}", f"{a.bounds_mm[i, 0]:+.2f} .. "
             f"{a.bounds_mm[i, 1]:+.2f}", f"{a.slider2_mm[i, 0]:.2f} .. {a.slider2_mm[i, 1]:.2f}",
             "yes" if a.bounded[i] else "no"] for i in range(3)]
    lo, hi = a.slider2_allowed_mm
    out.append(("h2", "Shims"))
    out.append(("table", (["module", "shim (mm)", "allowed shim (mm)",
                           f"platform-2 slider along the trajectory (mm; stroke {lo:g} .. "
                           f"{hi:g})", "bounded"], rows)))
    out.append(("h2", "Predicted attitude errors (deg)"))
    head = ["commands", "platform"] + [f"{ax} max" for ax in _AXES] + [
        f"{ax} RMS" for ax in _AXES]
    rows = []
    for case in CASES:
        st = a.stats[case]
        for j in range(2):
            rows.append([_CASE_TEXT[case], str(j + 1)] + [_f(v) for v in st.max_deg[j]]
                        + [_f(v) for v in st.rms_deg[j]])
    out.append(("table", (head, rows)))
    for case in CASES:
        for j, n in enumerate(a.stats[case].unreached):
            if n:
                out.append(("p", f"With {_CASE_TEXT[case]}, platform {j + 1} cannot assemble "
                                 f"at {n} of {len(tr)} samples (forward kinematics fails): "
                                 "left out of its numbers above."))
    out.append(("h2", "Sensitivity"))
    out.append(("p", f"A shim set {sens.shim_error_mm:g} mm off on every module (worst of the 8 "
                     f"sign combinations, computed exactly) gives up to {_f(sens.max_all_deg)} "
                     f"deg max and {_f(sens.rms_all_deg)} deg RMS instead of "
                     f"{_f(s.max_all_deg)} / {_f(s.rms_all_deg)} deg with exact shims; the "
                     "verification run (below) shows what was reached."))
    out.append(("h2", "Limits"))
    if a.limits_ok:
        out.append(("p", "Every joint, stroke and conditioning limit of the machine file holds "
                         "along the trajectory with the shimmed commands, and every platform-2 "
                         "slider stays within its stroke."))
    else:
        lines = [v.message() for v in a.limits.first_violations()]
        if not a.slider2_ok:
            lines.append(f"a platform-2 slider leaves its stroke {lo:g} .. {hi:g} mm")
        out.append(("p", "**Limits exceeded with the shimmed commands:** " + "; ".join(lines)))
    out.append(("h2", "Errors along the trajectory"))
    out.append(("figure", ("adjust_errors.png", "Attitude errors of both platforms (reached - "
                           "desired, deg) with --platform 1 commands, --platform both without "
                           "shims, and --platform both with the shims and the adjusted model.")))
    out.append(("h2", "Next steps"))
    out.append(("p", "1. Move the platform-2 slider of each module by its shim (a spacer or a "
                     "new clamp position; + = up its module). 2. Measure a short verification "
                     "set (a few gait poses, both platforms). 3. Recalibrate starting from "
                     "`model.json` (the shims now show up in dL_21, dL_22, dL_23). 4. Drive the "
                     "machine with `hipcal ik --platform both` commands of the new model."))
    out.append(("p", f"Solver: scipy least_squares, status {a.status} ({a.message}); "
                     f"{a.nfev} evaluations."))
    return out


def _markdown(parts: list[tuple[str, object]]) -> str:
    lines: list[str] = []
    for kind, c in parts:
        if kind == "h1":
            lines += [f"# {c}", ""]
        elif kind == "h2":
            lines += [f"## {c}", ""]
        elif kind == "p":
            lines += [str(c), ""]
        elif kind == "table":
            head, rows = c
            lines.append("| " + " | ".join(head) + " |")
            lines.append("|" + "|".join(":---" if k < 1 else "---:" for k in range(len(head)))
                         + "|")
            lines += ["| " + " | ".join(r) + " |" for r in rows]
            lines.append("")
        elif kind == "figure":
            file, caption = c
            lines += [f"![{file}]({file})", "", f"*{caption}*", ""]
    return "\n".join(lines).rstrip() + "\n"


def _inline(text: str) -> str:
    import re

    s = html.escape(text, quote=False)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)


_CSS = ("body{font-family:'DejaVu Sans',Helvetica,Arial,sans-serif;color:#1d2330;margin:0;"
        "line-height:1.45;font-size:15px}main{max-width:1160px;margin:0 auto;padding:24px 28px}"
        "h1{font-size:24px;border-bottom:3px solid #2b5797;padding-bottom:6px}"
        "h2{font-size:19px;color:#2b5797;border-bottom:1px solid #c8d3e6;margin-top:28px}"
        "table{border-collapse:collapse;font-size:13px}th,td{border:1px solid #d4d9e2;"
        "padding:3px 7px}th{background:#e9eef7;text-align:left}td.r{text-align:right;"
        "font-family:'DejaVu Sans Mono',monospace}code{background:#f1f3f7;padding:0 3px}"
        "figure img{max-width:100%;height:auto;border:1px solid #e1e5ec}"
        "figcaption{font-size:13px;color:#444}")


def _html(parts: list[tuple[str, object]], png: bytes) -> str:
    body: list[str] = []
    title = "Slider adjustment"
    for kind, c in parts:
        if kind == "h1":
            title = str(c)
            body.append(f"<h1>{_inline(str(c))}</h1>")
        elif kind == "h2":
            body.append(f"<h2>{_inline(str(c))}</h2>")
        elif kind == "p":
            body.append(f"<p>{_inline(str(c))}</p>")
        elif kind == "table":
            head, rows = c
            h = "".join(f"<th>{_inline(x)}</th>" for x in head)
            r = "\n".join("<tr>" + "".join(
                f'<td class="{"l" if k < 1 else "r"}">{_inline(x)}</td>' for k, x in
                enumerate(row)) + "</tr>" for row in rows)
            body.append(f"<table><thead><tr>{h}</tr></thead>\n<tbody>\n{r}\n</tbody></table>")
        elif kind == "figure":
            file, caption = c
            data = base64.b64encode(png).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(file)}" src="data:image/png;base64,'
                        f'{data}"><figcaption>{_inline(caption)}</figcaption></figure>')
    return ('<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            "<main>\n" + "\n".join(body) + "\n</main>\n</body>\n</html>\n")


# ----------------------------------------------------------------------------------------
# the folder


def write_adjustment(out_dir: str | os.PathLike[str], model: Model, adjustment: Adjustment,
                     *, source: str | None = None,
                     inputs: Sequence[str | os.PathLike[str]] = ()) -> list[Path]:
    """Write the folder of ``hipcal adjust``: adjust.json, model.json, adjust.md/html, PNG.

    Parameters
    ----------
    out_dir : path-like
        Output folder; its parent must exist. Written by
        :func:`hipcal.outputs.write_folder`: only once everything is written, and an
        existing folder only if it holds nothing but hipcal's files.
    model : Model
        The model the adjustment was computed for (the input of :func:`hipcal.adjust.
        adjust_sliders`).
    adjustment : Adjustment
    source : str, optional
        Where the model came from (its file name), recorded in adjust.json and the report.
    inputs : sequence of path-like
        The command's input files; none may lie inside ``out_dir``.

    Returns
    -------
    list of Path
        The files written (:data:`FILES`), at their final place.
    """
    out = Path(out_dir)
    parts = _report_parts(adjustment, source)
    png = _figure_png(adjustment)
    text = json.dumps(adjustment_dict(model, adjustment, source), indent=2,
                      allow_nan=False) + "\n"

    def write(tmp: Path) -> None:
        atomic_write_text(tmp / "adjust.json", text)
        atomic_write_text(tmp / "model.json", model_json(adjusted_model(model, adjustment)))
        atomic_write_text(tmp / "adjust.md", _markdown(parts))
        atomic_write_text(tmp / "adjust.html", _html(parts, png))
        atomic_write_bytes(tmp / "adjust_errors.png", png)

    write_folder(out, write, inputs=inputs, legacy=frozenset(FILES))
    return [out / f for f in FILES]
