"""Tests of hipcal.report.marks: titles fixed at the top unless an offset text is there;
tick marks, grid lines and labels drawn as single artists in the tick style."""

from __future__ import annotations

import numpy as np

from hipcal.mpl import new_figure, png_bytes
from hipcal.report.marks import offset_text, title_at_top, x_label_below, x_marks, y_marks


def _axes(y: np.ndarray):
    fig = new_figure((4.0, 3.0))
    ax = fig.subplots()
    ax.plot(np.arange(y.size), y)
    return fig, ax


def test_title_fixed_at_the_top_without_offset_text():
    fig, ax = _axes(np.array([0.0, 1.0, 2.0]))
    assert offset_text(ax.yaxis) == ""
    title_at_top(ax, "plain")
    png_bytes(fig)
    assert ax.title.get_position()[1] == 1.0 and ax.get_title() == "plain"


def test_title_clears_an_offset_text():
    fig, ax = _axes(np.array([0.0, 1e-7, 2e-7]))
    assert offset_text(ax.yaxis) != ""                   # "1e-7" above the y axis
    title_at_top(ax, "a title long enough to reach the left corner of the axes, and more")
    png_bytes(fig)
    r = fig.canvas.get_renderer()
    title, off = ax.title.get_window_extent(r), ax.yaxis.offsetText.get_window_extent(r)
    assert title.y0 >= off.y1 - 0.5                      # placed above it, as matplotlib does
    # and a twin's offset text counts too
    fig, ax = _axes(np.array([0.0, 1.0, 2.0]))
    twin = ax.twinx()
    twin.plot([0, 1, 2], [0.0, 1e-8, 2e-8])
    title_at_top(ax, "a title long enough to reach the right corner of the axes, and more", twin)
    png_bytes(fig)
    assert ax.title.get_position()[1] > 1.0


def test_x_marks_are_single_artists():
    fig, ax = _axes(np.linspace(0.0, 1.0, 30))
    n_lines, n_texts = len(ax.lines), len(ax.texts)
    x_marks(ax, np.arange(30), size=2.0)
    x_marks(ax, np.array([0.0, 10.0, 20.0]), ["a", "b", "c"], rotation=90, fontsize=7)
    x_marks(ax, np.array([5.0, 15.0]), grid=True)
    assert not ax.xaxis.get_visible()
    assert len(ax.lines) == n_lines + 3                  # one marker line per call
    assert [t.get_text() for t in ax.texts[n_texts:]] == ["a", "b", "c"]
    assert len(ax.collections) == 1                      # the grid lines, one collection
    assert ax.lines[-2].get_marker() == 3 and ax.lines[-2].get_markersize() == 3.5
    # labels below the spine, clear of the marks: tick size + pad, as a tick label sits
    png_bytes(fig)
    r = fig.canvas.get_renderer()
    spine_y = ax.get_window_extent(r).y0
    for t in ax.texts[n_texts:]:
        assert t.get_window_extent(r).y1 <= spine_y - 3.5 / 72 * fig.dpi


def test_x_label_below_sits_where_matplotlib_puts_the_axis_label():
    # The same panel twice: matplotlib's ticks and x label, and x_marks + x_label_below;
    # the labels' tops agree within a pixel, the tick labels' too.
    locs = np.arange(0.0, 21.0, 1.0)
    extents = []
    for ours in (False, True):
        fig, ax = _axes(np.linspace(0.0, 20.0, 30))
        ax.set_xlim(-1.0, 21.0)
        ax.set_xticks(locs)
        ax.set_xlabel("group")
        if ours:
            x_marks(ax, locs, ax.xaxis.get_major_formatter().format_ticks(locs))
            x_label_below(ax, "group")
        png_bytes(fig)
        r = fig.canvas.get_renderer()
        if ours:
            label = ax.texts[-1].get_window_extent(r)
            ticks = [t.get_window_extent(r) for t in ax.texts[:-1]]
        else:
            label = ax.xaxis.label.get_window_extent(r)
            ticks = [t.get_window_extent(r) for t in ax.get_xticklabels()]
        extents.append((label.y1, label.x0, [t.y1 for t in ticks], [t.x0 for t in ticks]))
    (y_mpl, x_mpl, ty_mpl, tx_mpl), (y_ours, x_ours, ty_ours, tx_ours) = extents
    assert abs(y_ours - y_mpl) <= 1.0 and abs(x_ours - x_mpl) <= 1.0
    assert np.allclose(ty_ours, ty_mpl, atol=1.0) and np.allclose(tx_ours, tx_mpl, atol=1.0)


def test_y_marks_show_what_matplotlibs_ticks_show():
    # The same panel twice: matplotlib's y ticks, grid and label, and y_marks; the tick
    # labels are the same strings at the same places, the axis label where it was.
    extents = []
    for ours in (False, True):
        fig, ax = _axes(np.linspace(-1234.5, 980.0, 30))
        ax.set_ylabel("velocity (mm/s)")
        ax.grid(True, alpha=0.4)
        if ours:
            assert y_marks(ax, grid_alpha=0.4)
            assert len(ax.yaxis.get_majorticklocs()) == 0
        png_bytes(fig)
        r = fig.canvas.get_renderer()
        lo, hi = ax.get_ylim()
        texts = ax.texts if ours else [t for t, y in zip(ax.get_yticklabels(), ax.get_yticks(),
                                                         strict=True) if lo <= y <= hi]
        extents.append(([t.get_text() for t in texts],
                        [t.get_window_extent(r) for t in texts],
                        ax.yaxis.label.get_window_extent(r)))
    (s_mpl, t_mpl, l_mpl), (s_ours, t_ours, l_ours) = extents
    assert s_ours == s_mpl and len(s_ours) >= 4
    for a, b in zip(t_mpl, t_ours, strict=True):
        assert abs(a.x1 - b.x1) <= 1.0 and abs(a.y0 - b.y0) <= 1.0
    assert abs(l_ours.x1 - l_mpl.x1) <= 1.0 and abs(l_ours.y0 - l_mpl.y0) <= 1.0


def test_y_marks_leave_what_they_cannot_show():
    fig, ax = _axes(np.linspace(0.0, 1e-7, 30))          # an offset/scale text: 1e-7
    assert not y_marks(ax) and len(ax.yaxis.get_majorticklocs())
    fig, ax = _axes(np.logspace(0, 3, 30))
    ax.set_yscale("log")
    assert not y_marks(ax)
    fig, ax = _axes(np.linspace(0.0, 1.0, 30))
    assert not y_marks(ax.twinx())                        # labels on the right
