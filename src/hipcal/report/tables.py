"""The report's tables of numbers: Table III (errors), IV (attitudes), V (error metrics).

Each function takes a :class:`hipcal.calibrate.Calibration` and returns its
blocks; nothing is computed here beyond unit conversion and formatting.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hipcal.estimators import estimator
from hipcal.report.blocks import (
    Block,
    Heading,
    Para,
    Table,
    fixed,
    in_file_units,
    small,
    unit_of,
)

if TYPE_CHECKING:
    from hipcal.calibrate import Calibration
    from hipcal.validate import AttitudeMetrics

__all__ = ["table_iii", "table_iv", "table_v", "AXES"]

#: Symbols of the attitude components in column headers.
AXES = ("α", "β", "γ")
_COMBINED_SHOWN = 4          # partners listed in Table III before "+ n more"


def _metric_cells(m: AttitudeMetrics, stat: str, n_platforms: int) -> list[str]:
    geo = {"abs_max": m.geodesic_max, "abs_mean": m.geodesic_mean, "rms": m.geodesic_rms}[stat]
    cells = []
    for j in range(n_platforms):
        cells += [fixed(x) for x in getattr(m, stat)[j]] + [fixed(geo[j])]
    return cells


def table_iii(cal: Calibration) -> list[Block]:
    """Table III: every error parameter, its value, posterior std, unit and class."""
    est, idn = cal.estimate, cal.identifiability
    cls_of = dict(zip(idn.names, idn.classes, strict=True))
    partners = dict(zip(idn.names, idn.combined_with, strict=True))
    rows = []
    for k, name in enumerate(est.names):
        u = unit_of(name)
        value = in_file_units(name, est.errors.values[k])
        std = in_file_units(name, est.std[k])
        p = partners.get(name, ())
        comb = ", ".join(p[:_COMBINED_SHOWN]) + (f", … (+{len(p) - _COMBINED_SHOWN} more)"
                                                 if len(p) > _COMBINED_SHOWN else "")
        rows.append([name, fixed(value), small(std) if est.estimated[k] else "fixed at 0", u,
                     "base" if name in idn.base else "", cls_of.get(name, "?"), comb])
    return [Heading(2, "Table III: identified geometric errors", "table3"),
            Para(f"All {len(est.names)} parameters in SPEC order. Values in mm (lengths) or "
                 "deg (angles), see the unit column; the posterior std is that of the "
                 f"`{est.method}` estimate (Gauss–Newton covariance"
                 + (", prior included: a parameter the data do not determine keeps its "
                    "prior std" if estimator(est.method).prior else "") + ")."),
            Table("Table III. Identified geometric errors.",
                  ["parameter", "value (mm or deg)", "posterior std (mm or deg)", "unit",
                   "base set", "class", "combined with (largest first)"], rows,
                  ["l", "r", "r", "l", "l", "l", "l"], wide=True)]


def _attitude_table(title: str, groups: np.ndarray, columns: list[tuple[str, np.ndarray]],
                    j: int) -> Table:
    """One platform ``j``: a row per group, three columns (deg) per (label, (K, P, 3) rad)."""
    header = ["group"]
    for label, _ in columns:
        header += [f"{label} {a} (deg)" for a in AXES]
    rows = []
    for k, g in enumerate(groups):
        row = [str(g)]
        for _, arr in columns:
            row += [fixed(x) for x in np.rad2deg(arr[k, j])]
        rows.append(row)
    return Table(title, header, rows, ["l"] + ["r"] * (len(header) - 1), wide=True)


def table_iv(cal: Calibration) -> list[Block]:
    """Table IV: nominal, measured, identified (and held-out) attitudes per group, deg."""
    v, ds = cal.validation, cal.dataset
    logo = v.heldout == "leave-one-group-out"
    blocks: list[Block] = [
        Heading(2, "Table IV: attitudes of the moving platforms", "table4"),
        Para("Per group: the nominal (theoretical) attitude, i.e. the nominal model's "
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
        blocks.append(Para(f"Held-out groups ({v.heldout}): nominal and identified model "
                           "at the validation set's measured displacements."))
        for j in range(ds.n_platforms):
            blocks.append(_attitude_table(
                f"Table IV ({chr(97 + ds.n_platforms + j)}). Validation set, moving platform "
                f"{j + 1}.", vd.group,
                [("nominal", v.predicted_out_nominal), ("measured", v.heldout_measured),
                 ("after", v.predicted_out)], j))
    return blocks


def table_v(cal: Calibration) -> list[Block]:
    """Table V: max, mean and RMS attitude errors before and after, in-sample and held-out."""
    v, P = cal.validation, cal.dataset.n_platforms
    header = ["statistic", "data", "model"]
    for j in range(P):
        header += [f"p{j + 1} δ{a} (deg)" for a in AXES] + [f"p{j + 1} geodesic (deg)"]
    held = "held-out" + (" (LOGO)" if v.heldout == "leave-one-group-out" else "")
    # With a sensor model "before" is the nominal machine seen through the fitted sensor
    # parameters (mounts, headings), else it would mix the sensors into the machine error.
    before = ("before (nominal machine, sensor parameters fitted)"
              if cal.estimate.sensor_model.has_parameters else "before (nominal)")
    rows = []
    for stat, label in (("abs_max", "absolute maximum"), ("abs_mean", "absolute mean"),
                        ("rms", "RMS")):
        entries = [("in-sample", before, v.in_before),
                   ("in-sample", f"after ({cal.method})", v.in_after),
                   (held, before, v.out_before),
                   (held, f"after ({cal.method})", v.out_after)]
        entries += [(held, f"after ({m}, comparison)", val.out_after)
                    for m, (_, val) in cal.comparison.items()]
        for data, model, metrics in entries:
            rows.append([label, data, model, *_metric_cells(metrics, stat, P)])
    return [Heading(2, "Table V: attitude errors before and after calibration", "table5"),
            Para("Error = model prediction − measurement, per platform and Euler angle; the "
                 "geodesic column is the angle of R_measuredᵀ·R_model (its maximum, mean or "
                 "RMS, matching the row). In-sample: on the calibration groups; held-out: "
                 f"{v.heldout}" + (" (each group predicted by a model identified without "
                                   "it)" if v.heldout == "leave-one-group-out" else "")
                 + ". Degrees."),
            Table("Table V. Absolute maximum, absolute mean and RMS of the attitude errors.",
                  header, rows, ["l", "l", "l"] + ["r"] * (len(header) - 3), wide=True)]
