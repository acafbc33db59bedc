"""Drawings of the machine: a pose (PNG) and an animation (GIF/MP4).

Everything is drawn on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas (:mod:`hipcal.mpl`), never through ``pyplot``, so it works without a
display and touches no global matplotlib state. Files are written atomically (a
temporary file in the same folder, then renamed): a failure leaves any earlier
file untouched. The joint-usage plot of a trajectory is a report figure:
:func:`hipcal.report.figures.plot_joint_usage`.

What is drawn (SPEC §2-§4): the base frame O with the base triangle through the
feet of the three vertical linear modules (labelled ``module 1..3``); on each
module the two sliders (square markers), each carrying the U joint (dot) of its
leg; the six legs ``11..23`` (leg ``ji``: platform j, module i) as lines from the
U-joint centre (chain frame 0) to the S-joint centre (chain frame 6, ring marker);
both platforms as triangles through their S joints, with their x, y, z frame
axes (red, green, blue) at the platform centre; the central shaft through both
platform centres. A top view (XY plane) is drawn beside the 3-D view.

With a calibrated model the drawing uses the identified geometry (the error
vector, optionally scaled by ``exaggerate`` so that small deviations become
visible). The pose: the module displacements come from the IK of platform 1 at
the given attitude; platform 2 sits where forward kinematics puts it for the
same module displacements.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hipcal.chain import platform_centres
from hipcal.csvio import check_writable
from hipcal.errors import InputError
from hipcal.geometry import leg_geometry
from hipcal.kinematics import check_attitudes, forward_kinematics, inverse_kinematics
from hipcal.machine import Machine
from hipcal.mpl import DPI, new_figure, save_png
from hipcal.outputs import atomic_output, atomic_write_bytes
from hipcal.params import ErrorParameters, check_error_sizes

__all__ = ["MachinePoses", "machine_poses", "draw_machine", "animate", "ANIMATION_DPI",
           "MACHINE_FIGSIZE", "ANIMATION_FIGSIZE"]

#: Size of the :func:`draw_machine` image, inches (at :data:`hipcal.mpl.DPI`).
MACHINE_FIGSIZE = (13.0, 6.5)
#: Size of each :func:`animate` frame, inches, and its resolution.
ANIMATION_FIGSIZE = (11.0, 6.0)
ANIMATION_DPI = 80

_PLATFORM_COLOURS = ("tab:purple", "tab:orange")
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")


# ----------------------------------------------------------------------------------------
# geometry of a pose


@dataclass(frozen=True)
class MachinePoses:
    """Joint centres and platform frames of the machine at N poses (mm, rad).

    Attributes
    ----------
    attitudes : ndarray, shape (N, P, 3)
        Attitude of each platform, rad.
    modules : ndarray, shape (N, 3)
        Module displacements, mm.
    u_centres, s_centres : ndarray, shape (N, P, 3, 3)
        U-joint (frame 0) and S-joint (frame 6) centres of leg (j, i), base frame.
    centres : ndarray, shape (P, 3)
        Platform centres (with the platform-centre errors), base frame.
    rotations : ndarray, shape (N, P, 3, 3)
        Platform rotation matrices.
    columns : ndarray, shape (3, 2)
        XY position of each module's slider line (the U-joint centre of leg 1i at
        the first pose), mm.
    platform2_follows : bool
        True when platform 2 is where FK puts it for the shared module
        displacements. False only when exaggerated errors make that FK fail; then
        platform 2 is drawn at platform 1's attitude on its own IK sliders.
    """

    attitudes: np.ndarray
    modules: np.ndarray
    u_centres: np.ndarray
    s_centres: np.ndarray
    centres: np.ndarray
    rotations: np.ndarray
    columns: np.ndarray
    platform2_follows: bool = True

    def __len__(self) -> int:
        return int(self.modules.shape[0])


def _scaled(machine: Machine, errors: ErrorParameters | None, k: float) -> ErrorParameters:
    if errors is None:
        return ErrorParameters.zeros(machine.n_platforms)
    if errors.n_platforms != machine.n_platforms:
        raise InputError(f"error vector is for {errors.n_platforms} platform(s), the machine has "
                         f"{machine.n_platforms}")
    if not (math.isfinite(k) and k >= 0):
        raise InputError(f"exaggerate must be a number >= 0, got {k!r}")
    check_error_sizes(machine, errors)       # the true errors; the scaled ones are a picture
    return errors.with_values(errors.values * k)


def machine_poses(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                  *, exaggerate: float = 1.0) -> MachinePoses:
    """Joint centres and platform frames at platform-1 ``attitudes`` (N, 3) rad.

    The module displacements are platform 1's IK; the other platform is placed by
    forward kinematics from the same displacements. ``exaggerate`` scales the
    error vector first (if that makes platform 2's FK fail, platform 2 is drawn at
    platform 1's attitude instead: :attr:`MachinePoses.platform2_follows`).

    Raises
    ------
    InputError
        A pose that the (scaled) model cannot reach, naming the pose and leg.
    """
    err = _scaled(machine, errors, exaggerate)
    att = check_attitudes(attitudes)
    ik1 = inverse_kinematics(machine, err, att, platform=1, check_sizes=False)
    ik1.raise_on_failure("cannot draw: attitude")
    modules = ik1.modules
    solved = [(att, ik1.q)]
    follows = True
    for j in range(2, machine.n_platforms + 1):
        fk = forward_kinematics(machine, err, modules, platform=j, guess=att, check_sizes=False)
        if not fk.success and exaggerate != 1.0:
            # Errors scaled up so far that platform 2 cannot follow the shared modules:
            # draw it at platform 1's attitude on its own sliders (said in the title).
            follows = False
            reached = att
        else:
            fk.raise_on_failure("cannot draw: attitude")
            reached = fk.attitudes
        ik = inverse_kinematics(machine, err, reached, platform=j, check_sizes=False)
        ik.raise_on_failure("cannot draw: attitude")
        solved.append((reached, ik.q))
    geos = [leg_geometry(machine, err, a, q, platform=j) for j, (a, q) in enumerate(solved, 1)]

    def stacked(name: str) -> np.ndarray:
        return np.stack([getattr(g, name) for g in geos], axis=1)

    u = stacked("u_centres")
    return MachinePoses(attitudes=stacked("attitudes"), modules=modules, u_centres=u,
                        s_centres=stacked("s_centres"), centres=platform_centres(machine, err),
                        rotations=stacked("rotations"), columns=u[0, 0, :, :2].copy(),
                        platform2_follows=follows)


# ----------------------------------------------------------------------------------------
# the machine in 3-D and from the top


class _Machine3D:
    """Artists of the machine on a 3-D axes, updatable for animation."""

    def __init__(self, ax, machine: Machine, poses: MachinePoses, k: int = 0,
                 labels: bool = True) -> None:
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        self.ax = ax
        self.P = machine.n_platforms
        self.frame_len = 0.6 * machine.ra
        lo, hi = machine.limits.stroke_mm
        top = max(hi, float(np.nanmax(poses.modules))) + 60.0
        r = 1.15 * max(machine.rb, machine.ra + 20.0)
        # Base: triangle through the module feet, base frame axes.
        feet = np.column_stack([poses.columns, np.zeros(3)])
        ax.add_collection3d(Poly3DCollection([feet], facecolor="0.85", edgecolor="0.4",
                                             alpha=0.5))
        for i in range(3):
            x, y = poses.columns[i]
            ax.plot([x, x], [y, y], [0.0, top], color="0.35", linewidth=4, alpha=0.6,
                    solid_capstyle="butt")
            if labels:
                ax.text(x, y, top + 25.0, f"module {i + 1}", ha="center", fontsize=9,
                        fontweight="bold")
        for c, (v, name) in enumerate(zip(np.eye(3), "XYZ", strict=True)):
            ax.quiver(0, 0, 0, *(120.0 * v), color=_AXIS_COLOURS[c], arrow_length_ratio=0.25,
                      linewidth=1.2)
            if labels:
                ax.text(*(135.0 * v), name, color=_AXIS_COLOURS[c], fontsize=8)
        if labels:
            ax.text(0, 0, -40.0, "O", fontsize=8, ha="center")
        h_top = float(poses.centres[0, 2])
        self.shaft, = ax.plot([0, 0], [0, 0], [0, h_top], color="0.3", linestyle="--",
                              linewidth=1.0)
        self.legs, self.sliders, self.ujoints, self.sjoints = [], [], [], []
        self.plates, self.leg_labels, self.frames, self.frame_labels = [], [], [], []
        self.centres = []
        for j in range(self.P):
            col = _PLATFORM_COLOURS[j]
            self.plates.append(ax.add_collection3d(Poly3DCollection(
                [np.zeros((3, 3))], facecolor=col, edgecolor=col, alpha=0.25, linewidth=1.5)))
            self.centres.append(ax.plot([], [], [], "o", color="k", markersize=4)[0])
            for i in range(3):
                self.legs.append(ax.plot([], [], [], color=col, linewidth=2.5)[0])
                self.sliders.append(ax.plot([], [], [], "s", color="0.25", markersize=9,
                                            markerfacecolor="0.6")[0])
                self.ujoints.append(ax.plot([], [], [], "o", color=col, markersize=5,
                                            markeredgecolor="k")[0])
                self.sjoints.append(ax.plot([], [], [], "o", color="white", markersize=6,
                                            markeredgecolor=col, markeredgewidth=2)[0])
                self.leg_labels.append(ax.text(0, 0, 0, f"{j + 1}{i + 1}" if labels else "",
                                               fontsize=9, color=col, fontweight="bold"))
            for c in range(3):
                self.frames.append(ax.plot([], [], [], color=_AXIS_COLOURS[c],
                                           linewidth=2.0)[0])
                self.frame_labels.append(ax.text(0, 0, 0, f"{'xyz'[c]}{j + 1}" if labels else "",
                                                 color=_AXIS_COLOURS[c], fontsize=8))
        ax.set_xlim(-r, r)
        ax.set_ylim(-r, r)
        ax.set_zlim(0.0, top + 40.0)
        ax.set_box_aspect((2 * r, 2 * r, top + 40.0))
        ax.set_xlabel("X (mm)", fontsize=8)
        ax.set_ylabel("Y (mm)", fontsize=8)
        ax.set_zlabel("Z (mm)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.view_init(elev=16, azim=-62)
        self.update(poses, k)

    def update(self, poses: MachinePoses, k: int) -> None:
        for j in range(self.P):
            u, s = poses.u_centres[k, j], poses.s_centres[k, j]
            c = poses.centres[j]
            rot = poses.rotations[k, j]
            self.plates[j].set_verts([s])
            self.centres[j].set_data_3d([c[0]], [c[1]], [c[2]])
            for i in range(3):
                n = 3 * j + i
                self.legs[n].set_data_3d([u[i, 0], s[i, 0]], [u[i, 1], s[i, 1]],
                                         [u[i, 2], s[i, 2]])
                for art in (self.sliders[n], self.ujoints[n]):
                    art.set_data_3d([u[i, 0]], [u[i, 1]], [u[i, 2]])
                self.sjoints[n].set_data_3d([s[i, 0]], [s[i, 1]], [s[i, 2]])
                # Label beside the leg's midpoint, pushed away from the Z axis.
                mid = 0.5 * (u[i] + s[i])
                out = np.array([mid[0], mid[1], 0.0])
                out = 28.0 * out / max(np.linalg.norm(out), 1e-9)
                self.leg_labels[n].set_position_3d(mid + out)
            for a in range(3):
                tip = c + self.frame_len * rot[:, a]
                self.frames[3 * j + a].set_data_3d([c[0], tip[0]], [c[1], tip[1]],
                                                   [c[2], tip[2]])
                self.frame_labels[3 * j + a].set_position_3d(c + 1.18 * self.frame_len
                                                             * rot[:, a])
        self.shaft.set_data_3d([0.0, poses.centres[0, 0]], [0.0, poses.centres[0, 1]],
                               [0.0, poses.centres[0, 2]])


def _top_view(ax, machine: Machine, poses: MachinePoses, k: int = 0) -> None:
    """Top view (XY): base triangle, modules, legs, platforms and frames of pose k."""
    cols = poses.columns
    tri = np.vstack([cols, cols[:1]])
    ax.fill(tri[:, 0], tri[:, 1], color="0.9", zorder=0)
    ax.plot(tri[:, 0], tri[:, 1], color="0.5", linewidth=1.0, zorder=1)
    for i in range(3):
        x, y = cols[i]
        ax.plot(x, y, "s", color="0.25", markerfacecolor="0.6", markersize=12, zorder=3)
        d = np.array([x, y]) / max(math.hypot(x, y), 1e-9)
        up = d[1] >= -0.3
        ax.annotate(f"module {i + 1}", (x, y), xytext=(0, 11 if up else -11),
                    textcoords="offset points", ha="center", va="bottom" if up else "top",
                    fontsize=9, fontweight="bold")
    for j in reversed(range(machine.n_platforms)):
        col = _PLATFORM_COLOURS[j]
        u, s = poses.u_centres[k, j], poses.s_centres[k, j]
        ls = "-" if j == 0 else (0, (4, 3))
        plate = np.vstack([s, s[:1]])
        ax.fill(plate[:, 0], plate[:, 1], color=col, alpha=0.15 if j == 0 else 0.08,
                zorder=2)
        ax.plot(plate[:, 0], plate[:, 1], color=col, linestyle=ls, linewidth=1.5, zorder=2)
        for i in range(3):
            ax.plot([u[i, 0], s[i, 0]], [u[i, 1], s[i, 1]], color=col, linestyle=ls,
                    linewidth=2.5 if j == 0 else 1.5, zorder=4 if j == 0 else 3)
            ax.plot(s[i, 0], s[i, 1], "o", color="white", markeredgecolor=col,
                    markeredgewidth=2, markersize=6, zorder=5)
            ax.plot(u[i, 0], u[i, 1], "o", color=col, markeredgecolor="k", markersize=5,
                    zorder=5)
    # One label per leg pair (platform 2 lies under platform 1 in this view).
    for i in range(3):
        u, s = poses.u_centres[k, 0, i], poses.s_centres[k, 0, i]
        mid = 0.5 * (u[:2] + s[:2])
        d = u[:2] - s[:2]
        nrm = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-9)
        if nrm @ mid < 0:
            nrm = -nrm
        names = " / ".join(f"{j + 1}{i + 1}" for j in range(machine.n_platforms))
        ha = "left" if nrm[0] > 0.3 else ("right" if nrm[0] < -0.3 else "center")
        va = "bottom" if nrm[1] > 0.3 else ("top" if nrm[1] < -0.3 else "center")
        ax.annotate(names, mid, xytext=mid + 14 * nrm, ha=ha, va=va, fontsize=9,
                    color=_PLATFORM_COLOURS[0], fontweight="bold")
    c, rot = poses.centres[0], poses.rotations[k, 0]
    ln = 0.6 * machine.ra
    for a in range(2):
        ax.annotate("", xy=c[:2] + ln * rot[:2, a], xytext=c[:2],
                    arrowprops={"arrowstyle": "->", "color": _AXIS_COLOURS[a], "lw": 1.8})
        ax.text(*(c[:2] + 1.2 * ln * rot[:2, a]), f"{'xy'[a]}1", color=_AXIS_COLOURS[a],
                fontsize=8, ha="center", va="center")
    r = 1.4 * max(machine.rb, machine.ra + 20.0)
    # Base frame O: the origin is the Z axis; its X, Y directions as a compass in a corner.
    ax.plot(0, 0, "+", color="0.3", markersize=10, zorder=6)
    ax.annotate("O", (0, 0), xytext=(-6, -6), textcoords="offset points", ha="right",
                va="top", fontsize=8, color="0.3")
    corner = np.array([-0.85 * r, -0.85 * r])
    for a, name in enumerate("XY"):
        v = np.eye(2)[a] * 0.18 * r
        ax.annotate("", xy=corner + v, xytext=corner,
                    arrowprops={"arrowstyle": "->", "color": "0.3", "lw": 1.2})
        ax.text(*(corner + 1.3 * v), name, color="0.3", fontsize=8, ha="center", va="center")
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.set_xlabel("X (mm)")
    ax.set_ylabel("Y (mm)")
    ax.grid(True, alpha=0.3)
    ax.set_title("top view (XY); platform 2 (dashed) under platform 1", fontsize=10)


def _marker_legend(fig: Figure, machine: Machine) -> None:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker="s", color="0.25", markerfacecolor="0.6", linestyle="",
                      markersize=9, label="slider"),
               Line2D([], [], marker="o", color="0.5", markeredgecolor="k", linestyle="",
                      markersize=5, label="U joint"),
               Line2D([], [], marker="o", color="white", markeredgecolor="0.3", linestyle="",
                      markeredgewidth=2, markersize=6, label="S joint")]
    handles += [Line2D([], [], color=_PLATFORM_COLOURS[j], linewidth=2.5,
                       label=f"platform {j + 1}, legs {j + 1}1-{j + 1}3")
                for j in range(machine.n_platforms)]
    handles += [Line2D([], [], color=c, linewidth=2, label=f"{a} axis")
                for c, a in zip(_AXIS_COLOURS, "xyz", strict=True)]
    fig.legend(handles=handles, loc="lower left", fontsize=7, ncol=1, frameon=True,
               bbox_to_anchor=(0.005, 0.01))


def _pose_text(machine: Machine, poses: MachinePoses, k: int) -> str:
    parts = []
    for j in range(machine.n_platforms):
        a = np.rad2deg(poses.attitudes[k, j])
        parts.append(f"platform {j + 1} ({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}) deg")
    mods = ", ".join(f"{v:.1f}" for v in poses.modules[k])
    note = "" if poses.platform2_follows else (
        "\nplatform 2 drawn at platform 1's attitude: with errors this large it cannot "
        "follow the shared modules")
    return "; ".join(parts) + f"; modules L = ({mods}) mm{note}"


def _model_text(errors: ErrorParameters | None, exaggerate: float) -> str:
    if errors is None or not np.any(errors.values):
        return "nominal machine"
    if exaggerate == 1.0:
        return "model geometry (with its errors)"
    return f"model geometry, errors x {exaggerate:g}"


#: Figure formats :func:`draw_machine` writes, by the output's extension.
FIGURE_FORMATS = ("png", "pdf", "svg")


def check_figure_format(path: str | os.PathLike[str], option: str | None = None) -> str:
    """The format (png, pdf, svg) ``path``'s extension names; InputError for another one.

    ``-`` (standard output) and a name without an extension mean PNG.
    """
    suffix = Path(str(path)).suffix.lower().lstrip(".")
    if str(path) == "-" or suffix == "":
        return "png"
    if suffix not in FIGURE_FORMATS:
        where = f"{option} " if option else ""
        raise InputError(f"{where}{path}: cannot write a .{suffix} figure; give a name ending "
                         f"in {', '.join('.' + f for f in FIGURE_FORMATS)}")
    return suffix


def draw_machine(path: str | os.PathLike[str], machine: Machine, errors: ErrorParameters | None,
                 attitude: Sequence[float] | np.ndarray, *, exaggerate: float = 1.0,
                 title: str | None = None) -> None:
    """Write a PNG of the whole machine at one pose: a 3-D view and a top view.

    Parameters
    ----------
    path : path-like
        Output figure, written atomically in the format its extension names (.png,
        .pdf, .svg: :data:`FIGURE_FORMATS`; other extensions are refused);
        :data:`MACHINE_FIGSIZE` inches at
        :data:`hipcal.mpl.DPI` (1560 x 780 pixels).
    machine : Machine
    errors : ErrorParameters or None
        Error vector (mm, rad) of the geometry to draw; None = nominal.
    attitude : array-like, shape (3,)
        Platform-1 attitude (alpha, beta, gamma), rad. Platform 2 is placed by FK
        from the same module displacements.
    exaggerate : float
        Scale factor K >= 0 applied to ``errors`` before drawing.
    title : str, optional
        Figure title (default: what is drawn and the pose).

    Raises
    ------
    InputError
        Unreachable pose, bad ``exaggerate``, or the output folder does not exist.
    """
    fmt = check_figure_format(path)
    check_writable(path)
    att = np.asarray(attitude, dtype=float).reshape(1, 3)
    poses = machine_poses(machine, errors, att, exaggerate=exaggerate)
    fig = new_figure(MACHINE_FIGSIZE, DPI)
    ax3 = fig.add_axes((0.0, 0.05, 0.56, 0.84), projection="3d")
    _Machine3D(ax3, machine, poses)
    _marker_legend(fig, machine)
    ax2 = fig.add_axes((0.60, 0.09, 0.37, 0.78))
    _top_view(ax2, machine, poses)
    head = title or f"hipcal: {_model_text(errors, exaggerate)}"
    fig.suptitle(f"{head}\n{_pose_text(machine, poses, 0)}", fontsize=11)
    if fmt == "png":
        save_png(fig, path, DPI)
    else:
        buf = io.BytesIO()
        # No creation date in the file: the same drawing gives the same bytes.
        fig.savefig(buf, format=fmt, dpi=DPI, metadata={"CreationDate": None} if fmt == "pdf"
                    else {"Date": None})
        atomic_write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------------------
# animation


def animate(path: str | os.PathLike[str], machine: Machine, errors: ErrorParameters | None,
            t_s: np.ndarray, attitudes: np.ndarray, *, fps: float = 25.0,
            progress: Callable[[int, int], None] | None = None, exaggerate: float = 1.0,
            dpi: float = ANIMATION_DPI, title: str | None = None) -> int:
    """Write an animation of the machine moving through a trajectory, one frame per sample.

    The 3-D machine (as in :func:`draw_machine`) is drawn beside the platform
    attitude curves (deg) and module displacements (mm) against time, with a
    cursor at the current sample.

    Parameters
    ----------
    path : path-like
        ``.gif`` (matplotlib's Pillow writer) or ``.mp4`` (FFMpegWriter; needs
        ffmpeg). Written atomically. Frames are :data:`ANIMATION_FIGSIZE` inches
        at ``dpi`` (880 x 440 pixels by default).
    machine, errors :
        The geometry to draw (errors in mm, rad; None = nominal).
    t_s : array-like, shape (N,)
        Times of the samples, s: one frame each.
    attitudes : array-like, shape (N, 3)
        Platform-1 attitudes, rad.
    fps : float
        Frames per second of the file (real time when the samples are 1/fps apart).
    progress : callable(frame, total), optional
        Called after each frame is rendered, frame = 1..total.
    exaggerate : float
        Scale factor applied to ``errors``.
    dpi : float
        Resolution of the frames.
    title : str, optional

    Returns
    -------
    int
        The number of frames written.

    Raises
    ------
    InputError
        Unknown suffix, MP4 without ffmpeg, unreachable pose, bad fps, or the
        output folder does not exist.
    """
    from matplotlib import animation

    check_writable(path)
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError("the animation must be a .gif or .mp4 file", file=str(p))
    if not (math.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be > 0, got {fps!r}")
    if suffix == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise InputError("writing MP4 needs ffmpeg, which is not installed (apt-get install "
                             "ffmpeg); write a .gif instead", file=str(p))
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    att = check_attitudes(attitudes)
    if t.size != att.shape[0] or t.size == 0:
        raise InputError(f"{t.size} times for {att.shape[0]} attitudes")
    poses = machine_poses(machine, errors, att, exaggerate=exaggerate)
    n = len(poses)

    fig = new_figure(ANIMATION_FIGSIZE, dpi)
    ax3 = fig.add_axes((0.0, 0.06, 0.52, 0.84), projection="3d")   # room for the 3D ticks
    drawn = _Machine3D(ax3, machine, poses, 0)
    ax_att = fig.add_axes((0.61, 0.56, 0.37, 0.34))
    ax_mod = fig.add_axes((0.61, 0.10, 0.37, 0.34), sharex=ax_att)
    labels = (r"$\alpha$ (AA)", r"$\beta$ (IER)", r"$\gamma$ (FE)")
    deg = np.rad2deg(poses.attitudes[:, 0])
    for c in range(3):
        ax_att.plot(t, deg[:, c], label=labels[c])
    for i in range(3):
        ax_mod.plot(t, poses.modules[:, i], label=f"$L_{i + 1}$")
    ax_att.set_ylabel("platform 1 attitude (deg)", fontsize=8)
    ax_mod.set_ylabel("module displacement (mm)", fontsize=8)
    ax_mod.set_xlabel("time t (s)", fontsize=8)
    cursors = []
    dots = []
    for ax, data in ((ax_att, deg), (ax_mod, poses.modules)):
        ax.grid(True, alpha=0.4)
        ax.tick_params(labelsize=7)
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7, ncol=3,
                  frameon=False, borderaxespad=0.1)
        if n > 1:
            ax.set_xlim(t[0], t[-1])
        cursors.append(ax.axvline(t[0], color="k", linewidth=1.0))
        dots.append(ax.plot(np.full(3, t[0]), data[0], "o", color="k", markersize=3)[0])
    head = title or f"hipcal: {_model_text(errors, exaggerate)}"
    sup = fig.suptitle("", fontsize=9)

    # The temporary file carries the suffix, as the writers choose the format by it.
    with atomic_output(p, suffix=suffix) as tmp, writer.saving(fig, str(tmp), dpi):
        for k in range(n):
            drawn.update(poses, k)
            for cur, dot, data in zip(cursors, dots, (deg, poses.modules), strict=True):
                cur.set_xdata([t[k], t[k]])
                dot.set_data(np.full(3, t[k]), data[k])
            sup.set_text(f"{head}, t = {t[k]:.2f} s\n{_pose_text(machine, poses, k)}")
            writer.grab_frame()
            if progress is not None:
                progress(k + 1, n)
    return n
