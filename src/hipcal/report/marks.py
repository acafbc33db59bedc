"""Drawing helpers of the report's figures that keep matplotlib's artist count low (issue 13).

Matplotlib's cost in the report is per artist, not per pixel: a tick is five
artists built and laid out one by one, and an automatically placed title lays
out every tick label of its axes at each draw. :func:`title_at_top` fixes a title at
the top of its axes where nothing sits there; :func:`x_marks` draws repeated
tick marks, grid lines and block labels as single artists in the default tick
style, :func:`x_label_below` the x label under such labels, and :func:`y_marks`
a left y axis's ticks, labels and grid the same way, its label where matplotlib
puts it. The figures look the same (labels within a pixel of matplotlib's).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.axis import Axis

__all__ = ["title_at_top", "offset_text", "x_marks", "x_label_below", "y_marks"]


def title_at_top(ax: Axes, text: str, *twins: Axes, **kwargs: object) -> None:
    """Set the title of ``ax`` at the top of the axes, after its data are drawn.

    Matplotlib places a title clear of an offset text (``1e-7`` above the y
    axis) by laying out every tick label of the axes and its twins at each draw;
    the title is fixed at the top instead unless ``ax`` or a twin shows such a text.
    """
    shifted = any(offset_text(a.yaxis) for a in (ax, *twins))
    ax.set_title(text, y=None if shifted else 1.0, **kwargs)


def offset_text(axis: Axis) -> str:
    """The offset or scale text (``1e-7``, ``+6.1e2``) the axis will show, or ''."""
    fmt = axis.get_major_formatter()
    if not hasattr(fmt, "get_offset"):
        return ""
    fmt.set_locs(axis.get_majorticklocs())
    return fmt.get_offset()


def x_marks(ax: Axes, x: np.ndarray, labels: Sequence[str] | None = None, *,
             size: float = 3.5, grid: bool = False, **text: object) -> None:
    """Tick marks (and grid lines, labels) at ``x`` on the bottom of ``ax``, as single artists.

    A matplotlib tick is five artists built and laid out one by one: where the
    same marks repeat on many panels or a label names a block of bars, the marks
    are drawn as one marker line, the grid as one line collection, and the labels
    as plain texts, in the default tick style. Hides the x axis of ``ax`` (its
    limits still apply); call it with the final limits, once per size of marks.
    """
    from matplotlib.transforms import ScaledTranslation

    ax.xaxis.set_visible(False)
    x = np.asarray(x, dtype=float)
    tr = ax.get_xaxis_transform()
    ax.plot(x, np.zeros(x.size), transform=tr, linestyle="none", marker=3, markersize=size,
            markeredgewidth=0.8 if size >= 3.5 else 0.6, color="k", clip_on=False)
    if grid:
        ax.vlines(x, 0.0, 1.0, transform=tr, colors="#b0b0b0", linewidths=0.8, alpha=0.4,
                  zorder=1.5)
    if labels is not None:
        below = tr + ScaledTranslation(0.0, -(size + 3.5) / 72.0,
                                       ax.get_figure().dpi_scale_trans)
        for xi, label in zip(x, labels, strict=True):
            ax.text(xi, 0.0, label, transform=below, ha="center", va="top", **text)


def x_label_below(ax: Axes, text: str, *, size: float = 3.5) -> None:
    """The x-axis label ``text`` where matplotlib puts it, below tick labels drawn by
    :func:`x_marks` (whose axis is hidden, and its label with it): under the marks
    (``size``), the tick pad, one line of tick-label text and the label pad, in points."""
    import matplotlib as mpl
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import text_to_path
    from matplotlib.transforms import ScaledTranslation

    # A one-line label is as tall as "lp" (matplotlib's minimum line height).
    _, height, _ = text_to_path.get_text_width_height_descent(
        "lp", FontProperties(size=mpl.rcParams["xtick.labelsize"]), ismath=False)
    drop = size + mpl.rcParams["xtick.major.pad"] + height + ax.xaxis.labelpad
    ax.text(0.5, 0.0, text, transform=ax.transAxes + ScaledTranslation(
        0.0, -drop / 72.0, ax.get_figure().dpi_scale_trans), ha="center", va="top",
        fontsize=mpl.rcParams["axes.labelsize"], color=mpl.rcParams["axes.labelcolor"])


def y_marks(ax: Axes, *, grid_alpha: float | None = None) -> bool:
    """The left y axis's ticks, labels and grid lines as single artists and plain texts.

    The ticks the axis would draw (its locator and formatter, within its final
    limits, which are fixed here) are drawn as one marker line, the grid (when
    ``grid_alpha`` is given: drawn in the default grid style with that alpha) as one
    line collection and the labels as texts in the default tick style; the axis keeps
    its label, placed where matplotlib puts it (left of the widest tick label). A
    matplotlib tick is five artists built and laid out one by one: ~15 % of a figure
    with a few panels (issue 13). Call it last, once the data and limits are set.

    Returns False, leaving the axis as it is, where the plain texts would not show
    the same: a log axis, an offset or scale text (``1e-7``), math in the labels, or
    an axis on the right.
    """
    import matplotlib as mpl
    from matplotlib.font_manager import FontProperties
    from matplotlib.ticker import NullLocator
    from matplotlib.transforms import ScaledTranslation

    axis = ax.yaxis
    if (axis.get_scale() != "linear" or not axis.get_visible()
            or axis.get_label_position() != "left"):
        return False
    limits = ax.get_ylim()
    locs = np.asarray(axis.get_majorticklocs(), dtype=float)
    fmt = axis.get_major_formatter()
    labels = fmt.format_ticks(locs)         # decimals from all the locator's ticks
    if (hasattr(fmt, "get_offset") and fmt.get_offset()) or any("$" in s for s in labels):
        return False
    lo, hi = sorted(limits)
    tol = 1e-10 * max(hi - lo, 1e-300)      # matplotlib's own tolerance at the ends
    inside = (locs >= lo - tol) & (locs <= hi + tol)
    locs = locs[inside]
    labels = [s for s, i in zip(labels, inside, strict=True) if i]
    ax.set_ylim(limits)                     # fixed: the marks below must not move them
    axis.set_major_locator(NullLocator())
    rc = mpl.rcParams
    size, pad = rc["ytick.major.size"], rc["ytick.major.pad"]
    colour = rc["ytick.color"]
    label_colour = colour if rc["ytick.labelcolor"] == "inherit" else rc["ytick.labelcolor"]
    tr = ax.get_yaxis_transform()
    ax.plot(np.zeros(locs.size), locs, transform=tr, linestyle="none", marker=0,
            markersize=size, markeredgewidth=rc["ytick.major.width"], color=colour,
            clip_on=False)
    if grid_alpha is not None:
        ax.hlines(locs, 0.0, 1.0, transform=tr, colors=rc["grid.color"],
                  linewidths=rc["grid.linewidth"], alpha=grid_alpha, zorder=1.5)
    dpi_tr = ax.get_figure().dpi_scale_trans
    beside = tr + ScaledTranslation(-(size + pad) / 72.0, 0.0, dpi_tr)
    fontsize = rc["ytick.labelsize"]
    for y, s in zip(locs, labels, strict=True):
        ax.text(0.0, y, s, transform=beside, ha="right", va="center_baseline",
                fontsize=fontsize, color=label_colour)
    # The widest label as the figure's renderer lays it out (hinted, at the figure's
    # dpi: within a pixel of the dpi it is saved at), in points.
    fig = ax.get_figure()
    renderer = fig.canvas.get_renderer()
    prop = FontProperties(size=fontsize)
    width = max((renderer.get_text_width_height_descent(s, prop, ismath=False)[0]
                 for s in labels), default=0.0) * 72.0 / fig.dpi
    axis.set_label_coords(0.0, 0.5, transform=ax.transAxes + ScaledTranslation(
        -(size + pad + width + axis.labelpad) / 72.0, 0.0, dpi_tr))
    return True
