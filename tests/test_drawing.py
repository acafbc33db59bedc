"""Tests of hipcal.drawing and `hipcal show` / `hipcal animate`: offscreen (Agg) renders."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib import animation
from matplotlib.image import imread
from PIL import Image

from hipcal.cli import main
from hipcal.drawing import (
    ANIMATION_DPI,
    ANIMATION_FIGSIZE,
    MACHINE_FIGSIZE,
    animate,
    draw_machine,
    machine_poses,
)
from hipcal.errors import InputError
from hipcal.limits import check_trajectory, joint_usage
from hipcal.machine import default_machine
from hipcal.model import Model, write_model
from hipcal.motion import gait_attitudes, sample_times
from hipcal.mpl import DPI
from hipcal.params import ErrorParameters, prior_std
from hipcal.report.figures import JOINT_USAGE_FIGSIZE, plot_joint_usage

MACHINE_PX = (round(MACHINE_FIGSIZE[1] * DPI), round(MACHINE_FIGSIZE[0] * DPI))
FRAME_PX = (round(ANIMATION_FIGSIZE[0] * ANIMATION_DPI),
            round(ANIMATION_FIGSIZE[1] * ANIMATION_DPI))


def _errors(seed: int = 3) -> ErrorParameters:
    z = ErrorParameters.zeros(2)
    rng = np.random.default_rng(seed)
    return z.with_values(rng.normal(size=len(z.names)) * prior_std(default_machine()))


def _assert_png(path, shape):
    assert path.stat().st_size > 10_000
    img = imread(path)
    assert img.shape[:2] == shape
    assert img[..., :3].std() > 0.05                  # a drawing, not a blank canvas
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []


# ----------------------------------------------------------------------------------------
# geometry


def test_poses_connect_sliders_and_platforms():
    m = default_machine()
    att = gait_attitudes(np.arange(5) / 5)
    p = machine_poses(m, None, att)
    lever = np.linalg.norm(p.s_centres - p.u_centres, axis=-1)
    np.testing.assert_allclose(lever, m.l, atol=1e-9)
    # U joints ride on the module lines; platform-2 sliders sit s below platform 1's.
    np.testing.assert_allclose(p.u_centres[:, 0, :, 2], p.modules, atol=1e-9)
    np.testing.assert_allclose(p.u_centres[:, 1, :, 2], p.modules - m.slider_spacing,
                               atol=1e-9)
    np.testing.assert_allclose(p.u_centres[:, :, :, :2],
                               np.broadcast_to(p.columns, p.u_centres[..., :2].shape),
                               atol=1e-9)
    # S joints at r_a from their platform centre, in the platform plane.
    d = p.s_centres - p.centres[None, :, None, :]
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), m.ra, atol=1e-9)
    np.testing.assert_allclose(np.einsum("npab,npia->npib", p.rotations, d)[..., 2], 0.0,
                               atol=1e-9)
    np.testing.assert_allclose(p.attitudes[:, 1], att, atol=1e-9)


def test_exaggerate_scales_the_deviation():
    m = default_machine()
    err = _errors()
    att = np.deg2rad([[3.0, -5.0, 10.0]])
    nominal = machine_poses(m, None, att)

    def dev(k: float) -> np.ndarray:       # platform 1 sits at the attitude: linear in errors
        return machine_poses(m, err, att, exaggerate=k).s_centres[:, 0] - nominal.s_centres[
            :, 0]

    assert np.abs(dev(0.0)).max() < 1e-9
    assert 0.05 < np.abs(dev(1.0)).max() < 5.0
    np.testing.assert_allclose(dev(10.0), 10 * dev(1.0), atol=0.02 * 10 * np.abs(dev(1)).max())
    # Platform 2 follows the modules while it can; with errors x 20 it cannot.
    assert machine_poses(m, err, att).platform2_follows
    big = machine_poses(m, err, att, exaggerate=20.0)
    assert not big.platform2_follows
    np.testing.assert_allclose(big.attitudes[:, 1], att)
    with pytest.raises(InputError):        # never silently at the true scale
        machine_poses(m, err.with_values(20 * err.values), att)


def test_unreachable_pose_cannot_be_drawn(tmp_path):
    with pytest.raises(InputError, match="leg 1"):
        draw_machine(tmp_path / "m.png", default_machine(), None, np.deg2rad([0, 0, 90.0]))
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------------
# draw_machine, plot_joint_usage


def test_draw_machine_png(tmp_path):
    path = tmp_path / "m.png"
    draw_machine(path, default_machine(), None, np.zeros(3))
    _assert_png(path, MACHINE_PX)


def test_draw_machine_model_and_one_platform(tmp_path):
    draw_machine(tmp_path / "a.png", default_machine(), _errors(), np.deg2rad([5, -3, 20]),
                 exaggerate=20.0)
    _assert_png(tmp_path / "a.png", MACHINE_PX)
    one = default_machine().with_changes(h=(899.0,))
    draw_machine(tmp_path / "b.png", one, None, np.zeros(3))
    _assert_png(tmp_path / "b.png", MACHINE_PX)
    assert (tmp_path / "a.png").read_bytes() != (tmp_path / "b.png").read_bytes()


def test_plot_joint_usage_from_check_and_from_usage(tmp_path):
    m = default_machine()
    t = sample_times(50.0)
    att = gait_attitudes(t)
    plot_joint_usage(tmp_path / "c.png", check_trajectory(m, None, t, att, period_s=1.0),
                     title="check")
    px = (round(JOINT_USAGE_FIGSIZE[1] * DPI), round(JOINT_USAGE_FIGSIZE[0] * DPI))
    _assert_png(tmp_path / "c.png", px)
    u = joint_usage(m, None, att)
    plot_joint_usage(tmp_path / "u.png", u)
    plot_joint_usage(tmp_path / "u2.png", [u, joint_usage(m, None, att, platform=2)], t_s=t,
                     machine=m)
    _assert_png(tmp_path / "u.png", px)
    _assert_png(tmp_path / "u2.png", px)
    with pytest.raises(ValueError):
        plot_joint_usage(tmp_path / "x.png", u, t_s=t[:-1])


def test_joint_usage_time_axis_as_marks():
    # The six panels share one time axis: marks on every panel, the tick labels and the
    # x label under the lower row only, no matplotlib x ticks (each panel laid out the
    # tick labels of all six to place its label); the labels are the formatter's.
    from hipcal.report.figures import DRAW

    m = default_machine()
    t = sample_times(50.0)
    fig = DRAW["joint_usage"](check_trajectory(m, None, t, gait_attitudes(t), period_s=1.0))
    panels = fig.axes[:6]
    assert not any(ax.xaxis.get_visible() for ax in fig.axes)
    locs = panels[3].xaxis.get_majorticklocs()
    shown = panels[3].xaxis.get_major_formatter().format_ticks(locs)
    lo, hi = panels[3].get_xlim()
    want = [s for x, s in zip(locs, shown, strict=True) if lo <= x <= hi] + ["time t (s)"]
    for ax in panels[3:]:
        assert [x.get_text() for x in ax.texts][-len(want):] == want
    assert all(len(ax.collections) >= 1 for ax in panels)        # the x grid lines


def test_png_write_is_atomic(tmp_path):
    path = tmp_path / "m.png"
    path.write_bytes(b"old")
    with pytest.raises(InputError):
        draw_machine(path, default_machine(), None, np.deg2rad([0, 0, 90.0]))
    assert path.read_bytes() == b"old"
    with pytest.raises(InputError, match="folder does not exist"):
        draw_machine(tmp_path / "no" / "m.png", default_machine(), None, np.zeros(3))


# ----------------------------------------------------------------------------------------
# animate


def test_animate_gif_frames_size_and_progress(tmp_path):
    m = default_machine()
    t = sample_times(7.0)
    calls = []
    path = tmp_path / "g.gif"
    n = animate(path, m, None, t, gait_attitudes(t), fps=7.0,
                progress=lambda k, total: calls.append((k, total)))
    assert n == 7
    assert calls == [(k, 7) for k in range(1, 8)]
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.size == FRAME_PX
        assert im.n_frames == 7
        im.seek(3)
        assert np.asarray(im.convert("RGB")).std() > 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.gif"]


def test_animate_bad_output(tmp_path):
    m, t = default_machine(), np.arange(3) / 3
    att = gait_attitudes(t)
    with pytest.raises(InputError, match=".gif or .mp4"):
        animate(tmp_path / "g.avi", m, None, t, att)
    with pytest.raises(InputError, match="fps"):
        animate(tmp_path / "g.gif", m, None, t, att, fps=0.0)
    if not animation.FFMpegWriter.isAvailable():
        with pytest.raises(InputError, match="ffmpeg"):
            animate(tmp_path / "g.mp4", m, None, t, att)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not animation.FFMpegWriter.isAvailable(), reason="ffmpeg not installed")
def test_animate_mp4(tmp_path):
    t = np.arange(4) / 4
    animate(tmp_path / "g.mp4", default_machine(), None, t, gait_attitudes(t), fps=4)
    assert (tmp_path / "g.mp4").stat().st_size > 1000


# ----------------------------------------------------------------------------------------
# CLI


def test_cli_show(tmp_path, capsys):
    path = tmp_path / "machine.png"
    assert main(["show", "-o", str(path)]) == 0
    assert capsys.readouterr() == (f"wrote {path}\n", "")     # says what it wrote
    _assert_png(path, MACHINE_PX)
    model = tmp_path / "model.json"
    write_model(model, Model(default_machine(), _errors()))
    other = tmp_path / "model.png"
    assert main(["show", "--model", str(model), "--exaggerate", "10", "--attitude=-4,2,-15",
                 "-o", str(other)]) == 0
    _assert_png(other, MACHINE_PX)


@pytest.mark.parametrize("fmt, magic", [("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_cli_show_writes_the_format_the_extension_names(tmp_path, capsys, fmt, magic):
    """issue 10: `show -o m.pdf` wrote PNG bytes under a .pdf name."""
    path = tmp_path / f"m.{fmt}"
    assert main(["show", "-o", str(path)]) == 0
    assert path.read_bytes().startswith(magic)


def test_cli_show_refuses_an_unknown_format(tmp_path, capsys):
    path = tmp_path / "m.jpg"
    assert main(["show", "-o", str(path)]) == 2
    err = capsys.readouterr().err
    assert "cannot write a .jpg figure" in err and err.count("\n") == 1
    assert not path.exists()


@pytest.mark.parametrize("argv, text", [
    (["--attitude", "1,2"], "--attitude"),
    (["--attitude", "0,95,0"], "|beta|"),
    (["--attitude", "0,0,90"], "leg 1"),
    (["--exaggerate", "-1"], "--exaggerate"),
])
def test_cli_show_bad_input(tmp_path, capsys, argv, text):
    path = tmp_path / "m.png"
    assert main(["show", *argv, "-o", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and text in err
    assert not path.exists()


def test_cli_animate_gif(tmp_path, capsys):
    path = tmp_path / "gait.gif"
    assert main(["animate", "--fps", "6", "--frequency-hz", "1.5", "-o", str(path)]) == 0
    out, err = capsys.readouterr()
    assert out == f"wrote {path}: 4 frames\n"
    assert "frame 4/4" in err                          # 1 cycle at 1.5 Hz, 6 frames/s
    with Image.open(path) as im:
        assert im.n_frames == 4 and im.size == FRAME_PX
        assert im.info["duration"] == pytest.approx(1000 / 6, abs=10)   # GIF: 10 ms steps


def test_cli_animate_trajectory_file(tmp_path, capsys):
    t = np.arange(11) / 10                             # 0..1 s in 0.1 s steps
    deg = np.rad2deg(gait_attitudes(t))
    src = tmp_path / "t.csv"
    src.write_text("t_s,alpha_deg,beta_deg,gamma_deg\n" + "".join(
        f"{tk},{a},{b},{g}\n" for tk, (a, b, g) in zip(t, deg, strict=True)))
    path = tmp_path / "f.gif"
    assert main(["animate", "--trajectory", str(src), "--fps", "5", "-o", str(path)]) == 0
    with Image.open(path) as im:
        assert im.n_frames == 6                        # t = 0, 0.2, ..., 1.0 s
    capsys.readouterr()


def test_cli_animate_bad_output(tmp_path, capsys):
    assert main(["animate", "-o", str(tmp_path / "gait.png")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
    assert main(["animate", "--fps", "0", "-o", str(tmp_path / "g.gif")]) == 2
    assert "--fps" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_frame_count_rounding():
    """One cycle at 1 Hz and 25 frames/s is 25 frames (t = 0 ... 0.96 s)."""
    t = sample_times(25.0, 1.0, 1.0)
    assert t.size == 25 and math.isclose(t[-1], 0.96)
