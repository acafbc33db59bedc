"""The report's sections in words: header, statement, identifiability, prediction, sensors.

Each function takes a :class:`hipcal.calibrate.Calibration` and returns its
blocks (:mod:`hipcal.report.blocks`); :func:`figures` also returns the figures
to render (:class:`hipcal.report.workers.FigureJob`, drawn by
:mod:`hipcal.report.figures`). Everything shown is read from the
calibration result: nothing here evaluates the model.
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import TYPE_CHECKING

import numpy as np

from hipcal import __version__
from hipcal.identify import COMBINED, IDENTIFIABLE, NOT_OBSERVABLE
from hipcal.report.blocks import (
    Alert,
    Block,
    Figure,
    Heading,
    Para,
    Table,
    deg,
    fixed,
    in_file_units,
    small,
    unit_of,
)
from hipcal.report.compact import compact_names
from hipcal.report.tables import AXES
from hipcal.report.workers import FigureJob

if TYPE_CHECKING:
    from hipcal.calibrate import Calibration, FigureData, GaitCheck

__all__ = ["header", "statement", "identifiability", "prediction", "sensors", "timings",
           "priors", "paper_comparison", "figures", "FIGURE_FILES", "PAPER_PARAMETERS",
           "PAPER_MEASUREMENTS"]

#: Figure files of the report, in the order they appear.
FIGURE_FILES = {"fig4": "fig4_trajectory.png", "fig6": "fig6_errors.png",
                "fig7": "fig7_attitude_errors.png", "spectrum": "spectrum.png",
                "joints": "joint_usage.png"}

#: The paper identifies this many parameters ...
PAPER_PARAMETERS = 123
#: ... from this many scalar measurements (10 groups x 2 platforms x 3 angles).
PAPER_MEASUREMENTS = 60


def header(cal: Calibration) -> list[Block]:
    """Title and the table of provenance: version, date, data, method, priors."""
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
        ["attitude noise used", f"{deg(est.noise):.4f} deg per row (σ of one measurement)"],
        ["method", f"`{est.method}` ({est.message}; {est.iterations} Jacobian evaluations, "
                   f"final cost {est.cost:.4g})"],
        ["held-out validation", cal.validation.heldout],
        ["priors", f"{cal.machine.prior_length:g} mm (lengths), "
                   f"{deg(cal.machine.prior_angle):g} deg (angles)"
                   + (f", {len(cal.machine.prior_overrides)} per-parameter overrides"
                      if cal.machine.prior_overrides else "")],
    ]
    if cal.validation_dataset is not None:
        v = cal.validation_dataset
        rows.insert(5, ["validation dataset", f"`{v.source}` ({v.n_groups} groups"
                        + (f", SHA-256 `{v.sha256}`)" if v.sha256 else ")")])
    return [Heading(1, "hipcal calibration report"),
            Table("", ["item", "value"], rows, ["l", "l"])]


def statement(cal: Calibration, extra_warnings: list[str]) -> list[Block]:
    """What the data determine (rank and classes), then every note and warning.

    ``extra_warnings`` (from the figures) count as severe.
    """
    idn = cal.identifiability
    n, r = len(idn.names), idn.rank
    names_of = {c: [nm for nm, k in zip(idn.names, idn.classes, strict=True) if k == c]
                for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE)}
    n_id, n_co, n_no = (len(names_of[c]) for c in (IDENTIFIABLE, COMBINED, NOT_OBSERVABLE))
    blocks: list[Block] = [Heading(2, "What the data determine", "statement")]
    blocks.append(Para(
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
    blocks += [Alert(w, severe=severe) for w, severe in flagged]
    blocks.append(Para(f"**Not observable ({n_no}):** "
                       f"{compact_names(names_of[NOT_OBSERVABLE], idn.names)}."))
    blocks.append(Para(f"**Only in combination ({n_co}):** "
                       f"{compact_names(names_of[COMBINED], idn.names)}."))
    blocks.append(Para(f"**Identifiable individually ({n_id}):** "
                       f"{compact_names(names_of[IDENTIFIABLE], idn.names)}."))
    blocks.append(Para(
        f"The paper's claim to identify all {PAPER_PARAMETERS} error parameters from "
        f"{PAPER_MEASUREMENTS} scalar measurements (10 pose groups × 2 platforms × 3 angles) "
        f"cannot hold: {PAPER_MEASUREMENTS} equations cannot fix {PAPER_PARAMETERS} unknowns, "
        f"and attitude data determine at most as many combinations as the Jacobian's rank "
        f"({r} here, with {idn.n_residuals} measurements). Parameters outside the determined "
        "combinations are not identified; their values below are prior means or arbitrary "
        "splits, not measurements of the machine."))
    return blocks


def identifiability(cal: Calibration) -> list[Block]:
    """Rank, threshold, conditioning, base set and classes; the spectrum figure."""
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
    return [Heading(2, "Identifiability", "identifiability"),
            Para("Jacobian of the whitened attitude residuals at the nominal machine, columns "
                 "scaled by each parameter's prior std. Per-parameter classes "
                 "and partners are in Table III."),
            Table("", ["quantity", "value"], rows, ["l", "l"]),
            Table("Identifiability classes.", ["class", "parameters (count)", "which"],
                  cls_rows, ["l", "r", "l"]),
            Figure(FIGURE_FILES["spectrum"],
                   f"Singular values of the prior-scaled Jacobian (log scale), the rank "
                   f"threshold {idn.rtol:g} × s_max (dashed) and the rank {idn.rank} of "
                   f"{len(idn.names)} (dotted).")]


def priors(cal: Calibration) -> list[Block]:
    """The prior scales fitted to the data (``--priors fit``); nothing otherwise."""
    pf = cal.prior_fit
    if pf is None:
        return []
    s = pf.scales
    rows = [["length (mm)", small(pf.nominal_length_mm), small(pf.length_mm),
             small(pf.std_of(0)), fixed(float(s.scale[0]), 2)],
            ["angle (deg)", small(pf.nominal_angle_deg), small(pf.angle_deg),
             small(pf.std_of(1)), fixed(float(s.scale[1]), 2)]]
    bound = [n for n, b in zip(s.classes, s.at_bound, strict=True) if b]
    text = (f"The prior std of the error parameters was fitted to the data (`--priors fit`): "
            "type-II maximum likelihood, the evidence of the data linearised at the map "
            "estimate with the machine's priors, one scale for the lengths and one for the "
            "angles, sensor parameters profiled out. The log evidence rises by "
            f"{pf.evidence_gain:.1f} over the machine's priors (above ~3: the data clearly "
            "prefer the fitted scales). Everything in this report (estimate, error bars, "
            "prediction) uses the fitted priors; `model.json` carries them.")
    if bound:
        text += f" At the edge of the search range: {', '.join(bound)}."
    return [Heading(2, "Priors fitted to the data", "priors"), Para(text),
            Table("Prior std: the machine's and fitted (± its std).",
                  ["class", "machine", "fitted", "± std", "scale"], rows,
                  ["l", "r", "r", "r", "r"])]


def paper_comparison(cal: Calibration) -> list[Block]:
    """The paper's Tables III and V beside hipcal's numbers, on the paper's own data."""
    pc = cal.paper
    if pc is None:
        return []
    est, v, idn = cal.estimate, cal.validation, cal.identifiability
    index = {n: k for k, n in enumerate(est.names)}
    rows3 = []
    for name, value in pc.table_iii.items():
        k = index.get(name)
        mine = in_file_units(name, est.errors.values[k]) if k is not None else math.nan
        sd = in_file_units(name, est.std[k]) if k is not None else math.nan
        rows3.append([name, unit_of(name), fixed(value), fixed(mine), small(sd)])
    header5 = ["platform", "statistic", "axis", "paper before", "paper after (in-sample)",
               "hipcal before", f"hipcal after ({cal.method}, in-sample)",
               f"hipcal after ({cal.method}, held-out)"]
    rows5 = []
    stats = (("abs_max", "absolute maximum"), ("abs_mean", "absolute mean"))
    for j in range(cal.dataset.n_platforms):
        paper = pc.table_v.get(f"platform_{j + 1}", {})
        for stat, label in stats:
            for a, axis in enumerate(("alpha", "beta", "gamma")):
                pv = paper.get(stat, {})
                rows5.append([str(j + 1), label, AXES[a],
                              fixed(pv.get("before", {}).get(axis)),
                              fixed(pv.get("after", {}).get(axis)),
                              fixed(float(getattr(v.in_before, stat)[j, a])),
                              fixed(float(getattr(v.in_after, stat)[j, a])),
                              fixed(float(getattr(v.out_after, stat)[j, a]))])
    why = (
        "The numbers differ for reasons of data and of counting, not only of method. "
        f"(1) The paper's \"after\" is in-sample over its {pc.groups_measured} measured groups: "
        "the model predicting the very data it was fitted to. With more parameters than "
        "measurements an in-sample fit can be made as small as wished; only the held-out "
        f"column (each group predicted by a model identified without it, {v.heldout}) says "
        "how well a compensated command will do. "
        f"(2) Table IV prints only {pc.groups_printed} of the {pc.groups_measured} groups, so "
        f"hipcal has {idn.n_residuals} scalar measurements where the paper had "
        f"{PAPER_MEASUREMENTS}; the \"before\" columns differ for that reason too. "
        f"(3) Attitude data determine {idn.rank} independent combinations of the "
        f"{len(idn.names)} parameters here (rank {idn.rank}); the others stay at the prior "
        "mean, so Table III's values cannot be reproduced one by one. "
        "(4) The paper counts 36 equations per attitude; a measured attitude is 3 "
        "independent numbers per platform, so one group gives 6 measurements, not 36. "
        "Table III's values are the paper's error model: the paper pairs the S joints with "
        "the modules differently from hipcal, so a value need not match hipcal's "
        "parameter of the same name one to one (`examples/paper_tables.json` says how the "
        "rows were mapped).")
    return [Heading(2, "The paper side by side", "paper"),
            Para("This dataset is the paper's Table IV. Below, the paper's published results "
                 "(Tables III and V, as printed) beside hipcal's on the same data."),
            Table("Table III (the rows in the paper's text) beside hipcal's estimate "
                  "(posterior std).", ["parameter", "unit", "paper", "hipcal", "± std"], rows3,
                  ["l", "l", "r", "r", "r"]),
            Table("Table V beside hipcal's attitude errors (deg).", header5, rows5,
                  ["l", "l", "l"] + ["r"] * 5, wide=True),
            Para(why)]


def prediction(cal: Calibration) -> list[Block]:
    """Predicted (from the design alone) beside achieved accuracy (issue 4)."""
    pr = cal.prediction
    if pr is None:
        return []
    P = cal.dataset.n_platforms
    header = ["quantity", "platform"] + [f"{a} (deg)" for a in AXES]
    rows = []
    if pr.heldout is not None:
        for j in range(P):
            rows.append([f"held-out RMS ({pr.heldout.name}), predicted", str(j + 1),
                         *(fixed(x) for x in pr.heldout.rms_deg[j])])
            rows.append([f"held-out RMS ({cal.validation.heldout}), achieved", str(j + 1),
                         *(fixed(x) for x in cal.validation.out_after.rms[j])])
    for ev in pr.evaluations:
        for j in range(P):
            rows.append([f"model error RMS over {ev.name}, predicted", str(j + 1),
                         *(fixed(x) for x in ev.rms_deg[j])])
        rows.append([f"compensated error RMS over {ev.name}, predicted", "1",
                     *(fixed(x) for x in ev.compensated_rms_deg)])
    return [Heading(2, "Predicted accuracy of this design", "prediction"),
            Para("What this pose set can achieve, predicted from the linearised posterior "
                 "covariance of the map estimate (the design, noise and priors only, not the "
                 "measured attitudes), beside what was achieved. The workspace figures are "
                 "what matters for commands away from the calibration poses; "
                 "`hipcal plan` designs pose sets that do better."),
            Table("Predicted and achieved attitude accuracy.", header, rows,
                  ["l", "r", "r", "r", "r"])]


def sensors(cal: Calibration) -> list[Block]:
    """Attitude sensor model (SPEC §7.7): what was assumed, estimated and what remains."""
    est, P = cal.estimate, cal.dataset.n_platforms
    model = est.sensor_model
    blocks: list[Block] = [Heading(2, "Attitude sensors", "sensors"), Para(model.report_text)]
    if model.has_parameters:
        lay = est.sensor
        rows = [[n, fixed(v), fixed(sd), u] for n, v, sd, u in zip(
            lay.names, lay.in_file_units(est.sensor_values), lay.in_file_units(est.sensor_std),
            lay.units, strict=True)]
        blocks.append(Table("Estimated sensor parameters (posterior std).",
                            ["parameter", "value", "posterior std", "unit"], rows,
                            ["l", "r", "r", "l"]))
        idn = cal.identifiability
        if idn.rank_ideal is not None:
            blocks.append(Para(f"With ideal sensors these data would determine "
                               f"{idn.rank_ideal} combinations of the machine parameters; "
                               f"with this sensor model they determine {idn.rank}."))
    if cal.frame_uncertainty_deg is not None:
        refs = [int((cal.dataset.reference & cal.dataset.measured[:, j]).sum())
                for j in range(P)]
        rows = [[f"platform {j + 1}", *(fixed(x) for x in cal.frame_uncertainty_deg[j]),
                 str(refs[j])] for j in range(P)]
        blocks.append(Table(
            "Uncertainty of the absolute platform frame after calibration (1 sigma at home, "
            "propagated from the posterior covariance).",
            ["platform", "α (deg)", "β (deg)", "γ (deg)", "reference rows"], rows,
            ["l", "r", "r", "r", "r"]))
        if model.frame_warning and not all(refs):
            blocks.append(Alert(model.frame_warning, severe=True))
    return blocks


def timings(cal: Calibration) -> list[Block]:
    """Wall time of each calibration stage."""
    rows = [[k, f"{v:.3f}"] for k, v in cal.timings.items()]
    rows.append(["total", f"{sum(cal.timings.values()):.3f}"])
    return [Heading(2, "Timings", "timings"),
            Table("", ["stage", "wall time (s)"], rows, ["l", "r"])]


def figures(cal: Calibration | FigureData
            ) -> tuple[list[Block], list[str], list[FigureJob]]:
    """The figures' blocks (Figs. 4, 6, 7, joint usage), the warnings they raise (for
    the statement) and the figures to render, one job per file; the spectrum's block
    is in :func:`identifiability`. ``cal`` may also be the :class:`FigureData` that
    ``calibrate(on_figures=...)`` hands over before the calibration ends: the same jobs.

    Fig. 4 and the joint usage show :attr:`Calibration.gait`; what it could not
    compute is stated as a warning and its figure left out. A job's ``cost`` is its
    relative rendering time (matplotlib calls in millions, measured on the example
    data), to share the jobs between workers.
    """
    warnings: list[str] = []
    est, idn, v, gait = cal.estimate, cal.identifiability, cal.validation, cal.gait
    blocks: list[Block] = [Heading(2, "Figures", "figures")]
    jobs: list[FigureJob] = []
    joints: list[Block] = []
    if gait is None or gait.nominal is None:
        reason = ("this calibration carries no gait check" if gait is None else
                  f"the nominal {gait.law} commands could not be computed: "
                  f"{gait.nominal_failure}")
        warnings.append(f"{reason}; Fig. 4 and the joint usage are not shown")
    else:
        blocks.append(_gait_figure(gait, jobs, warnings))
        joints = _joint_usage_figure(gait, jobs, warnings)
    # Fig. 6
    jobs.append(FigureJob(FIGURE_FILES["fig6"], "errors", (
        est.names, est.errors.values, np.where(est.estimated, est.std, 0.0),
        [dict(zip(idn.names, idn.classes, strict=True)).get(n, "?") for n in est.names]),
        cost=0.38))
    blocks.append(Figure(FIGURE_FILES["fig6"],
                         "Fig. 6. Identified errors with posterior-std error bars, (a) lengths "
                         "in mm, (b) angles in deg, in SPEC order; colour = identifiability "
                         "class."))
    # Fig. 7
    err = cal.attitude_errors
    if err is None:
        warnings.append("this calibration carries no attitude errors; Fig. 7 is not shown")
    else:
        jobs.append(FigureJob(FIGURE_FILES["fig7"], "attitude_errors", (
            err.groups, err.before, err.after, err.heldout, err.heldout_groups),
            {"heldout_label": "held-out (LOGO)" if v.heldout == "leave-one-group-out"
             else "held-out"}, cost=0.37 * err.before.shape[1]))
        blocks.append(Figure(FIGURE_FILES["fig7"],
                             "Fig. 7. Attitude errors (model − measurement) per group: before "
                             "calibration (nominal model), after calibration in-sample (solid) "
                             f"and held-out ({v.heldout}, dashed), and after on the "
                             "before-scale."))
    # spectrum (shown in the identifiability section)
    jobs.append(FigureJob(FIGURE_FILES["spectrum"], "spectrum",
                          (idn.singular_values, idn.rank, idn.rtol), cost=0.23))
    return blocks + joints, warnings, jobs


def _gait_figure(gait: GaitCheck, jobs: list[FigureJob], warnings: list[str]) -> Figure:
    """Fig. 4: the gait law over one cycle, nominal and compensated commands."""
    law = gait.law
    if gait.compensation_failure is not None:
        warnings.append(f"compensated commands for Fig. 4 could not be computed: "
                        f"{gait.compensation_failure}")
    jobs.append(FigureJob(FIGURE_FILES["fig4"], "trajectory", (
        gait.t_s, gait.attitudes, gait.nominal,
        f"gait law {law}, one {gait.frequency_hz:g} Hz cycle at {gait.rate_hz:g} Hz"),
        {"compensated_mm": gait.compensated}, cost=0.41))
    text = ""
    if gait.max_correction_mm is not None:
        text = f" The largest correction is {gait.max_correction_mm:.4f} mm."
        if gait.platform2_miss_deg is not None:
            text += (" Commands compensate platform 1 exactly (in the identified model); "
                     "platform 2, on the same modules, is then predicted to miss the gait by "
                     f"up to {gait.platform2_miss_deg:.4f} deg (largest Euler-angle error).")
    return Figure(FIGURE_FILES["fig4"],
                  f"Fig. 4. (a) Attitudes of the gait law `{law}` over one cycle; (b) module "
                  "displacements: nominal commands (solid) and commands compensated with the "
                  "identified model for platform 1 (dashed); (c) the correction, compensated "
                  "− nominal." + text)


def _joint_usage_figure(gait: GaitCheck, jobs: list[FigureJob],
                        warnings: list[str]) -> list[Block]:
    """Joint usage of the checked gait commands (issue 5): every limit along the cycle."""
    law, check = gait.law, gait.check
    if check is None:
        warnings.append(f"the joint usage of the {gait.checked} {law} commands could not be "
                        f"evaluated with the identified model: {gait.check_failure}; the "
                        "joint-usage figure is not shown")
        return []
    compensated = gait.checked == "compensated"
    jobs.append(FigureJob(FIGURE_FILES["joints"], "joint_usage", (check,), {
        "title": f"joint usage, {law}, " + (
            "commands compensated with the identified model" if compensated else
            "nominal commands on the identified model (compensation failed)")}, cost=0.57))
    worst = "; ".join(f"{mg.name} {fixed(mg.minimum, 3)}..{fixed(mg.maximum, 3)} {mg.unit}"
                      for mg in check.margins)
    if check.violations:
        first = check.violations[0]
        warnings.append(f"the {gait.checked} {law} commands exceed a limit: {first.limit} of "
                        f"{first.leg} at t = {first.t_s:.3f} s ({len(check.violations)} "
                        "violations); run `hipcal check` before sending them to the machine")
    what = (f"the compensated `{law}` gait (identified model)" if compensated else
            f"the nominal `{law}` commands (identified model; the compensated commands could "
            "not be computed)")
    text = (" Ranges along the cycle: " + worst + "." if worst else "") + (
        " Every limit holds." if not check.violations else " Some limits are EXCEEDED.")
    return [Figure(FIGURE_FILES["joints"],
                   f"Joint usage along {what}: S-joint rotation against its socket axis, "
                   "U-joint deflection and angles, module stroke, velocity and acceleration "
                   f"at {gait.frequency_hz:g} Hz, and 1/cond(dL/dθ); limits as lines "
                   "(definitions in the README)." + text)]
