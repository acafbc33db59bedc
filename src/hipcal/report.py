"""The calibration report: ``report.md``, self-contained ``report.html``, PNG figures (SPEC §9).

:func:`write_report` turns a :class:`hipcal.calibrate.Calibration` into files.
The report is first built as a list of blocks (headings, paragraphs, warnings,
tables, figures); one renderer writes them as Markdown, another as HTML, so the
two documents always carry the same content. The HTML page needs nothing but
itself: CSS is inline and the figures are embedded as base64 ``data:`` URIs.

Library units are mm and rad; every number in the report is in mm or deg,
and every column header names its unit.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hipcal import __version__
from hipcal.calibrate import Calibration
from hipcal.compensate import command_modules
from hipcal.errors import InputError
from hipcal.estimators import estimator
from hipcal.figures import plot_attitude_errors, plot_errors, plot_spectrum, plot_trajectory
from hipcal.identify import COMBINED, IDENTIFIABLE, NOT_OBSERVABLE
from hipcal.motion import gait_attitudes, sample_times
from hipcal.names import LEG_PARAMETERS, is_angle_name
from hipcal.transforms import wrap_angle
from hipcal.validate import AttitudeMetrics

log = logging.getLogger(__name__)

__all__ = ["write_report", "compact_names", "FIGURE_FILES", "PAPER_PARAMETERS",
           "PAPER_MEASUREMENTS"]

#: Figure files of the report, in the order they appear.
FIGURE_FILES = {"fig4": "fig4_trajectory.png", "fig6": "fig6_errors.png",
                "fig7": "fig7_attitude_errors.png", "spectrum": "spectrum.png",
                "joints": "joint_usage.png"}

#: The paper identifies this many parameters ...
PAPER_PARAMETERS = 123
#: ... from this many scalar measurements (10 groups x 2 platforms x 3 angles).
PAPER_MEASUREMENTS = 60

_AXES = ("α", "β", "γ")
_COMBINED_SHOWN = 4          # partners listed in Table III before "+ n more"
_LAW_FREQUENCY_HZ, _LAW_RATE_HZ = 1.0, 100.0


# ------------------------------------------------------------------------------ blocks


@dataclass
class _Heading:
    level: int
    text: str
    anchor: str = ""


@dataclass
class _Para:
    text: str                 # inline markup: **bold**, `code`
    lead: bool = False        # the report's main statement (larger type in HTML)


@dataclass
class _Warning:
    text: str
    severe: bool = False


@dataclass
class _Table:
    caption: str
    header: list[str]
    rows: list[list[str]]
    align: list[str] = field(default_factory=list)     # "l" or "r" per column
    wide: bool = False


@dataclass
class _Figure:
    file: str
    caption: str


_Block = _Heading | _Para | _Warning | _Table | _Figure


# ------------------------------------------------------------------------------ helpers


def _deg(x: float) -> float:
    return math.degrees(x)


def _f(x: float, digits: int = 4) -> str:
    """Fixed-point number, '—' for NaN."""
    if x is None or not np.isfinite(x):
        return "—"
    s = f"{x:.{digits}f}"
    return "0." + "0" * digits if s.lstrip("-") == "0." + "0" * digits else s


def _small(x: float) -> str:
    """A std or other positive quantity: 4 decimals, or 3 significant digits when tiny."""
    if x is None or not np.isfinite(x):
        return "—"
    return f"{x:.4f}" if x == 0 or abs(x) >= 1e-3 else f"{x:.2e}"


def _unit(name: str) -> str:
    return "deg" if is_angle_name(name) else "mm"


def _in_file_units(name: str, value: float) -> float:
    return _deg(value) if is_angle_name(name) else float(value)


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


def _metric_cells(m: AttitudeMetrics, stat: str, n_platforms: int) -> list[str]:
    geo = {"abs_max": m.geodesic_max, "abs_mean": m.geodesic_mean, "rms": m.geodesic_rms}[stat]
    cells = []
    for j in range(n_platforms):
        cells += [_f(x) for x in getattr(m, stat)[j]] + [_f(geo[j])]
    return cells


# ------------------------------------------------------------------------------ content


def _header(cal: Calibration) -> list[_Block]:
    ds, idn, est = cal.dataset, cal.identifiability, cal.estimate
    date = (cal.model.calibration or {}).get("date") or _dt.datetime.now(_dt.UTC).isoformat(
        timespec="seconds")
    lo, hi = ds.repeatability_range_deg()
    rep = np.asarray(ds.repeats)
    repeats = (f"{int(rep[0])} per group" if rep.size and np.all(rep == rep[0])
               else f"{int(rep.min())}–{int(rep.max())} per group") + f" ({ds.n_rows} rows)"
    repeat_range = ("— (no group has two or more rows)" if not np.isfinite(lo)
                    else f"{lo:.4f}–{hi:.4f} deg (max − min over the rows of a group)")
    rows = [
        ["hipcal version", __version__],
        ["date (UTC)", str(date)],
        ["dataset", f"`{ds.source}`"],
        ["dataset SHA-256", f"`{ds.sha256}`" if ds.sha256 else "— (built from arrays)"],
        ["groups", str(ds.n_groups)],
        ["repeats", repeats],
        ["platforms with attitude data", ", ".join(str(j + 1) for j in range(ds.n_platforms)
                                                   if ds.measured[:, j].any())],
        ["repeatability range", repeat_range],
        ["scalar measurements", f"{idn.n_residuals} (groups × platforms × 3 angles)"],
        ["attitude noise used", f"{_deg(est.noise):.4f} deg per row (σ of one measurement)"],
        ["method", f"`{est.method}` ({est.message}; {est.iterations} Jacobian evaluations, "
                   f"final cost {est.cost:.4g})"],
        ["held-out validation", cal.validation.heldout],
        ["priors", f"{cal.machine.prior_length:g} mm (lengths), "
                   f"{_deg(cal.machine.prior_angle):g} deg (angles)"
                   + (f", {len(cal.machine.prior_overrides)} per-parameter overrides"
                      if cal.machine.prior_overrides else "")],
    ]
    if cal.validation_dataset is not None:
        v = cal.validation_dataset
        rows.insert(5, ["validation dataset", f"`{v.source}` ({v.n_groups} groups"
                        + (f", SHA-256 `{v.sha256}`)" if v.sha256 else ")")])
    return [_Heading(1, "hipcal calibration report"),
            _Table("", ["item", "value"], rows, ["l", "l"])]


def _statement(cal: Calibration, extra_warnings: list[str]) -> list[_Block]:
    idn = cal.identifiability
    n, r = len(idn.names), idn.rank
    names_of = {c: [nm for nm, k in zip(idn.names, idn.classes, strict=True) if k == c]
                for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE)}
    n_id, n_co, n_no = (len(names_of[c]) for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE))
    blocks: list[_Block] = [_Heading(2, "What the data determine", "statement")]
    blocks.append(_Para(
        f"**The data determine {r} independent combinations of the {n} error parameters "
        f"(rank {r} of {n}).** Of the {n} parameters, {n_id} are determined individually "
        f"(identifiable), {n_co} only in combination with others, and {n_no} not at all "
        f"(not observable): the other {n - r} directions of the parameter space have no "
        "effect on the measured attitudes.", lead=True))
    seen: list[str] = []
    for w in (*cal.estimate.warnings, *cal.notes, *extra_warnings):
        if w not in seen:
            seen.append(w)
    # Warnings right after the statement, the severe ones (a badly conditioned `base`
    # estimate, failed computations) first.
    flagged = [(w, w in cal.severe or w in cal.estimate.warnings or w in extra_warnings)
               for w in seen]
    flagged.sort(key=lambda item: not item[1])
    blocks += [_Warning(w, severe=severe) for w, severe in flagged]
    blocks.append(_Para(f"**Not observable ({n_no}):** "
                        f"{compact_names(names_of[NOT_OBSERVABLE], idn.names)}."))
    blocks.append(_Para(f"**Only in combination ({n_co}):** "
                        f"{compact_names(names_of[COMBINED], idn.names)}."))
    blocks.append(_Para(f"**Identifiable individually ({n_id}):** "
                        f"{compact_names(names_of[IDENTIFIABLE], idn.names)}."))
    blocks.append(_Para(
        f"The paper's claim to identify all {PAPER_PARAMETERS} error parameters from "
        f"{PAPER_MEASUREMENTS} scalar measurements (10 pose groups × 2 platforms × 3 angles) "
        f"cannot hold: {PAPER_MEASUREMENTS} equations cannot fix {PAPER_PARAMETERS} unknowns, "
        f"and attitude data determine at most as many combinations as the Jacobian's rank "
        f"({r} here, with {idn.n_residuals} measurements). Parameters outside the determined "
        "combinations are not identified; their values below are prior means or arbitrary "
        "splits, not measurements of the machine."))
    return blocks


def _table_iii(cal: Calibration) -> list[_Block]:
    est, idn = cal.estimate, cal.identifiability
    cls_of = dict(zip(idn.names, idn.classes, strict=True))
    partners = dict(zip(idn.names, idn.combined_with, strict=True))
    rows = []
    for k, name in enumerate(est.names):
        u = _unit(name)
        value = _in_file_units(name, est.errors.values[k])
        std = _in_file_units(name, est.std[k])
        p = partners.get(name, ())
        comb = ", ".join(p[:_COMBINED_SHOWN]) + (f", … (+{len(p) - _COMBINED_SHOWN} more)"
                                                 if len(p) > _COMBINED_SHOWN else "")
        rows.append([name, _f(value), _small(std) if est.estimated[k] else "fixed at 0", u,
                     "base" if name in idn.base else "", cls_of.get(name, "?"), comb])
    return [_Heading(2, "Table III: identified geometric errors", "table3"),
            _Para(f"All {len(est.names)} parameters in SPEC order. Values in mm (lengths) or "
                  "deg (angles), see the unit column; the posterior std is that of the "
                  f"`{est.method}` estimate (Gauss–Newton covariance"
                  + (", prior included: a parameter the data do not determine keeps its "
                     "prior std" if estimator(est.method).prior else "") + ")."),
            _Table("Table III. Identified geometric errors.",
                   ["parameter", "value (mm or deg)", "posterior std (mm or deg)", "unit",
                    "base set", "class", "combined with (largest first)"], rows,
                   ["l", "r", "r", "l", "l", "l", "l"], wide=True)]


def _attitude_table(title: str, groups: np.ndarray, columns: list[tuple[str, np.ndarray]],
                    j: int) -> _Table:
    header = ["group"]
    for label, _ in columns:
        header += [f"{label} {a} (deg)" for a in _AXES]
    rows = []
    for k, g in enumerate(groups):
        row = [str(g)]
        for _, arr in columns:
            row += [_f(x) for x in np.rad2deg(arr[k, j])]
        rows.append(row)
    return _Table(title, header, rows, ["l"] + ["r"] * (len(header) - 1), wide=True)


def _table_iv(cal: Calibration) -> list[_Block]:
    v, ds = cal.validation, cal.dataset
    logo = v.heldout == "leave-one-group-out"
    blocks: list[_Block] = [
        _Heading(2, "Table IV: attitudes of the moving platforms", "table4"),
        _Para("Per group: the nominal (theoretical) attitude, i.e. the nominal model's "
              "forward kinematics at the measured module displacements; the measured "
              "attitude; the identified model's attitude at the same displacements (after "
              "calibration)" + ("; and the held-out prediction, by a model identified "
                                "without that group (leave-one-group-out)." if logo else ".")
              + " Degrees, 4 decimals.")]
    cols = [("nominal", v.predicted_nominal), ("measured", ds.attitudes),
            ("after", v.predicted_in)]
    if logo:
        cols.append(("held-out", v.predicted_out))
    for j in range(ds.n_platforms):
        blocks.append(_attitude_table(f"Table IV ({chr(97 + j)}). Moving platform {j + 1}.",
                                      ds.group, cols, j))
    if not logo and cal.validation_dataset is not None:
        vd = cal.validation_dataset
        blocks.append(_Para(f"Held-out groups ({v.heldout}): nominal and identified model "
                            "at the validation set's measured displacements."))
        for j in range(ds.n_platforms):
            blocks.append(_attitude_table(
                f"Table IV ({chr(97 + ds.n_platforms + j)}). Validation set, moving platform "
                f"{j + 1}.", vd.group,
                [("nominal", v.predicted_out_nominal), ("measured", v.heldout_measured),
                 ("after", v.predicted_out)], j))
    return blocks


def _table_v(cal: Calibration) -> list[_Block]:
    v, P = cal.validation, cal.dataset.n_platforms
    header = ["statistic", "data", "model"]
    for j in range(P):
        header += [f"p{j + 1} δ{a} (deg)" for a in _AXES] + [f"p{j + 1} geodesic (deg)"]
    held = "held-out" + (" (LOGO)" if v.heldout == "leave-one-group-out" else "")
    rows = []
    for stat, label in (("abs_max", "absolute maximum"), ("abs_mean", "absolute mean"),
                        ("rms", "RMS")):
        entries = [("in-sample", "before (nominal)", v.in_before),
                   ("in-sample", f"after ({cal.method})", v.in_after),
                   (held, "before (nominal)", v.out_before),
                   (held, f"after ({cal.method})", v.out_after)]
        entries += [(held, f"after ({m}, comparison)", val.out_after)
                    for m, (_, val) in cal.comparison.items()]
        for data, model, metrics in entries:
            rows.append([label, data, model, *_metric_cells(metrics, stat, P)])
    return [_Heading(2, "Table V: attitude errors before and after calibration", "table5"),
            _Para("Error = model prediction − measurement, per platform and Euler angle; the "
                  "geodesic column is the angle of R_measuredᵀ·R_model (its maximum, mean or "
                  "RMS, matching the row). In-sample: on the calibration groups; held-out: "
                  f"{v.heldout}" + (" (each group predicted by a model identified without "
                                    "it)" if v.heldout == "leave-one-group-out" else "")
                  + ". Degrees."),
            _Table("Table V. Absolute maximum, absolute mean and RMS of the attitude errors.",
                   header, rows, ["l", "l", "l"] + ["r"] * (len(header) - 3), wide=True)]


def _identifiability(cal: Calibration) -> list[_Block]:
    idn = cal.identifiability
    s = idn.singular_values
    smax = float(s[0]) if s.size else math.nan
    rows = [["parameters", str(len(idn.names))],
            ["scalar measurements (Jacobian rows)", str(idn.n_residuals)],
            ["numerical rank", f"{idn.rank} of {len(idn.names)}"],
            ["rank threshold", f"{idn.rtol:g} × s_max = {idn.rtol * smax:.3g}"],
            ["largest / smallest retained singular value",
             f"{smax:.4g} / {float(s[idn.rank - 1]) if idn.rank else math.nan:.4g}"],
            ["condition number (identifiable part)", f"{idn.condition:.4g}"],
            ["base parameter set (QR with column pivoting)",
             f"{len(idn.base)}: " + ", ".join(idn.base)]]
    names_of = {c: [nm for nm, k in zip(idn.names, idn.classes, strict=True) if k == c]
                for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE)}
    cls_rows = [[c, str(len(names_of[c])), compact_names(names_of[c], idn.names)]
                for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE)]
    return [_Heading(2, "Identifiability", "identifiability"),
            _Para("Jacobian of the whitened attitude residuals at the nominal machine, columns "
                  "scaled by each parameter's prior std (SPEC §7.3). Per-parameter classes "
                  "and partners are in Table III."),
            _Table("", ["quantity", "value"], rows, ["l", "l"]),
            _Table("Identifiability classes.", ["class", "parameters (count)", "which"],
                   cls_rows, ["l", "r", "l"]),
            _Figure(FIGURE_FILES["spectrum"],
                    f"Singular values of the prior-scaled Jacobian (log scale), the rank "
                    f"threshold {idn.rtol:g} × s_max (dashed) and the rank {idn.rank} of "
                    f"{len(idn.names)} (dotted).")]


def _prediction(cal: Calibration) -> list[_Block]:
    """Predicted (from the design alone) beside achieved accuracy (issue 4)."""
    pr = cal.prediction
    if pr is None:
        return []
    P = cal.dataset.n_platforms
    header = ["quantity", "platform"] + [f"{a} (deg)" for a in _AXES]
    rows = []
    if pr.heldout is not None:
        for j in range(P):
            rows.append([f"held-out RMS ({pr.heldout.name}), predicted", str(j + 1),
                         *(_f(x) for x in pr.heldout.rms_deg[j])])
            rows.append([f"held-out RMS ({cal.validation.heldout}), achieved", str(j + 1),
                         *(_f(x) for x in cal.validation.out_after.rms[j])])
    for ev in pr.evaluations:
        for j in range(P):
            rows.append([f"model error RMS over {ev.name}, predicted", str(j + 1),
                         *(_f(x) for x in ev.rms_deg[j])])
        rows.append([f"compensated error RMS over {ev.name}, predicted", "1",
                     *(_f(x) for x in ev.compensated_rms_deg)])
    return [_Heading(2, "Predicted accuracy of this design", "prediction"),
            _Para("What this pose set can achieve, predicted from the linearised posterior "
                  "covariance of the map estimate (the design, noise and priors only, not the "
                  "measured attitudes), beside what was achieved. The workspace figures are "
                  "what matters for commands away from the calibration poses; "
                  "`hipcal plan` designs pose sets that do better."),
            _Table("Predicted and achieved attitude accuracy.", header, rows,
                   ["l", "r", "r", "r", "r"])]


def _sensors(cal: Calibration) -> list[_Block]:
    """Attitude sensor model (SPEC §7.7): what was assumed, estimated and what remains."""
    est, P = cal.estimate, cal.dataset.n_platforms
    model = est.sensor_model
    blocks: list[_Block] = [_Heading(2, "Attitude sensors", "sensors"), _Para(model.report_text)]
    if model.has_parameters:
        lay = est.sensor
        rows = [[n, _f(v), _f(sd), u] for n, v, sd, u in zip(
            lay.names, lay.in_file_units(est.sensor_values), lay.in_file_units(est.sensor_std),
            lay.units, strict=True)]
        blocks.append(_Table("Estimated sensor parameters (posterior std).",
                             ["parameter", "value", "posterior std", "unit"], rows,
                             ["l", "r", "r", "l"]))
        idn = cal.identifiability
        if idn.rank_ideal is not None:
            blocks.append(_Para(f"With ideal sensors these data would determine "
                                f"{idn.rank_ideal} combinations of the machine parameters; "
                                f"with this sensor model they determine {idn.rank}."))
    if cal.frame_uncertainty_deg is not None:
        refs = [int((cal.dataset.reference & cal.dataset.measured[:, j]).sum())
                for j in range(P)]
        rows = [[f"platform {j + 1}", *(_f(x) for x in cal.frame_uncertainty_deg[j]),
                 str(refs[j])] for j in range(P)]
        blocks.append(_Table(
            "Uncertainty of the absolute platform frame after calibration (1 sigma at home, "
            "propagated from the posterior covariance).",
            ["platform", "α (deg)", "β (deg)", "γ (deg)", "reference rows"], rows,
            ["l", "r", "r", "r", "r"]))
        if model.frame_warning and not all(refs):
            blocks.append(_Warning(model.frame_warning, severe=True))
    return blocks


def _timings(cal: Calibration) -> list[_Block]:
    rows = [[k, f"{v:.3f}"] for k, v in cal.timings.items()]
    rows.append(["total", f"{sum(cal.timings.values()):.3f}"])
    return [_Heading(2, "Timings", "timings"),
            _Table("", ["stage", "wall time (s)"], rows, ["l", "r"])]


# ------------------------------------------------------------------------------ figures


def _figures(cal: Calibration, out: Path, law: str) -> tuple[list[_Block], list[str]]:
    """Write the four PNGs; return the figure blocks (Figs. 4, 6, 7) and warnings."""
    warnings: list[str] = []
    machine, est, idn, v, ds = (cal.machine, cal.estimate, cal.identifiability,
                                cal.validation, cal.dataset)
    # Fig. 4: the gait law over one cycle, nominal and compensated commands.
    t = sample_times(_LAW_RATE_HZ, 1.0, _LAW_FREQUENCY_HZ)
    att = gait_attitudes(t, law, _LAW_FREQUENCY_HZ)
    nominal = command_modules(machine, None, att, platform=1)
    fig4_text = ""
    try:
        comp = command_modules(machine, est.errors, att, platform=1)
    except InputError as exc:
        comp = None
        warnings.append(f"compensated commands for Fig. 4 could not be computed: {exc}")
    plot_trajectory(out / FIGURE_FILES["fig4"], t, att, nominal.modules,
                    title=f"gait law {law}, one {_LAW_FREQUENCY_HZ:g} Hz cycle at "
                          f"{_LAW_RATE_HZ:g} Hz",
                    compensated_mm=None if comp is None else comp.modules)
    if comp is not None:
        corr = np.abs(comp.modules - nominal.modules).max()
        fig4_text = (f" The largest correction is {corr:.4f} mm.")
        if machine.n_platforms == 2:
            res = comp.residual_deg()[:, 1]
            fig4_text += (f" Commands compensate platform 1 exactly (in the identified model); "
                          f"platform 2, on the same modules, is then predicted to miss the "
                          f"gait by up to {np.nanmax(np.abs(res)):.4f} deg (largest Euler-angle "
                          "error).")
    # Joint usage of the compensated gait (issue 5): every limit along the cycle.
    from hipcal.drawing import plot_joint_usage
    from hipcal.limits import check_trajectory

    commands = comp.modules if comp is not None else nominal.modules
    try:
        check = check_trajectory(machine, est.errors, t, att, modules=commands,
                                 period_s=1.0 / _LAW_FREQUENCY_HZ)
    except InputError as exc:
        # A model so far off that its joint usage cannot even be evaluated: say so and
        # show the nominal machine's usage instead.
        warnings.append(f"the joint usage of the compensated {law} commands could not be "
                        f"evaluated with the identified model: {exc}")
        check = check_trajectory(machine, None, t, att, modules=nominal.modules,
                                 period_s=1.0 / _LAW_FREQUENCY_HZ)
        comp = None
    plot_joint_usage(out / FIGURE_FILES["joints"], check, machine=machine,
                     title=f"joint usage, {law}, " + ("commands compensated with the identified "
                                                      "model" if comp is not None else
                                                      "nominal machine and commands"))
    worst = "; ".join(f"{mg.name} {_f(mg.minimum, 3)}..{_f(mg.maximum, 3)} {mg.unit}"
                      for mg in check.margins)
    if check.violations:
        first = check.violations[0]
        warnings.append(f"the compensated {law} commands exceed a limit: {first.limit} of "
                        f"{first.leg} at t = {first.t_s:.3f} s ({len(check.violations)} "
                        "violations); run `hipcal check` before sending them to the machine")
    joints_text = (" Ranges along the cycle: " + worst + "." if worst else "") + (
        " Every limit holds." if not check.violations else " Some limits are EXCEEDED.")
    # Fig. 6
    plot_errors(out / FIGURE_FILES["fig6"], est.names, est.errors.values,
                np.where(est.estimated, est.std, 0.0),
                [dict(zip(idn.names, idn.classes, strict=True)).get(n, "?") for n in est.names])
    # Fig. 7
    before = v.predicted_nominal - ds.attitudes
    after = v.predicted_in - ds.attitudes
    held = v.predicted_out - v.heldout_measured
    logo = v.heldout == "leave-one-group-out"
    held_groups = ds.group if logo or cal.validation_dataset is None else \
        cal.validation_dataset.group

    plot_attitude_errors(out / FIGURE_FILES["fig7"], ds.group, wrap_angle(before),
                         wrap_angle(after), wrap_angle(held), held_groups,
                         heldout_label="held-out (LOGO)" if logo else "held-out")
    # spectrum
    plot_spectrum(out / FIGURE_FILES["spectrum"], idn.singular_values, idn.rank, idn.rtol)
    blocks: list[_Block] = [
        _Heading(2, "Figures", "figures"),
        _Figure(FIGURE_FILES["fig4"],
                f"Fig. 4. (a) Attitudes of the gait law `{law}` over one cycle; (b) module "
                "displacements: nominal commands (solid) and commands compensated with the "
                "identified model for platform 1 (dashed); (c) the correction, compensated − "
                "nominal." + fig4_text),
        _Figure(FIGURE_FILES["fig6"],
                "Fig. 6. Identified errors with posterior-std error bars, (a) lengths in mm, "
                "(b) angles in deg, in SPEC order; colour = identifiability class."),
        _Figure(FIGURE_FILES["fig7"],
                "Fig. 7. Attitude errors (model − measurement) per group: before calibration "
                "(nominal model), after calibration in-sample (solid) and held-out "
                f"({v.heldout}, dashed), and after on the before-scale."),
        _Figure(FIGURE_FILES["joints"],
                f"Joint usage along the compensated `{law}` gait (identified model): S-joint "
                "rotation against its socket axis, U-joint deflection and angles, module "
                "stroke, velocity and acceleration at 1 Hz, and 1/cond(dL/dθ); limits as "
                "lines (definitions in the README)." + joints_text),
    ]
    return blocks, warnings


# ------------------------------------------------------------------------------ rendering


def _md_inline(text: str) -> str:
    return text


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _render_md(blocks: list[_Block]) -> str:
    out: list[str] = []
    for b in blocks:
        if isinstance(b, _Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, _Para):
            out.append(_md_inline(b.text))
        elif isinstance(b, _Warning):
            out.append(("> **WARNING:** " if b.severe else "> **Note:** ") + b.text)
        elif isinstance(b, _Table):
            lines = []
            if b.caption:
                lines.append(f"**{b.caption}**")
                lines.append("")
            align = b.align or ["l"] * len(b.header)
            lines.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            lines.append("|" + "|".join("---:" if a == "r" else ":---" for a in align) + "|")
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
            out.append("\n".join(lines))
        elif isinstance(b, _Figure):
            out.append(f"![{b.file}]({b.file})\n\n*{b.caption}*")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _html_inline(text: str) -> str:
    """Escape, then the two inline markups the blocks use: **bold** and `code`."""
    s = html.escape(text, quote=False)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)


_CSS = """
body { font-family: -apple-system, "Segoe UI", "DejaVu Sans", Helvetica, Arial, sans-serif;
       color: #1d2330; background: #fff; margin: 0; line-height: 1.45; font-size: 15px; }
main { max-width: 1160px; margin: 0 auto; padding: 24px 28px 60px; }
h1 { font-size: 26px; margin: 0 0 14px; border-bottom: 3px solid #2b5797; padding-bottom: 6px; }
h2 { font-size: 20px; margin: 34px 0 10px; color: #2b5797;
     border-bottom: 1px solid #c8d3e6; padding-bottom: 3px; }
p { margin: 8px 0; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 13px;
       background: #f1f3f7; padding: 0 3px; border-radius: 3px; word-break: break-all; }
nav { font-size: 13px; margin: 0 0 12px; color: #555; }
nav a { color: #2b5797; text-decoration: none; margin-right: 12px; }
.warning { border-left: 6px solid #e0a100; background: #fff6db; padding: 9px 14px;
           margin: 10px 0; border-radius: 4px; }
.warning.severe { border-left-color: #c62828; background: #fde7e7; font-weight: 600; }
.warning .tag { font-weight: 700; margin-right: 6px; }
.statement { font-size: 16px; }
.scroll { overflow-x: auto; margin: 8px 0 14px; }
table { border-collapse: collapse; font-size: 13px; }
caption { caption-side: top; text-align: left; font-weight: 600; padding: 4px 0; }
th, td { border: 1px solid #d4d9e2; padding: 3px 7px; vertical-align: top; }
th { background: #e9eef7; text-align: left; font-weight: 600; }
tbody tr:nth-child(even) { background: #f7f9fc; }
td.r { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap;
       font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 12px; }
table.wide { font-size: 12px; }
table.wide td.l { white-space: nowrap; }
figure { margin: 18px 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #e1e5ec; }
figcaption { font-size: 13px; color: #444; margin-top: 4px; }
"""


def _render_html(blocks: list[_Block], images: dict[str, bytes], title: str) -> str:
    body: list[str] = []
    toc = [(b.anchor, b.text) for b in blocks if isinstance(b, _Heading) and b.anchor]
    for b in blocks:
        if isinstance(b, _Heading):
            anchor = f' id="{b.anchor}"' if b.anchor else ""
            body.append(f"<h{b.level}{anchor}>{_html_inline(b.text)}</h{b.level}>")
            if b.level == 1 and toc:
                body.append("<nav>" + "".join(f'<a href="#{a}">{html.escape(t)}</a>'
                                              for a, t in toc) + "</nav>")
        elif isinstance(b, _Para):
            cls = ' class="statement"' if b.lead else ""
            body.append(f"<p{cls}>{_html_inline(b.text)}</p>")
        elif isinstance(b, _Warning):
            tag = "Warning" if b.severe else "Note"
            body.append(f'<div class="warning{" severe" if b.severe else ""}" role="alert">'
                        f'<span class="tag">{tag}:</span>{_html_inline(b.text)}</div>')
        elif isinstance(b, _Table):
            align = b.align or ["l"] * len(b.header)
            cap = f"<caption>{_html_inline(b.caption)}</caption>" if b.caption else ""
            head = "".join(f"<th>{_html_inline(h)}</th>" for h in b.header)
            rows = "\n".join("<tr>" + "".join(
                f'<td class="{a}">{_html_inline(c)}</td>' for a, c in zip(align, row,
                                                                           strict=True))
                + "</tr>" for row in b.rows)
            wide = ' class="wide"' if b.wide else ""
            body.append(f'<div class="scroll"><table{wide}>{cap}<thead><tr>{head}</tr>'
                        f"</thead>\n<tbody>\n{rows}\n</tbody></table></div>")
        elif isinstance(b, _Figure):
            data = base64.b64encode(images[b.file]).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(b.file)}" '
                        f'src="data:image/png;base64,{data}">'
                        f"<figcaption>{_html_inline(b.caption)}</figcaption></figure>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            "<main>\n" + "\n".join(body) + "\n</main>\n</body>\n</html>\n")


# ------------------------------------------------------------------------------ entry


def write_report(cal: Calibration, out_dir: str | Path, *,
                 trajectory_law: str = "iso14242-paper") -> list[Path]:
    """Write the calibration report into an existing folder (SPEC §9).

    Writes ``report.md``, a self-contained ``report.html`` (inline CSS, figures
    as base64 ``data:`` URIs, no external resources, no JavaScript) and the PNG
    figures ``fig4_trajectory.png`` (gait law, nominal and compensated module
    commands), ``fig6_errors.png`` (identified errors with posterior-std bars),
    ``fig7_attitude_errors.png`` (attitude errors per group before/after,
    in-sample and held-out) and ``spectrum.png`` (singular values). Files are
    written one by one, each atomically; making the whole folder appear at once
    is the caller's business (the CLI writes into a temporary folder and renames).

    Parameters
    ----------
    cal : Calibration
        The result of :func:`hipcal.calibrate.calibrate`.
    out_dir : str or Path
        Existing output folder.
    trajectory_law : str
        Gait law of Fig. 4 (one of :data:`hipcal.motion.GAIT_LAWS`).

    Returns
    -------
    list of Path
        The files written: report.md, report.html, then the figures.

    Raises
    ------
    InputError
        The folder does not exist, or an unknown gait law.
    """
    from hipcal.csvio import atomic_write_text

    out = Path(out_dir)
    if not out.is_dir():
        raise InputError("output folder does not exist", file=str(out))
    gait_attitudes(np.zeros(1), trajectory_law)          # unknown law -> InputError, early
    fig_blocks, fig_warnings = _figures(cal, out, trajectory_law)
    blocks: list[_Block] = []
    blocks += _header(cal)
    blocks += _statement(cal, fig_warnings)
    blocks += _table_iii(cal)
    blocks += _table_iv(cal)
    blocks += _table_v(cal)
    blocks += _prediction(cal)
    blocks += _sensors(cal)
    blocks += _identifiability(cal)
    blocks += fig_blocks
    blocks += _timings(cal)
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, _render_md(blocks))
    images = {f: (out / f).read_bytes() for f in FIGURE_FILES.values()}
    atomic_write_text(html_path, _render_html(
        blocks, images, f"hipcal calibration report: {cal.dataset.source}"))
    return [md_path, html_path, *(out / f for f in FIGURE_FILES.values())]
