"""Sub-commands ``check``, ``show`` and ``animate``: the machine's limits and drawings."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from hipcal.cli.common import (
    EXIT_LIMIT,
    Command,
    add_gait_options,
    add_model_options,
    check_io,
    check_samples,
    limits_check,
    load_model,
    positive_type,
    print_violations,
)
from hipcal.errors import InputError

__all__ = ["CHECK", "SHOW", "ANIMATE"]

#: Most frames ``animate`` draws from a trajectory CSV.
_MAX_FRAMES = 100_000

_CHECK_DESCRIPTION = """\
Check a trajectory against the machine's limits, sample by sample, before it runs.

TRAJECTORY (or --trajectory) is a gait law (iso14242-paper, paper-table-iv) sampled
at --rate-hz for --cycles cycles at --frequency-hz, or a CSV t_s,alpha_deg,beta_deg,
gamma_deg (s, deg). Module commands are the platform-1 IK with the model; platform 2
is checked at the attitude it reaches with the same module displacements.

Checked per sample (definitions in hipcal.limits):
  reachability        IK status of every leg; margin = lever reach margin (mm)
  S-joint rotation    lever direction (S->U, platform frame) against the socket axis
                      (limits.socket_axes, default the lever direction at the mean
                      attitude of iso14242-paper); <= s_joint_limit_deg (deg)
  U-joint deflection  lever direction (U->S, base frame) against its direction at
                      that mean attitude; <= limits.u_joint_limit_deg if set (deg);
                      the U angles theta1, theta2 are reported (deg)
  stroke              module displacement within limits.stroke_mm (mm)
  velocity, accel.    of the module displacement curves at the given times, against
                      limits.velocity_mm_s, limits.acceleration_mm_s2 if set
  conditioning        1/cond(dL/dtheta) per platform >= limits.min_condition_inverse
Prints a table of the worst margin of each limit, with the time (s) and leg where
it occurs. Exit 0 when every sample is within every limit; 3 when a limit is
exceeded (one line per exceeded limit on stderr, naming the first violating
sample's time, the leg and the limit; the table still goes to stdout); 2 on bad
input.
"""


def _configure_check(p: argparse.ArgumentParser) -> None:
    from hipcal.motion import GAIT_LAWS

    p.add_argument("source", nargs="?", default=None, metavar="TRAJECTORY",
                   help=f"gait law ({', '.join(GAIT_LAWS)}) or trajectory CSV (t_s in s, "
                        f"attitudes in deg); default {GAIT_LAWS[0]}")
    p.add_argument("--trajectory", default=None, metavar="LAW|FILE",
                   help="the same as TRAJECTORY (give one of them)")
    add_gait_options(p, frequency_note=": sets the module velocities (mm/s) and "
                                       "accelerations (mm/s^2)")
    add_model_options(p)


def _run_check(args: argparse.Namespace) -> int:
    from hipcal.motion import GAIT_LAWS, trajectory

    if args.source is not None and args.trajectory is not None:
        raise InputError("give the trajectory either as TRAJECTORY or as --trajectory, "
                         "not both")
    source = args.source or args.trajectory or GAIT_LAWS[0]
    check_io(args, {}, {} if source in GAIT_LAWS else {"TRAJECTORY": source})
    check_samples(args, source)
    model = load_model(args)
    tr = trajectory(source, rate_hz=args.rate_hz, cycles=args.cycles,
                    frequency_hz=args.frequency_hz)
    check = limits_check(model, tr, args)
    print_violations(check)
    verdict = "within all limits" if check.ok else "LIMITS EXCEEDED"
    print(f"# {tr.name}: {len(tr)} samples, {tr.t_s[0]:g}..{tr.t_s[-1]:g} s; "
          f"platforms {', '.join(str(j) for j in check.usage)}; {verdict}")
    sys.stdout.write(check.table())
    return 0 if check.ok else EXIT_LIMIT


def _attitude_option(text: str) -> np.ndarray:
    """``A,B,G`` in deg -> attitude (3,) rad, or InputError naming --attitude."""
    parts = text.split(",")
    try:
        deg = np.array([float(x) for x in parts])
    except ValueError:
        deg = np.array([])
    if deg.shape != (3,) or not np.all(np.isfinite(deg)):
        raise InputError(f"--attitude must be three numbers alpha,beta,gamma in deg, got "
                         f"{text!r}")
    if abs(deg[1]) >= 90.0:
        raise InputError(f"--attitude: |beta| must be < 90 deg, got {parts[1].strip()}")
    return np.deg2rad(deg)


def _exaggerate_option(k: float) -> float:
    if not (np.isfinite(k) and k >= 0):
        raise InputError(f"--exaggerate must be a number >= 0, got {k:g}")
    return float(k)


_SHOW_DESCRIPTION = """\
Draw the whole machine at one pose (PNG): a 3-D view and a top view (XY) of the
base, the three linear modules with both sliders, the six legs (U joint on the
slider to S joint on the platform), both platforms with their x, y, z frames,
modules 1-3 and legs 11-23 labelled (docs/formats.md, machine TOML). Lengths in mm.

With --model the drawing uses the identified geometry; --exaggerate K scales the
error vector by K first, so that errors of a few tenths of a mm become visible.
"""


def _configure_show(p: argparse.ArgumentParser) -> None:
    add_model_options(p)
    p.add_argument("--attitude", default="0,0,0", metavar="A,B,G",
                   help="platform-1 attitude alpha,beta,gamma in deg (rotations about X, Y, Z; "
                        "default %(default)s); write --attitude=-5,0,10 for a leading minus")
    p.add_argument("--exaggerate", type=float, default=1.0, metavar="K",
                   help="scale the model's errors (mm, deg) by K before drawing "
                        "(default %(default)g)")
    p.add_argument("-o", "--output", default="machine.png", metavar="FILE.png",
                   help="output figure: .png, .pdf or .svg, the format its extension names "
                        "(default %(default)s)")


def _run_show(args: argparse.Namespace) -> int:
    from hipcal.drawing import check_figure_format, draw_machine

    check_io(args, {"-o": args.output})
    check_figure_format(args.output, "-o")
    model = load_model(args)
    attitude = _attitude_option(args.attitude)
    k = _exaggerate_option(args.exaggerate)
    draw_machine(args.output, model.machine, model.errors, attitude, exaggerate=k)
    print(f"wrote {args.output}")
    return 0


_ANIMATE_DESCRIPTION = """\
Animate the machine through a trajectory (GIF, or MP4 when ffmpeg is installed),
beside the attitude curves (deg) and module displacements (mm) with a moving
cursor. Frames are taken every 1/--fps s of the trajectory's time, so the file
plays in real time: a gait law is sampled at --fps for --cycles cycles at
--frequency-hz, a trajectory CSV (t_s,alpha_deg,beta_deg,gamma_deg in s, deg) is
interpolated. Progress goes to stderr.
"""


def _configure_animate(p: argparse.ArgumentParser) -> None:
    from hipcal.motion import GAIT_LAWS

    p.add_argument("--trajectory", default=GAIT_LAWS[0], metavar="LAW|FILE",
                   help=f"gait law ({', '.join(GAIT_LAWS)}) or trajectory CSV (t_s in s, "
                        "attitudes in deg); default %(default)s")
    p.add_argument("--fps", type=positive_type(0.01, 100.0, " frames/s"), default=25.0,
                   metavar="HZ", help="frames per second, 0.01 to 100 (default %(default)g)")
    add_gait_options(p, rate=False, cycles_note=" of a gait law")
    p.add_argument("--exaggerate", type=float, default=1.0, metavar="K",
                   help="scale the model's errors by K before drawing (default %(default)g)")
    add_model_options(p)
    p.add_argument("-o", "--output", default="gait.gif", metavar="FILE.gif|FILE.mp4",
                   help="output animation (default %(default)s)")


def _frame_trajectory(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """Frame times (s) and attitudes (rad) at 1/fps intervals of the trajectory."""
    from hipcal.motion import (
        GAIT_LAWS,
        gait_attitudes,
        interpolate_attitudes,
        sample_times,
        trajectory,
    )

    fps = args.fps
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"--fps must be > 0, got {fps:g}")
    if args.trajectory in GAIT_LAWS:
        check_samples(args, args.trajectory, rate=fps, option="--fps")
        n = fps * abs(args.cycles) / args.frequency_hz if args.frequency_hz > 0 else 0
        if n > _MAX_FRAMES:
            raise InputError(f"--fps {fps:g}: {n:.3g} frames over {args.cycles:g} cycle(s); at "
                             f"most {_MAX_FRAMES:,} frames")
        t = sample_times(fps, args.cycles, args.frequency_hz)
        return t, gait_attitudes(t, args.trajectory, args.frequency_hz)
    tr = trajectory(args.trajectory)
    span = tr.t_s[-1] - tr.t_s[0]
    n = int(np.floor(span * fps + 1e-9)) + 1
    if n > _MAX_FRAMES:
        raise InputError(f"{n} frames at --fps {fps:g}: too many", file=tr.name)
    t = tr.t_s[0] + np.arange(n) / fps
    return t, interpolate_attitudes(tr, t)


def _run_animate(args: argparse.Namespace) -> int:
    from hipcal.drawing import animate
    from hipcal.motion import GAIT_LAWS

    check_io(args, {"-o": args.output},
             {} if args.trajectory in GAIT_LAWS else {"--trajectory": args.trajectory})
    model = load_model(args)
    k = _exaggerate_option(args.exaggerate)
    t, att = _frame_trajectory(args)
    tty = sys.stderr.isatty()

    def progress(frame: int, total: int) -> None:
        if tty:
            end = "\n" if frame == total else ""
            print(f"\rhipcal animate: frame {frame}/{total}", end=end, file=sys.stderr,
                  flush=True)
        elif frame == total or frame * 10 // total != (frame - 1) * 10 // total:
            print(f"hipcal animate: frame {frame}/{total}", file=sys.stderr, flush=True)

    animate(args.output, model.machine, model.errors, t, att, fps=args.fps, progress=progress,
            exaggerate=k)
    print(f"wrote {args.output}: {len(t)} frames")
    return 0


CHECK = Command("check", "check a trajectory against the machine's limits (exit 3 if exceeded)",
                _CHECK_DESCRIPTION, _configure_check, _run_check)
SHOW = Command("show", "draw the machine at a pose (PNG)", _SHOW_DESCRIPTION,
               _configure_show, _run_show)
ANIMATE = Command("animate", "animate the machine through a trajectory (GIF/MP4)",
                  _ANIMATE_DESCRIPTION, _configure_animate, _run_animate)
