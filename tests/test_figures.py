"""Tests of hipcal.figures: figures render offscreen to the expected size."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from hipcal.errors import InputError
from hipcal.mpl import DPI
from hipcal.report.figures import plot_trajectory


def _series(n: int = 50):
    t = np.arange(n) / n
    att = np.deg2rad(np.column_stack([5 * np.cos(2 * np.pi * t), -4 + 0 * t,
                                      20 * np.sin(2 * np.pi * t)]))
    mod = 611.0 + np.column_stack([30 * np.cos(2 * np.pi * t + k) for k in range(3)])
    return t, att, mod


def test_plot_trajectory_size(tmp_path):
    path = tmp_path / "fig4.png"
    plot_trajectory(path, *_series(), title="test")
    img = imread(path)
    assert img.shape == (4 * DPI, 10 * DPI, 4)
    assert img[..., :3].std() > 0.01
    assert [p.name for p in tmp_path.iterdir()] == ["fig4.png"]


def test_plot_trajectory_single_sample(tmp_path):
    t, att, mod = _series(1)
    plot_trajectory(tmp_path / "one.png", t, att, mod)
    assert imread(tmp_path / "one.png").shape[:2] == (480, 1200)


def test_plot_trajectory_replaces_atomically(tmp_path):
    path = tmp_path / "f.png"
    path.write_bytes(b"old")
    plot_trajectory(path, *_series())
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("which, bad, match", [
    (1, np.zeros((50, 2)), r"attitudes_rad: expected shape \(50, 3\), got \(50, 2\)"),
    (2, np.zeros((49, 3)), r"modules_mm: expected shape \(50, 3\), got \(49, 3\)"),
    (0, np.zeros((50, 1)), r"t_s: expected shape \(N,\), got \(50, 1\)"),
])
def test_plot_trajectory_checks_shapes(tmp_path, which, bad, match):
    args = list(_series())
    args[which] = bad
    with pytest.raises(ValueError, match=match):
        plot_trajectory(tmp_path / "x.png", *args)
    assert not (tmp_path / "x.png").exists()


def test_plot_trajectory_missing_folder(tmp_path):
    with pytest.raises(InputError, match="folder does not exist"):
        plot_trajectory(tmp_path / "no" / "x.png", *_series())


def test_no_pyplot_state(tmp_path):
    import sys

    plot_trajectory(tmp_path / "f.png", *_series())
    if "matplotlib.pyplot" in sys.modules:       # imported by another test: no figures left
        import matplotlib.pyplot as plt

        assert plt.get_fignums() == []
