"""PNG figures of the report (SPEC §9): one function per figure, each writing a file.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas (:mod:`hipcal.mpl`), never through ``pyplot``, so nothing here touches
global matplotlib state and plotting works without a display. Each ``plot_*``
function takes the output path first and the data in library units (mm, rad),
converts to file units (mm, deg) for the axes, and writes the PNG atomically:
a failure leaves any earlier file untouched. A figure plots the arrays it is
given and evaluates no model: what it shows is computed before (by
:func:`hipcal.calibrate.calibrate` for the report).

To add a figure: build it with :func:`hipcal.mpl.new_figure`, draw, and finish
with :func:`hipcal.mpl.save_png`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hipcal.csvio import check_writable
from hipcal.mpl import DPI, new_figure, save_png
from hipcal.report.marks import title_at_top, x_label_below, x_marks, y_marks

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from hipcal.limits import CheckResult, JointUsage
    from hipcal.machine import Machine

__all__ = ["plot_trajectory", "plot_errors", "plot_attitude_errors", "plot_spectrum",
           "plot_joint_usage", "DPI", "JOINT_USAGE_FIGSIZE", "DRAW", "REPORT_DPI"]

#: Resolution of the report's figures, dots per inch: chosen for the report page, whose
#: text column is 1104 CSS pixels wide (:mod:`hipcal.report.render`): a 15-inch figure
#: is 1500 pixels, still sharp when the page is zoomed, and no more is rendered. The
#: ``plot_*`` functions, used on their own, write at :data:`hipcal.mpl.DPI`.
REPORT_DPI = 100

#: Size of the :func:`plot_joint_usage` image, inches (at :data:`hipcal.mpl.DPI`).
JOINT_USAGE_FIGSIZE = (13.0, 7.0)

#: Axis labels of the attitude components (SPEC §2: γ flexion/extension,
#: α abduction/adduction, β internal/external rotation).
_ATTITUDE_LABELS = (r"$\alpha$ (AA, about X)", r"$\beta$ (IER, about Y)",
                    r"$\gamma$ (FE, about Z)")


def _check_series(name: str, values: object, n: int | None, width: int | None) -> np.ndarray:
    """``values`` as a float array of shape (n,) or (n, width); raise ValueError otherwise."""
    a = np.asarray(values, dtype=float)
    rows = "N" if n is None else str(n)
    want = f"({rows},)" if width is None else f"({rows}, {width})"
    ok = a.ndim == (1 if width is None else 2) and (n is None or a.shape[0] == n) and (
        width is None or a.shape[1] == width)
    if not ok:
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    return a


def plot_trajectory(path: str | os.PathLike[str], t_s: np.ndarray, attitudes_rad: np.ndarray,
                    modules_mm: np.ndarray, title: str | None = None, *,
                    compensated_mm: np.ndarray | None = None) -> None:
    """Write the paper's Fig. 4: platform attitudes and module displacements against time.

    Parameters
    ----------
    path : path-like
        Output PNG file, written atomically. The image is 10 x 4 in at
        :data:`DPI` (1200 x 480 pixels).
    t_s : array-like, shape (N,)
        Times in s.
    attitudes_rad : array-like, shape (N, 3)
        Attitudes (alpha, beta, gamma), rotations about X, Y, Z in rad; plotted in deg.
    modules_mm : array-like, shape (N, 3)
        Module displacements L1..L3 in mm.
    title : str, optional
        Figure title.
    compensated_mm : array-like, shape (N, 3), optional
        Compensated module commands (SPEC §7.6), mm. When given they are drawn
        dashed over the nominal ``modules_mm`` and a third panel shows the
        correction, compensated minus nominal; the image is then 15 x 4 in
        (1800 x 480 pixels).

    Raises
    ------
    ValueError
        Arrays of the wrong shape.
    hipcal.errors.InputError
        The output folder does not exist.
    """
    save_png(_draw_trajectory(t_s, attitudes_rad, modules_mm, title,
                              compensated_mm=compensated_mm), path)


def _draw_trajectory(t_s: np.ndarray, attitudes_rad: np.ndarray,
                     modules_mm: np.ndarray, title: str | None = None, *,
                     compensated_mm: np.ndarray | None = None) -> Figure:
    """The figure of :func:`plot_trajectory`, drawn and not yet rendered."""
    t = _check_series("t_s", t_s, None, None)
    att = np.rad2deg(_check_series("attitudes_rad", attitudes_rad, t.size, 3))
    mod = _check_series("modules_mm", modules_mm, t.size, 3)
    comp = None if compensated_mm is None else _check_series("compensated_mm", compensated_mm,
                                                             t.size, 3)

    width = 10.0 if comp is None else 15.0
    fig = new_figure((width, 4.0))
    # Fixed margins, in inches (no layout engine: it lays every text out twice).
    fig.subplots_adjust(left=0.75 / width, right=1.0 - 0.2 / width, bottom=0.55 / 4.0,
                        top=1.0 - (0.75 if title else 0.4) / 4.0, wspace=0.85 * 3 / width)
    axes = tuple(fig.subplots(1, 2 if comp is None else 3))
    ax_att, ax_mod = axes[:2]
    ax_cor = axes[2] if comp is not None else None
    for k, label in enumerate(_ATTITUDE_LABELS):
        ax_att.plot(t, att[:, k], label=label)
    ax_att.set(xlabel="time t (s)", ylabel="attitude (deg)")
    for i in range(3):
        line, = ax_mod.plot(t, mod[:, i],
                            label=f"$L_{i + 1}$" + ("" if comp is None else " nominal"))
        if comp is not None:
            ax_mod.plot(t, comp[:, i], color=line.get_color(), linestyle="--",
                        label=f"$L_{i + 1}$ compensated")
            ax_cor.plot(t, comp[:, i] - mod[:, i], color=line.get_color(),
                        label=f"$\\Delta L_{i + 1}$")
    ax_mod.set(xlabel="time t (s)", ylabel="module displacement (mm)")
    if ax_cor is not None:
        ax_cor.axhline(0.0, color="0.5", linewidth=0.8)
        ax_cor.set(xlabel="time t (s)", ylabel="compensated $-$ nominal (mm)")
    for ax in axes:
        ax.grid(True, alpha=0.4)
        ax.legend(loc="best", fontsize="small" if comp is None or ax is not ax_mod else "x-small",
                  ncols=1 if comp is None or ax is not ax_mod else 3)
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    title_at_top(ax_att, "(a) platform attitudes")
    title_at_top(ax_mod, "(b) module displacements")
    if ax_cor is not None:
        title_at_top(ax_cor, "(c) compensation of the module commands")
    for ax in axes:
        y_marks(ax, grid_alpha=0.4)
    if title:
        fig.suptitle(title)
    return fig


#: Bar colours of the identifiability classes (SPEC §7.3).
_CLASS_COLOURS = {"identifiable": "tab:blue", "combined with": "tab:orange",
                  "not observable": "0.6"}
_CLASS_LABELS = {"identifiable": "identifiable", "combined with": "only in combination",
                 "not observable": "not observable"}


def _leg_key(name: str) -> str:
    """The group a parameter belongs to for plotting: its leg (``"11"``) or ``"platform"``."""
    base, _, suffix = name.rpartition("_")
    return suffix if base and len(suffix) == 2 and suffix.isdigit() else "machine"


def _family(name: str) -> tuple[str, str]:
    """(short name without the leg suffix, family) of a parameter: ``dra_x_11`` ->
    (``dra_x``, ``dra_``), ``da3_12`` -> (``da3``, ``da``)."""
    short = name[:-3] if _leg_key(name) != "machine" else name
    fam = short.rstrip("0123456789")
    fam = fam[:-1] if fam.endswith(("_x", "_y", "_z")) else fam
    return short, (fam if _leg_key(name) != "machine" else name.rstrip("0123456789"))


def _blocks(names: list[str]) -> tuple[list[int], list[str]]:
    """Positions and labels of the blocks of like parameters: ``dra_x..z``, ``da1..5``."""
    starts, labels = [], []
    k = 0
    while k < len(names):
        short, fam = _family(names[k])
        e = k
        while e + 1 < len(names) and _family(names[e + 1])[1] == fam \
                and _leg_key(names[e + 1]) == _leg_key(names[k]):
            e += 1
        last = _family(names[e])[0]
        tail = last[len(fam):] if last.startswith(fam) else last
        starts.append(k)
        labels.append(short if e == k else f"{short}..{tail}")
        k = e + 1
    return starts, labels


def _error_panel(ax: object, names: list[str], values: np.ndarray, std: np.ndarray,
                 classes: list[str], unit: str) -> None:
    x = np.arange(len(names))
    colours = [_CLASS_COLOURS.get(c, "tab:red") for c in classes]
    ax.bar(x, values, width=0.75, color=colours, yerr=std, ecolor="0.2",
           error_kw={"elinewidth": 0.7, "capsize": 1.5, "capthick": 0.7})
    # A zero-height bar is invisible: mark it so that its class colour still shows.
    flat = np.abs(values) <= 1e-12 * max(float(np.abs(values).max(initial=0.0)), 1e-300)
    if flat.any():
        ax.scatter(x[flat], np.zeros(int(flat.sum())), s=14, marker="D", zorder=3,
                   c=[colours[k] for k in np.flatnonzero(flat)], edgecolors="0.2",
                   linewidths=0.4)
    ax.axhline(0.0, color="0.3", linewidth=0.6)
    # One label per block of like parameters (dra_x..z of a leg), a minor tick per bar:
    # 123 rotated labels per panel are unreadable at page width and slow to lay out.
    starts, labels = _blocks(names)
    ax.set_xlim(-0.7, len(names) - 0.3)
    x_marks(ax, x, size=2.0)
    x_marks(ax, np.asarray(starts), labels, rotation=90, fontsize=7)
    ax.set_ylabel(f"identified error ({unit})")
    # Light separators and labels between the legs.
    keys = [_leg_key(n) for n in names]
    start = 0
    for k in range(1, len(keys) + 1):
        if k == len(keys) or keys[k] != keys[start]:
            if k < len(keys):
                ax.axvline(k - 0.5, color="0.75", linewidth=0.8, zorder=0)
            label = f"leg {keys[start]}" if keys[start] != "machine" else "platforms / modules"
            ax.text((start + k - 1) / 2, 1.0, label, transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7, color="0.3")
            start = k
    if not y_marks(ax, grid_alpha=0.4):
        ax.grid(True, axis="y", alpha=0.4)


def plot_errors(path: str | os.PathLike[str], names: list[str] | tuple[str, ...],
                values: np.ndarray, std: np.ndarray,
                classes: list[str] | tuple[str, ...]) -> None:
    """Write the paper's Fig. 6: identified errors with posterior-std error bars.

    Two panels: (a) the length parameters in mm, (b) the angle parameters in deg,
    each in the order given (SPEC order), bars coloured by identifiability class.

    Parameters
    ----------
    path : path-like
        Output PNG file, written atomically; 14 x 8 in at :data:`DPI`
        (1680 x 960 pixels).
    names : sequence of str, length P
        Parameter names (SPEC §4); angle parameters are told by name.
    values, std : array-like, shape (P,)
        Identified values and posterior std in mm / rad (angles plotted in deg).
    classes : sequence of str, length P
        "identifiable", "combined with" or "not observable".

    Raises
    ------
    ValueError
        Inputs of inconsistent length.
    hipcal.errors.InputError
        The output folder does not exist.
    """
    save_png(_draw_errors(names, values, std, classes), path)


def _draw_errors(names: list[str] | tuple[str, ...],
                 values: np.ndarray, std: np.ndarray,
                 classes: list[str] | tuple[str, ...]) -> Figure:
    """The figure of :func:`plot_errors`, drawn and not yet rendered."""
    from matplotlib.patches import Patch

    from hipcal.names import is_angle_name

    names = list(names)
    classes = list(classes)
    v = _check_series("values", values, len(names), None)
    s = _check_series("std", std, len(names), None)
    if len(classes) != len(names):
        raise ValueError(f"classes: expected {len(names)} entries, got {len(classes)}")
    angle = np.array([is_angle_name(n) for n in names], dtype=bool)
    scale = np.where(angle, 180.0 / np.pi, 1.0)
    v, s = v * scale, np.nan_to_num(s * scale)

    fig = new_figure((14.0, 8.0))
    # Fixed margins (no layout engine): the block labels' height is known.
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.09, top=0.88, hspace=0.42)
    ax_len, ax_ang = fig.subplots(2, 1)
    for ax, sel, unit, title in ((ax_len, ~angle, "mm", "(a) length errors"),
                                 (ax_ang, angle, "deg", "(b) angle errors")):
        idx = np.flatnonzero(sel)
        if idx.size:
            _error_panel(ax, [names[k] for k in idx], v[idx], s[idx],
                         [classes[k] for k in idx], unit)
        title_at_top(ax, title, loc="left", fontsize="medium", pad=14)
    handles = [Patch(color=c, label=_CLASS_LABELS[k]) for k, c in _CLASS_COLOURS.items()]
    fig.legend(handles=handles, loc="upper right", fontsize="small", ncols=3,
               title="bar: identified value (diamond: exactly 0); error bar: posterior std",
               title_fontsize="small")
    return fig


_AXIS_SYMBOLS = (r"$\delta\alpha$", r"$\delta\beta$", r"$\delta\gamma$")
_AXIS_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def plot_attitude_errors(path: str | os.PathLike[str], groups: np.ndarray,
                         before_rad: np.ndarray, after_rad: np.ndarray,
                         heldout_rad: np.ndarray | None = None,
                         heldout_groups: np.ndarray | None = None, *,
                         heldout_label: str = "held-out") -> None:
    """Write the paper's Fig. 7: attitude errors per group before and after calibration.

    One row per platform; columns (a) before calibration (nominal model),
    (b) after calibration, in-sample (solid) and held-out (dashed), on its own
    scale, (c) the same on the scale of (a), as the paper's Fig. 7(e), (f).
    Errors are model prediction minus measurement (the axis label says so).

    Parameters
    ----------
    path : path-like
        Output PNG file, written atomically; 15 x 3.6 P in at :data:`DPI`
        (1800 x 432 P pixels).
    groups : array-like, shape (K,)
        Group ids of the calibration groups (the x axis).
    before_rad, after_rad : array-like, shape (K, P, 3)
        Errors of the nominal and of the identified model, rad (NaN = not measured).
    heldout_rad : array-like, shape (Kv, P, 3), optional
        Held-out errors of the identified model, rad.
    heldout_groups : array-like, shape (Kv,), optional
        Their group ids (default ``groups``).
    heldout_label : str
        Legend text of the held-out curves.

    Raises
    ------
    ValueError
        Arrays of inconsistent shape.
    hipcal.errors.InputError
        The output folder does not exist.
    """
    save_png(_draw_attitude_errors(groups, before_rad, after_rad, heldout_rad, heldout_groups,
                                   heldout_label=heldout_label), path)


def _draw_attitude_errors(groups: np.ndarray,
                          before_rad: np.ndarray, after_rad: np.ndarray,
                          heldout_rad: np.ndarray | None = None,
                          heldout_groups: np.ndarray | None = None, *,
                          heldout_label: str = "held-out") -> Figure:
    """The figure of :func:`plot_attitude_errors`, drawn and not yet rendered."""
    from matplotlib.lines import Line2D

    g = _check_series("groups", groups, None, None)
    before = np.rad2deg(np.asarray(before_rad, dtype=float))
    after = np.rad2deg(np.asarray(after_rad, dtype=float))
    if before.ndim != 3 or before.shape[0] != g.size or before.shape[2] != 3:
        raise ValueError(f"before_rad: expected shape ({g.size}, P, 3), got {before.shape}")
    if after.shape != before.shape:
        raise ValueError(f"after_rad: expected shape {before.shape}, got {after.shape}")
    P = before.shape[1]
    held = gh = None
    if heldout_rad is not None:
        gh = g if heldout_groups is None else _check_series("heldout_groups", heldout_groups,
                                                             None, None)
        held = np.rad2deg(np.asarray(heldout_rad, dtype=float))
        if held.shape != (gh.size, P, 3):
            raise ValueError(f"heldout_rad: expected shape ({gh.size}, {P}, 3), got "
                             f"{held.shape}")

    fig = new_figure((15.0, 3.6 * P))
    h = 3.6 * P
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.55 / h, top=1.0 - 0.75 / h,
                        wspace=0.22, hspace=0.9 / 3.6)
    # One x axis for all panels (the groups): tick labels and "group" on the bottom row.
    axes = np.asarray(fig.subplots(P, 3, squeeze=False, sharex=True))
    ticks = None
    if g.size and np.all(g == np.round(g)) and g.size <= 30:
        ticks = np.unique(np.concatenate([g] if gh is None else [g, gh]))
    for j in range(P):
        ax_b, ax_a, ax_s = axes[j]
        for k in range(3):
            ax_b.plot(g, before[:, j, k], marker="o", markersize=4, color=_AXIS_COLOURS[k])
            for ax in (ax_a, ax_s):
                ax.plot(g, after[:, j, k], marker="o", markersize=4, color=_AXIS_COLOURS[k])
                if held is not None:
                    ax.plot(gh, held[:, j, k], marker="x", markersize=5, linestyle="--",
                            color=_AXIS_COLOURS[k])
        for ax in (ax_b, ax_a, ax_s):
            ax.axhline(0.0, color="0.4", linewidth=0.7)
            ax.grid(True, alpha=0.4)
            ax.set_ylabel("model $-$ measurement (deg)")
            if j == P - 1:
                ax.set_xlabel("group")
        ax_s.set_ylim(*ax_b.get_ylim())
    for ax in axes.ravel():
        y_marks(ax, grid_alpha=0.4)
    labels = None
    if ticks is not None:
        fmt = axes[-1, 0].xaxis.get_major_formatter()
        labels = fmt.format_ticks(ticks)
        if hasattr(fmt, "get_offset") and fmt.get_offset():   # ids with an offset (+1e3):
            labels = None                                     # matplotlib's ticks show it
            axes[0, 0].set_xticks(ticks)
    if labels is not None:
        # The groups' marks, grid and labels on every panel as single artists and plain
        # texts (x_marks; a matplotlib tick is five artists), "group" below the bottom row.
        axes[0, 0].set_xlim(axes[0, 0].get_xlim())
        for j in range(P):
            for ax in axes[j]:
                bottom = j == P - 1
                x_marks(ax, ticks, labels if bottom else None, grid=True)
                if bottom:
                    x_label_below(ax, "group")
    # Upper rows: the bottom row's marks and grid, drawn once per panel as two artists.
    elif P > 1:
        lo, hi = axes[-1, 0].get_xlim()
        locs = axes[-1, 0].get_xticks()
        locs = locs[(locs >= min(lo, hi)) & (locs <= max(lo, hi))]
        for ax in axes[:-1].ravel():
            x_marks(ax, locs, grid=True)
    for j in range(P):
        ax_b, ax_a, ax_s = axes[j]
        p = f"platform {j + 1}"
        title_at_top(ax_b, f"({chr(97 + 3 * j)}) {p}, before calibration (nominal model)",
               fontsize="medium")
        title_at_top(ax_a, f"({chr(98 + 3 * j)}) {p}, after calibration", fontsize="medium")
        title_at_top(ax_s, f"({chr(99 + 3 * j)}) {p}, after, on the scale of "
               f"({chr(97 + 3 * j)})", fontsize="medium")
    handles = [Line2D([], [], color=c, linewidth=6, label=lab)
               for c, lab in zip(_AXIS_COLOURS, _AXIS_SYMBOLS, strict=True)]
    handles.append(Line2D([], [], color="0.3", marker="o", markersize=4,
                          label="nominal (before) / identified model in-sample (after)"))
    if held is not None:
        handles.append(Line2D([], [], color="0.3", marker="x", markersize=5, linestyle="--",
                              label=f"identified model, {heldout_label}"))
    fig.legend(handles=handles, loc="upper center", ncols=len(handles),
               fontsize="small")
    return fig


def plot_spectrum(path: str | os.PathLike[str], singular_values: np.ndarray, rank: int,
                  rtol: float) -> None:
    """Write the singular-value spectrum of the prior-scaled Jacobian (SPEC §7.3).

    Singular values on a log scale against their index, the rank threshold
    ``rtol * s_max`` as a horizontal line and the rank annotated; exact zeros
    are drawn at the bottom of the axis as open markers.

    Parameters
    ----------
    path : path-like
        Output PNG file, written atomically; 8 x 4 in at :data:`DPI` (960 x 480 pixels).
    singular_values : array-like, shape (P,)
        Descending, >= 0 (zeros are allowed).
    rank : int
        Numerical rank.
    rtol : float
        Relative rank threshold.

    Raises
    ------
    ValueError
        Not a 1-D array.
    hipcal.errors.InputError
        The output folder does not exist.
    """
    save_png(_draw_spectrum(singular_values, rank, rtol), path)


def _draw_spectrum(singular_values: np.ndarray, rank: int,
                   rtol: float) -> Figure:
    """The figure of :func:`plot_spectrum`, drawn and not yet rendered."""
    s = _check_series("singular_values", singular_values, None, None)
    n = s.size
    idx = np.arange(1, n + 1)
    smax = float(s.max()) if n and np.isfinite(s).all() and s.max() > 0 else 1.0
    thr = rtol * smax
    positive = s[s > 0]
    floor = min(float(positive.min()) if positive.size else thr, thr) / 100.0
    fig = new_figure((8.0, 4.0))
    fig.subplots_adjust(left=0.11, right=0.98, bottom=0.13, top=0.91)
    ax = fig.subplots()
    above = s > thr
    ax.semilogy(idx[above], s[above], "o", markersize=3.5, color="tab:blue",
                label="above threshold (determined)")
    low = (~above) & (s > 0)
    if low.any():
        ax.semilogy(idx[low], s[low], "o", markersize=3.5, color="0.55",
                    label="below threshold (null space)")
    zero = s <= 0
    if zero.any():
        ax.semilogy(idx[zero], np.full(zero.sum(), floor), "o", markersize=3.5,
                    markerfacecolor="none", color="0.55", label="exactly 0 (drawn at axis floor)")
    ax.axhline(thr, color="tab:red", linestyle="--", linewidth=1.0,
               label=f"threshold {rtol:g} $\\times s_{{max}}$")
    if 0 < rank <= n:
        ax.axvline(rank + 0.5, color="tab:red", linestyle=":", linewidth=1.0)
        ax.annotate(f"rank {rank} of {n}", xy=(rank + 0.5, thr), xytext=(8, 12),
                    textcoords="offset points", color="tab:red", fontsize="medium")
    ax.set_ylim(bottom=floor / 3.0)
    ax.set(xlabel="index", ylabel="singular value (prior-scaled, whitened)")
    ax.set_xlim(0, n + 1)
    title_at_top(ax, "Singular values of the prior-scaled attitude Jacobian")
    ax.grid(True, which="major", alpha=0.4)
    ax.legend(loc="upper right", fontsize="small")
    return fig

# ------------------------------------------------------------------------------ joint usage

#: Line colours of the three legs of a platform (module 1..3) and of the two platforms.
_LEG_COLOURS = ("tab:blue", "tab:green", "tab:brown")
_PLATFORM_COLOURS = ("tab:purple", "tab:orange")


def plot_joint_usage(path: str | os.PathLike[str],
                     result: CheckResult | JointUsage | Sequence[JointUsage], *,
                     t_s: np.ndarray | None = None, machine: Machine | None = None,
                     title: str | None = None) -> None:
    """Write a PNG of joint usage along a trajectory, with the limits as horizontal lines.

    Six panels against time: (a) S-joint rotation per leg (deg), (b) U-joint
    deflection (deg), (c) U-joint angles theta1, theta2 (deg), (d) module
    displacement (mm) with the stroke, (e) module velocity (mm/s) and
    acceleration (mm/s^2), (f) 1/cond(dL/dtheta) per platform. Definitions in
    :mod:`hipcal.limits`. Limits that the machine does not set are not drawn.

    Parameters
    ----------
    path : path-like
        Output PNG, written atomically; :data:`JOINT_USAGE_FIGSIZE` inches at
        :data:`hipcal.mpl.DPI` (1560 x 840 pixels).
    result : CheckResult, JointUsage or sequence of JointUsage
        A :func:`hipcal.limits.check_trajectory` result (times, both platforms,
        velocities and limits included), or joint usages of one or more platforms
        at the same poses (:func:`hipcal.limits.joint_usage`).
    t_s : array-like, shape (N,), optional
        Times in s for a JointUsage (default: the sample index); velocity and
        acceleration are drawn only with times (:func:`hipcal.limits.module_rates`,
        the one derivation this figure makes for a caller without a CheckResult).
    machine : Machine, optional
        Whose limits to draw with a JointUsage (a CheckResult carries its machine).
    title : str, optional

    Raises
    ------
    ValueError
        Usages of different lengths, or times of the wrong length.
    InputError
        The output folder does not exist.
    """
    check_writable(path)
    save_png(_draw_joint_usage(result, t_s=t_s, machine=machine, title=title), path)


def _draw_joint_usage(result: CheckResult | JointUsage | Sequence[JointUsage], *,
                      t_s: np.ndarray | None = None, machine: Machine | None = None,
                      title: str | None = None) -> Figure:
    """The figure of :func:`plot_joint_usage`, drawn and not yet rendered."""
    if hasattr(result, "margins"):      # a CheckResult: times, rates and limits included
        usages = list(result.usage.values())
        t = result.t_s
        machine = result.machine
        vel, acc = result.velocity, result.acceleration
        modules = result.modules
        xlabel = "time t (s)"
    else:
        usages = [result] if hasattr(result, "s_angle") else list(result)   # one JointUsage
        if not usages:
            raise ValueError("no joint usage to plot")
        n = len(usages[0])
        if any(len(u) != n for u in usages):
            raise ValueError("joint usages of different lengths")
        modules = usages[0].modules
        if t_s is None:
            t = np.arange(n, dtype=float)
            vel = acc = None
            xlabel = "sample"
        else:
            t = np.asarray(t_s, dtype=float).reshape(-1)
            if t.size != n:
                raise ValueError(f"t_s: expected {n} times, got {t.size}")
            from hipcal.limits import module_rates  # a convenience for standalone use

            vel, acc = module_rates(t, modules)
            xlabel = "time t (s)"
    fig = new_figure(JOINT_USAGE_FIGSIZE, DPI)
    # Fixed margins; the top strip holds the one legend (off every limit line).
    fig.subplots_adjust(left=0.06, right=0.95, bottom=0.08, top=0.80, wspace=0.5,
                        hspace=0.28)
    axs = fig.subplots(2, 3, sharex=True)
    ax_s, ax_u, ax_q, ax_l, ax_v, ax_c = axs.ravel()

    def limit(ax, y: float | None, label: str) -> None:
        if y is not None:
            ax.axhline(y, color="tab:red", linestyle="--", linewidth=1.2, label=label)

    for u in usages:
        ls = "-" if u.platform == 1 else "--"
        for i in range(3):
            kw = {"color": _LEG_COLOURS[i], "linestyle": ls}
            name = f"{u.platform}{i + 1}"
            ax_s.plot(t, np.rad2deg(u.s_angle[:, i]), label=f"leg {name}", **kw)
            ax_u.plot(t, np.rad2deg(u.u_deflection[:, i]), label=f"leg {name}", **kw)
            if u.platform == usages[0].platform:
                ax_q.plot(t, np.rad2deg(u.theta1[:, i]), color=_LEG_COLOURS[i],
                          label=rf"$\theta_1$ leg {name}")
                ax_q.plot(t, np.rad2deg(u.theta2[:, i]), color=_LEG_COLOURS[i],
                          linestyle=(0, (1, 1.5)), linewidth=2.0,
                          label=rf"$\theta_2$ leg {name}")
        ax_c.plot(t, u.inv_condition, color=_PLATFORM_COLOURS[(u.platform - 1) % 2],
                  linestyle=ls, label=f"platform {u.platform}")
    for i in range(3):
        ax_l.plot(t, modules[:, i], color=_LEG_COLOURS[i], label=f"$L_{i + 1}$")
    if machine is not None:
        lim = machine.limits
        limit(ax_s, math.degrees(machine.s_joint_limit), "limit")
        limit(ax_u, lim.u_joint_limit_deg, "limit")
        limit(ax_l, lim.stroke_mm[0], "stroke")
        limit(ax_l, lim.stroke_mm[1], None)
        limit(ax_c, lim.min_condition_inverse, "minimum")
    ax_s.set_ylim(bottom=0)
    ax_u.set_ylim(bottom=0)
    ax_c.set_ylim(0, 1.05)
    if vel is not None:
        for i in range(3):
            ax_v.plot(t, vel[:, i], color=_LEG_COLOURS[i], label=f"$\\dot L_{i + 1}$")
        ax_a = ax_v.twinx()
        for i in range(3):
            ax_a.plot(t, acc[:, i], color=_LEG_COLOURS[i], linestyle=":", linewidth=1.0,
                      label=f"$\\ddot L_{i + 1}$")
        ax_a.set_ylabel("acceleration (mm/s$^2$), dotted")
        if machine is not None:
            for y in (machine.limits.velocity_mm_s,):
                if y is not None:
                    ax_v.axhline(y, color="tab:red", linestyle="--", linewidth=1.2,
                                 label="velocity limit")
                    ax_v.axhline(-y, color="tab:red", linestyle="--", linewidth=1.2)
            y = machine.limits.acceleration_mm_s2
            if y is not None:
                ax_a.axhline(y, color="tab:red", linestyle=":", linewidth=1.2)
                ax_a.axhline(-y, color="tab:red", linestyle=":", linewidth=1.2)
        ax_v.set_ylabel("velocity (mm/s), solid")
    else:
        ax_v.text(0.5, 0.5, "velocity and acceleration\nneed sample times", ha="center",
                  va="center", transform=ax_v.transAxes)
    ax_s.set_ylabel("S-joint rotation (deg)")
    ax_u.set_ylabel("U-joint deflection (deg)")
    ax_q.set_ylabel("U-joint angle (deg)")
    ax_l.set_ylabel("module displacement (mm)")
    ax_c.set_ylabel("1 / cond(dL/d$\\theta$)")
    for ax in axs.ravel():
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    title_at_top(ax_s, "(a) S joints: lever vs socket axis")
    title_at_top(ax_u, "(b) U joints: lever vs neutral axis")
    title_at_top(ax_q, r"(c) U-joint angles $\theta_1$, $\theta_2$")
    title_at_top(ax_l, "(d) slider stroke")
    title_at_top(ax_v, "(e) module velocity and acceleration", *([ax_a] if vel is not None else []))
    title_at_top(ax_c, "(f) conditioning of the IK Jacobian")
    from matplotlib.lines import Line2D

    # One legend for the figure: colour = leg (module), line style = platform / angle.
    handles = [Line2D([], [], color=c, linewidth=3, label=f"leg / module {i + 1}")
               for i, c in enumerate(_LEG_COLOURS)]
    handles += [Line2D([], [], color="0.3", linestyle=ls, label=f"platform {u.platform}")
                for u, ls in zip(usages, ("-", "--"), strict=False)]
    handles += [Line2D([], [], color="0.3", label=r"(c) $\theta_1$"),
                Line2D([], [], color="0.3", linestyle=(0, (1, 1.5)), linewidth=2.0,
                       label=r"(c) $\theta_2$")]
    handles += [Line2D([], [], color=c, label=f"(f) platform {u.platform}")
                for u, c in zip(usages, _PLATFORM_COLOURS, strict=False)]
    if machine is not None:
        handles.append(Line2D([], [], color="tab:red", linestyle="--", label="limit"))
    fig.legend(handles=handles, loc="upper center", ncols=min(len(handles), 6),
               fontsize="small", bbox_to_anchor=(0.5, 0.955 if title else 0.995))
    for ax in axs.ravel():
        ax.grid(True, alpha=0.4)
    for ax in axs[1]:
        ax.set_xlabel(xlabel)
    for ax in axs.ravel():
        y_marks(ax, grid_alpha=0.4)
    # The time ticks as marks on every panel, their labels and the x label under the
    # lower row (x_marks, x_label_below): no matplotlib ticks on the six shared x axes,
    # each of which laid out the tick labels of all six to place its label.
    locs = axs[1, 0].get_xticks()
    fmt = axs[1, 0].xaxis.get_major_formatter()
    labels = fmt.format_ticks(locs)     # as matplotlib: decimals from all the locator's
    lo, hi = sorted(axs[1, 0].get_xlim())
    inside = (locs >= lo) & (locs <= hi)
    for ax in axs[0]:
        x_marks(ax, locs[inside], grid=True)
    if not (hasattr(fmt, "get_offset") and fmt.get_offset()):   # else matplotlib's ticks
        axs[1, 0].set_xlim(axs[1, 0].get_xlim())
        for ax in axs[1]:
            x_marks(ax, locs[inside], [t for t, i in zip(labels, inside, strict=True) if i],
                    grid=True)
            x_label_below(ax, xlabel)
    if title:
        fig.suptitle(title)
    return fig



#: The drawing function of each figure kind a :class:`hipcal.report.workers.FigureJob`
#: names; each returns the figure, unrendered.
DRAW = {"trajectory": _draw_trajectory, "errors": _draw_errors,
        "attitude_errors": _draw_attitude_errors, "spectrum": _draw_spectrum,
        "joint_usage": _draw_joint_usage}
