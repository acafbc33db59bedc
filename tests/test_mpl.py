"""Tests of hipcal.mpl: the report's fast PNG encoding has the pixels of matplotlib's PNG."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from hipcal.mpl import new_figure, png_bytes


def _pixels(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGBA"))


def _figure(facecolor: str = "white"):
    fig = new_figure((3.0, 2.0), 50)
    fig.set_facecolor(facecolor)
    ax = fig.subplots()
    ax.plot([0.0, 1.0, 2.0], [0.0, 1.0, 0.5], label=r"$\delta\beta$")
    ax.legend()
    return fig


def test_fast_png_has_the_pixels_of_matplotlibs_png():
    slow, fast = png_bytes(_figure(), 80), png_bytes(_figure(), 80, fast=True)
    assert fast[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(io.BytesIO(fast)) as im:
        assert im.mode == "RGB" and im.size == (240, 160)
    assert np.array_equal(_pixels(fast), _pixels(slow))
    # A transparent figure keeps its alpha channel.
    slow, fast = png_bytes(_figure("none"), 80), png_bytes(_figure("none"), 80, fast=True)
    with Image.open(io.BytesIO(fast)) as im:
        assert im.mode == "RGBA"
    assert np.array_equal(_pixels(fast), _pixels(slow))
    assert _pixels(slow)[..., 3].min() < 255

