"""Drawing helpers of the report's figures that keep matplotlib's artist count low (issue 13).

Matplotlib's cost in the report is per artist, not per pixel: a tick is five
artists built and laid out one by one, and an automatically placed title lays
out every tick label of its axes at each draw. :func:`title_at_top` fixes a title at
the top of its axes where nothing sits there; :func:`x_marks` draws repeated
tick marks, grid lines and block labels as single artists in the default tick
style.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.axis import Axis

__all__ = ["title_at_top", "offset_text", "x_marks", "x_label_below"]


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
