"""Matplotlib without pyplot: figures on their own Agg canvas, PNGs written atomically.

Every figure of hipcal (the report's plots in :mod:`hipcal.report.figures`, the
machine drawings of :mod:`hipcal.drawing`) is a bare
:class:`matplotlib.figure.Figure` with its own Agg canvas, never made through
``pyplot``: nothing touches global matplotlib state and plotting works without
a display. A PNG is rendered in memory and then written atomically
(:func:`hipcal.csvio.atomic_write_bytes`), so a failure leaves any earlier file
untouched.

To add a figure: ``fig = new_figure(size)``, draw, ``save_png(fig, path)``
(or :func:`png_bytes` for the bytes). Matplotlib is imported at the first figure,
not with this module: a process that only sends figures to a worker
(:mod:`hipcal.report.workers`) never loads it.
"""

from __future__ import annotations

import io
import os
from typing import TYPE_CHECKING

from hipcal.csvio import atomic_write_bytes

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["DPI", "FAST_COMPRESS_LEVEL", "new_figure", "save_png", "png_bytes"]

#: Resolution of a PNG figure written on its own, dots per inch (the report's figures
#: are rendered at :data:`hipcal.report.figures.REPORT_DPI`).
DPI = 120


def new_figure(figsize: tuple[float, float], dpi: float = DPI, *,
               layout: str | None = None) -> Figure:
    """A figure with its own Agg canvas.

    Parameters
    ----------
    figsize : (float, float)
        Width and height, inches.
    dpi : float
        Resolution, dots per inch.
    layout : {"constrained", "tight"}, optional
        Layout engine; None places the axes where the caller puts them.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig: Figure, path: str | os.PathLike[str], dpi: float = DPI) -> None:
    """Render ``fig`` to PNG in memory at ``dpi``, then write it to ``path`` atomically.

    Raises
    ------
    hipcal.errors.InputError
        The output folder does not exist or is not writable.
    """
    atomic_write_bytes(path, png_bytes(fig, dpi))


#: zlib level of :func:`png_bytes` with ``fast=True``: on the report's figures level 2
#: encodes in half the time of matplotlib's default (6, with the alpha channel) and the
#: files come out smaller (RGB), 669 kB against 715 kB for the five (issue 13).
FAST_COMPRESS_LEVEL = 2


def png_bytes(fig: Figure, dpi: float = DPI, *, fast: bool = False) -> bytes:
    """``fig`` rendered to PNG at ``dpi``, in memory (the same bytes :func:`save_png` writes).

    With ``fast``, the same pixels are encoded without matplotlib's PNG writer: RGB
    where the image is opaque (every alpha 255, as a figure on its white face), at
    :data:`FAST_COMPRESS_LEVEL`, with no metadata chunk. The report's figures use it.
    """
    buf = io.BytesIO()
    if not fast:
        fig.savefig(buf, format="png", dpi=dpi)
        return buf.getvalue()
    import numpy as np
    from PIL import Image

    fig.savefig(buf, format="rgba", dpi=dpi)     # the pixels the PNG writer would get
    renderer = fig.canvas.renderer               # the one that drew at ``dpi``
    h, w = int(renderer.height), int(renderer.width)
    rgba = np.frombuffer(buf.getbuffer(), dtype=np.uint8).reshape(h, w, 4)
    opaque = bool((rgba[..., 3] == 255).all())
    image = Image.fromarray(np.ascontiguousarray(rgba[..., :3]) if opaque else rgba,
                            "RGB" if opaque else "RGBA")
    out = io.BytesIO()
    image.save(out, format="png", compress_level=FAST_COMPRESS_LEVEL)
    return out.getvalue()
