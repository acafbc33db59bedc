"""What to do with the result: the verdict, the accuracy to expect, the two-station
trade-off (the report's first sections) and ``summary.json`` (issue 11, 14).

Formatting only: every number comes from the :class:`hipcal.calibrate.Calibration`
(:attr:`~hipcal.calibrate.Calibration.verdict`, ``validation``, ``prediction``,
``two_station``, ``shim_advice``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hipcal import __version__
from hipcal.csvio import atomic_write_text
from hipcal.jsonio import dumps_strict
from hipcal.report.blocks import Alert, Block, Heading, Para, Table, fixed, in_file_units
from hipcal.report.tables import AXES

if TYPE_CHECKING:
    from hipcal.calibrate import Calibration

__all__ = ["verdict_section", "accuracy_table", "accuracy_section", "summary_dict", "write_summary",
           "SUMMARY_FORMAT", "SUMMARY_VERSION", "ALERT_LEVEL"]

#: ``summary.json``'s "format" and "version".
SUMMARY_FORMAT = "hipcal-summary"
SUMMARY_VERSION = 1
#: Alert level of each reason level.
ALERT_LEVEL = {"do-not-use": "severe", "check": "caution", "info": "info"}
_CASE_TEXT = {"nominal": "nominal commands (no compensation)",
              "1": "compensated for platform 1 (--platform 1)",
              "2": "compensated for platform 2 (--platform 2)",
              "both": "shared compromise (--platform both)"}


def verdict_section(cal: Calibration) -> list[Block]:
    """The verdict line, the accuracy to expect (held-out beside predicted), then the
    reasons, one alert each, by severity: all on the report's first screen."""
    v = cal.verdict
    if v is None:
        return accuracy_table(cal)
    blocks: list[Block] = [Heading(2, "Verdict and the accuracy to expect", "verdict"),
                           Para(f"**{v.headline()}**", lead=True, anchor="verdict-line")]
    blocks += accuracy_table(cal)
    for r in v.reasons:
        blocks.append(Alert(f"**{r.level}** ({r.code}): {r.line()}",
                            severe=r.level == "do-not-use", level=ALERT_LEVEL[r.level]))
    blocks.append(Para(f"The verdict is `ok`, `check` or `do-not-use` from stated tests "
                       f"(in-sample χ², held-out against predicted accuracy, estimates against "
                       f"their priors, residual structure, the design against the target of "
                       f"{v.target_deg:g} deg, the sensor model); each reason says what to "
                       "do. `summary.json` holds the same in machine-readable form."))
    return blocks


def _triple(x: np.ndarray | None) -> list[str]:
    return ["—"] * 3 if x is None else [fixed(float(a)) for a in x]


def accuracy_table(cal: Calibration) -> list[Block]:
    """Held-out accuracy beside the prediction per platform, and the workspace prediction."""
    val, pr, P = cal.validation, cal.prediction, cal.dataset.n_platforms
    header = ["platform", "quantity"] + [f"{a} (deg)" for a in AXES]
    rows = []
    held = getattr(pr, "heldout", None)
    for j in range(P):
        rows.append([str(j + 1), f"held-out RMS achieved ({val.heldout}, "
                     f"{int(val.out_after.n[j])} groups)", *_triple(val.out_after.rms[j])])
        rows.append([str(j + 1), "held-out RMS predicted from the design",
                     *_triple(None if held is None else held.rms_deg[j])])
    if pr is not None and pr.evaluations:
        ws = pr.evaluations[0]
        rows.append(["1", f"compensated RMS predicted over the {ws.name}",
                     *_triple(ws.compensated_rms_deg)])
    return [Table("Held-out accuracy beside the accuracy predicted for it (RMS).",
                  header, rows, ["r", "l", "r", "r", "r"], anchor="accuracy")]


def accuracy_section(cal: Calibration) -> list[Block]:
    """The two-station trade-off and the shim advice."""
    blocks: list[Block] = []
    ts = cal.two_station
    if ts is not None:
        head = ["commands"] + [f"p{j + 1} max {a} (deg)" for j in range(2) for a in AXES]
        trows = [[_CASE_TEXT[c], *[fixed(float(x)) for x in ts.max_deg[c].ravel()]]
                 for c in ("nominal", "1", "2", "both") if c in ts.max_deg]
        trows += [[_CASE_TEXT[c], f"not computed: {why}", *[""] * 5]
                  for c, why in ts.failures.items()]
        blocks.append(Heading(2, "Two stations from one set of commands", "two-stations"))
        blocks.append(Table(f"Two stations from one set of commands: the largest error of "
                            f"each platform along one {ts.law} gait cycle ({ts.rate_hz:g} Hz), "
                            "in the identified model.", head, trows, ["l"] + ["r"] * 6))
    adv = cal.shim_advice
    if adv is not None and adv.recommended and adv.shim_mm is not None:
        blocks.append(Alert(
            f"the shared compromise misses by up to {np.nanmax(adv.before_max_deg):.3g} deg, "
            f"more than the target of {cal.target_deg:g} deg: platform-2 slider shims of "
            + " / ".join(f"{u:+.3f}" for u in adv.shim_mm)
            + f" mm (modules 1 / 2 / 3) would bring it to {np.nanmax(adv.after_max_deg):.3g} "
            f"deg max (RMS {np.nanmax(adv.before_rms_deg):.3g} → "
            f"{np.nanmax(adv.after_rms_deg):.3g} deg); `{adv.action}`", level="caution"))
    elif adv is not None and adv.recommended:
        blocks.append(Alert(f"slider shims: {adv.message}", level="caution"))
    return blocks


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _axes(x: np.ndarray | None) -> dict | None:
    if x is None:
        return None
    return {a: _f(v) for a, v in zip(("alpha", "beta", "gamma"), np.asarray(x, dtype=float),
                                       strict=True)}


def summary_dict(cal: Calibration) -> dict:
    """The ``summary.json`` content (documented in docs/formats.md)."""
    ds, idn, est, val, pr = (cal.dataset, cal.identifiability, cal.estimate, cal.validation,
                             cal.prediction)
    m = cal.machine
    held = getattr(pr, "heldout", None)
    platforms = {}
    for j in range(ds.n_platforms):
        platforms[str(j + 1)] = {
            "n_held_out": int(val.out_after.n[j]),
            "held_out_before_rms_deg": _axes(val.out_before.rms[j]),
            "held_out_rms_deg": _axes(val.out_after.rms[j]),
            "predicted_held_out_rms_deg": None if held is None else _axes(held.rms_deg[j]),
            "in_sample_rms_deg": _axes(val.in_after.rms[j]),
        }
    workspace = None
    if pr is not None and pr.evaluations:
        ws = pr.evaluations[0]
        workspace = {"poses": ws.name, "n": int(ws.n),
                     "compensated_rms_deg": _axes(ws.compensated_rms_deg),
                     "compensated_p95_deg": _axes(ws.compensated_p95_deg)}
    two = None
    if cal.two_station is not None:
        ts = cal.two_station
        cases = {c: {str(j + 1): {"max_deg": _axes(ts.max_deg[c][j]),
                                  "rms_deg": _axes(ts.rms_deg[c][j])} for j in range(2)}
                 for c in ts.max_deg}
        other = {p: _axes(ts.max_deg[p][2 - int(p)]) for p in ("1", "2") if p in ts.max_deg}
        two = {"law": ts.law, "rate_hz": ts.rate_hz, "cases": cases,
               "other_platform_max_deg": other, "failures": dict(ts.failures)}
    shim = None
    adv = cal.shim_advice
    if adv is not None:
        def per(x: np.ndarray | None) -> dict | None:
            return None if x is None else {str(j + 1): _axes(x[j]) for j in range(2)}
        shim = {"recommended": adv.recommended,
                "shim_mm": None if adv.shim_mm is None else
                {str(i + 1): float(u) for i, u in enumerate(adv.shim_mm)},
                "both_before": {"max_deg": per(adv.before_max_deg),
                                "rms_deg": per(adv.before_rms_deg)},
                "both_after": {"max_deg": per(adv.after_max_deg),
                               "rms_deg": per(adv.after_rms_deg)},
                "seconds": float(adv.seconds), "message": adv.message,
                "action": adv.action}
    v = cal.verdict
    return {
        "format": SUMMARY_FORMAT, "version": SUMMARY_VERSION, "hipcal_version": __version__,
        "dataset": {"source": ds.source, "sha256": ds.sha256 or None, "groups": ds.n_groups,
                    "scalar_measurements": int(idn.n_residuals)},
        "verdict": None if v is None else v.to_dict(),
        "headline": None if v is None else v.headline(),
        "target_deg": float(cal.target_deg),
        "method": est.method, "sensor": est.sensor_kind, "converged": bool(est.success),
        "noise_deg": float(math.degrees(est.noise)),
        "rank": int(idn.rank), "parameters": len(idn.names),
        "condition_number": _f(idn.condition),
        "priors": {"length_mm": float(m.prior_length), "angle_deg": math.degrees(m.prior_angle),
                   "overrides": {n: in_file_units(n, s) for n, s in m.prior_overrides.items()},
                   "mean": "prior model" if cal.prior_mean is not None else "zero"},
        "heldout_validation": val.heldout,
        "accuracy": platforms,
        "workspace_prediction": workspace,
        "two_station": two,
        "shim_advice": shim,
    }


def write_summary(cal: Calibration, out_dir: str | Path) -> Path:
    """Write ``summary.json`` (strict JSON) into ``out_dir``; returns its path."""
    path = Path(out_dir) / "summary.json"
    atomic_write_text(path, dumps_strict(summary_dict(cal)) + "\n")
    return path
