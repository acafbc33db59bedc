"""PNG figures of the report (SPEC §9): one function per figure, each writing a file.

Figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg
canvas, never through ``pyplot``, so nothing here touches global matplotlib
state and plotting works without a display. Each ``plot_*`` function takes
the output path first and the data in library units (mm, rad), converts to
file units (mm, deg) for the axes, and writes the PNG atomically
(:func:`hipcal.csvio.atomic_write_bytes`): a failure leaves any earlier file
untouched.

To add a figure: build it with :func:`_new_figure`, draw, and finish with
:func:`_save_png`.
"""

from __future__ import annotations

import io
import os

import numpy as np
from matplotlib.figure import Figure

from hipcal.csvio import atomic_write_bytes

__all__ = ["plot_trajectory", "DPI"]

#: Resolution of every PNG, dots per inch.
DPI = 120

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


def _new_figure(figsize: tuple[float, float]) -> Figure:
    """A figure with its own Agg canvas and constrained layout."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save_png(fig: Figure, path: str | os.PathLike[str]) -> None:
    """Render ``fig`` to PNG in memory, then write it to ``path`` atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    atomic_write_bytes(path, buf.getvalue())


def plot_trajectory(path: str | os.PathLike[str], t_s: np.ndarray, attitudes_rad: np.ndarray,
                    modules_mm: np.ndarray, title: str | None = None) -> None:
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

    Raises
    ------
    ValueError
        Arrays of the wrong shape.
    hipcal.errors.InputError
        The output folder does not exist.
    """
    t = _check_series("t_s", t_s, None, None)
    att = np.rad2deg(_check_series("attitudes_rad", attitudes_rad, t.size, 3))
    mod = _check_series("modules_mm", modules_mm, t.size, 3)

    fig = _new_figure((10.0, 4.0))
    ax_att, ax_mod = fig.subplots(1, 2)
    for k, label in enumerate(_ATTITUDE_LABELS):
        ax_att.plot(t, att[:, k], label=label)
    ax_att.set(xlabel="time t (s)", ylabel="attitude (deg)", title="(a) platform attitudes")
    for i in range(3):
        ax_mod.plot(t, mod[:, i], label=f"$L_{i + 1}$")
    ax_mod.set(xlabel="time t (s)", ylabel="module displacement (mm)",
               title="(b) module displacements")
    for ax in (ax_att, ax_mod):
        ax.grid(True, alpha=0.4)
        ax.legend(loc="best", fontsize="small")
        if t.size > 1:
            ax.set_xlim(t[0], t[-1])
    if title:
        fig.suptitle(title)
    _save_png(fig, path)
