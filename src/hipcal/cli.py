"""The ``hipcal`` command line (SPEC §11): parse, call the library, format.

``main(argv)`` returns the exit code: 0 on success, 2 on bad input (one line
``hipcal: error: <file>, row <n>, column <c>: <reason>`` on stderr), 1 on an
internal error (set ``HIPCAL_DEBUG=1`` to see the traceback). Output files are
written atomically and only after every row succeeded, so a failed run leaves
no output and any earlier file untouched.

Adding a sub-command
--------------------
Write two small functions and add one line to :data:`COMMANDS`::

    def _configure_show(p: argparse.ArgumentParser) -> None:
        add_model_options(p)            # --model / --machine, if the command needs a machine
        add_output_option(p)            # -o FILE, if it writes one table
        p.add_argument(...)             # state units (mm, deg) in every help text

    def _run_show(args: argparse.Namespace) -> int:
        model = load_model(args)        # the machine and error vector
        ...                             # call one library function; raise InputError on bad input
        write_output(args.output, header, columns)
        return 0

    COMMANDS["show"] = Command("show", "one-line help", DESCRIPTION, _configure_show, _run_show)

No science here: anything beyond parsing and formatting belongs in the library.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

import hipcal
from hipcal.cli_calibrate import CALIBRATE, IDENTIFIABILITY, SIMULATE
from hipcal.cli_plan import PLAN
from hipcal.csvio import Table, check_writable, read_table, write_table
from hipcal.errors import InputError, SolveError
from hipcal.machine import Machine, machine_or_default
from hipcal.model import Model, read_model

if TYPE_CHECKING:
    from hipcal.limits import CheckResult
    from hipcal.motion import Trajectory

__all__ = ["main", "run", "Command", "COMMANDS", "add_model_options", "add_output_option",
           "load_model", "write_output"]

#: Column names of SPEC §10.4.
MODULE_COLUMNS = ("L1_mm", "L2_mm", "L3_mm")
ATTITUDE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg")


def _platform_columns(j: int) -> tuple[str, str, str]:
    return tuple(f"p{j}_{c}" for c in ATTITUDE_COLUMNS)


# ----------------------------------------------------------------------------------------
# shared options and helpers


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), like every other hipcal error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"hipcal: error: {message} (see '{self.prog} --help')\n")


def add_model_options(p: argparse.ArgumentParser) -> None:
    """``--model`` and ``--machine``: which machine the command works on."""
    g = p.add_argument_group("machine")
    g.add_argument("--model", metavar="MODEL.json",
                   help="calibrated model (SPEC §10.3: machine and errors in mm, deg); "
                        "default: the nominal machine")
    g.add_argument("--machine", metavar="M.toml",
                   help="machine file (SPEC §10.1: lengths in mm, angles in deg) for the "
                        "nominal machine; default: the bundled machine. Not with --model, "
                        "whose file names its machine")


def add_output_option(p: argparse.ArgumentParser) -> None:
    """``-o FILE``: where the output table goes (default standard output)."""
    p.add_argument("-o", "--output", metavar="FILE", default="-",
                   help="output CSV ('-' = standard output, the default); written only if "
                        "every row succeeds")


def _add_platform_option(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--platform", choices=("1", "2", "both"), default="1",
                   help=f"platform whose attitudes {what} (default 1); 'both' = least "
                        "squares over both platforms (SPEC §7.6)")


def load_model(args: argparse.Namespace) -> Model:
    """The machine and error vector that ``--model`` / ``--machine`` select."""
    if args.model is not None and args.machine is not None:
        raise InputError("--machine cannot be combined with --model: the model file names its "
                         "machine (or means the bundled one)")
    if args.model is not None:
        return read_model(args.model)
    machine = machine_or_default(args.machine)
    return Model.nominal(machine)


def _platform_arg(text: str, machine: Machine) -> int | str:
    """``--platform`` checked against the machine (an option error, not a file error)."""
    platform = "both" if text == "both" else int(text)
    if machine.n_platforms == 1 and platform != 1:
        raise InputError(f"--platform {text}: the machine has one platform (use --platform 1)")
    return platform


def write_output(path: str, header: Sequence[str], columns: Sequence[Sequence[object]]) -> None:
    """Write one table (atomically for a file; ``-`` = standard output)."""
    check_writable(path)
    write_table(path, header, columns)


def _refuse_columns(have: Sequence[str], adding: Sequence[str], file: str) -> None:
    clash = [c for c in adding if c in have]
    if clash:
        raise InputError(f"the input already has output column(s) {', '.join(clash)}; "
                         "remove or rename them", file=file)


def _attitudes(table: Table, columns: Sequence[str]) -> np.ndarray:
    """Attitude columns (deg) of ``table`` as rad, shape (N, 3), |beta| < 90 deg checked."""
    deg = np.column_stack([table.column(c) for c in columns])
    big = np.flatnonzero(np.abs(deg[:, 1]) >= 90.0)
    if big.size:
        k = int(big[0])
        raise InputError(f"|beta| must be < 90 deg, got {table.text(columns[1])[k]}",
                         file=table.path, row=k + 1, column=columns[1])
    return np.deg2rad(deg)


_POSE = re.compile(r"^(?:(?P<what>[^:]+): )?pose (?P<n>\d+)(?P<sep>:\s*|\s+)(?P<rest>.*)$",
                   re.DOTALL)


def _at_row(exc: InputError, file: str) -> InputError:
    """Re-address a library error about "pose k" to row k of ``file``."""
    if exc.file is not None:
        return exc
    m = _POSE.match(exc.reason)
    if m is None:
        return InputError(exc.reason, file=file, row=exc.row, column=exc.column)
    # "(k poses failed)" counts poses; kinematics also says it when one pose fails on 3 legs.
    rest = re.sub(r" \((\d+) poses failed\)",
                  lambda c: "" if c[1] == "1" else f" ({c[1]} rows failed)", m["rest"])
    if m["what"] and not m["sep"].startswith(":"):
        rest = f"{m['what']} {rest}"           # "attitudes: pose 3 is not finite"
    return InputError(rest, file=file, row=int(m["n"]), column=exc.column)


def _check_stroke(machine: Machine, modules: np.ndarray, file: str) -> None:
    """Reject a row whose module command lies outside the machine's stroke."""
    lo, hi = machine.limits.stroke_mm
    bad = np.argwhere((modules < lo) | (modules > hi))
    if bad.size:
        n, i = (int(x) for x in bad[0])
        rows = len({int(r) for r in bad[:, 0]})
        more = f" ({rows} rows failed)" if rows > 1 else ""
        raise InputError(f"module {i + 1} would need {modules[n, i]:.3f} mm, outside the stroke "
                         f"{lo:g}..{hi:g} mm (limits.stroke_mm of the machine){more}",
                         file=file, row=n + 1)


def _commands(model: Model, attitudes: np.ndarray, platform: int | str, file: str,
              attitudes2: np.ndarray | None = None, check_stroke: bool = True) -> np.ndarray:
    """Compensated module commands (N, 3) mm for the model, errors addressed to ``file``.

    ``check_stroke=False`` leaves the stroke to the caller (``trajectory`` checks every
    limit with :func:`hipcal.limits.check_trajectory`)."""
    from hipcal.compensate import command_modules

    try:
        cmd = command_modules(model.machine, model.errors, attitudes, platform=platform,
                              attitudes2=attitudes2)
    except InputError as exc:
        raise _at_row(exc, file) from None
    if check_stroke:
        _check_stroke(model.machine, cmd.modules, file)
    _report_other_platform(cmd)
    return cmd.modules


def _report_other_platform(cmd) -> None:
    """SPEC §7.6: say how far the platform that is not fully corrected will be off."""
    res = cmd.residual_deg()
    if res.shape[1] < 2 or not np.isfinite(res).any():
        return
    for j in range(res.shape[1]):
        if cmd.platform == j + 1 or not np.isfinite(res[:, j]).any():
            continue
        worst = np.nanmax(np.abs(res[:, j]), axis=0)
        if worst.max() < 1e-6:
            continue
        print(f"hipcal: note: with these commands platform {j + 1} is predicted to miss the "
              f"same attitudes by up to {worst[0]:.4f} / {worst[1]:.4f} / {worst[2]:.4f} deg "
              "(alpha / beta / gamma; SPEC §7.6)", file=sys.stderr)


# ----------------------------------------------------------------------------------------
# sub-commands

_IK_DESCRIPTION = """\
Module displacements (slider commands) that put a platform at given attitudes.

Input CSV (header required, columns in any order, extra columns carried through):
  --platform 1 or 2:  alpha_deg,beta_deg,gamma_deg      rotations about X, Y, Z in deg
  --platform both:    p1_alpha_deg,...,p2_gamma_deg     both platforms' targets in deg
Output: the input columns, then L1_mm,L2_mm,L3_mm, the module displacements in mm
(platform-1 slider positions; the platform-2 sliders sit at L - slider_spacing).
With --model the output is the compensated command (SPEC §7.6).
"""


def _configure_ik(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", nargs="?", default="-", metavar="INPUT",
                   help="attitudes CSV in deg ('-' = standard input, the default)")
    _add_platform_option(p, "the input gives")
    add_model_options(p)
    add_output_option(p)
    p.add_argument("--force", action="store_true",
                   help="write the commands even when a pose exceeds a joint limit (S-joint "
                        "rotation, U-joint deflection, stroke, conditioning); they are checked "
                        "as by 'hipcal check' (rows are poses, not a timed trajectory: "
                        "velocity and acceleration are not checked)")


def _run_ik(args: argparse.Namespace) -> int:
    model = load_model(args)
    platform = _platform_arg(args.platform, model.machine)
    table = read_table(args.input)
    if platform == "both":
        targets = (_platform_columns(1), _platform_columns(2))
    else:
        targets = (ATTITUDE_COLUMNS,)
    table.require([c for cols in targets for c in cols])
    _refuse_columns(table.header, MODULE_COLUMNS, table.path)
    att = [_attitudes(table, cols) for cols in targets]
    modules = _commands(model, att[0], platform, table.path,
                        attitudes2=att[1] if len(att) > 1 else None)
    check = _pose_limits_check(model, att[0], modules)
    if not check.ok:
        _print_violations(check, "warning: " if args.force else "")
        if not args.force:
            print(f"hipcal: {table.path}: refusing to write commands that exceed the machine's "
                  "limits (sample k = data row k; --force writes them anyway)", file=sys.stderr)
            return EXIT_LIMIT
    header = [*table.header, *MODULE_COLUMNS]
    columns = [table.text(h) for h in table.header] + list(modules.T)
    write_output(args.output, header, columns)
    return 0


_FK_DESCRIPTION = """\
Platform attitudes for given module displacements.

Input CSV (header required, columns in any order, extra columns carried through):
  L1_mm,L2_mm,L3_mm      module displacements in mm (platform-1 slider positions)
Output: the input columns, then p1_alpha_deg,p1_beta_deg,p1_gamma_deg (rotations
about X, Y, Z in deg) and, for a two-platform machine, p2_alpha_deg,...,p2_gamma_deg.
"""


def _configure_fk(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", nargs="?", default="-", metavar="INPUT",
                   help="module displacements CSV in mm ('-' = standard input, the default)")
    add_model_options(p)
    add_output_option(p)


def _run_fk(args: argparse.Namespace) -> int:
    from hipcal.kinematics import forward_kinematics

    model = load_model(args)
    table = read_table(args.input)
    table.require(MODULE_COLUMNS)
    platforms = range(1, model.machine.n_platforms + 1)
    added = [c for j in platforms for c in _platform_columns(j)]
    _refuse_columns(table.header, added, table.path)
    modules = np.column_stack([table.column(c) for c in MODULE_COLUMNS])
    columns = [table.text(h) for h in table.header]
    for j in platforms:
        fk = forward_kinematics(model.machine, model.errors, modules, platform=j)
        try:
            fk.raise_on_failure()
        except InputError as exc:
            raise _at_row(exc, table.path) from None
        columns += list(np.rad2deg(fk.attitudes).T)
    write_output(args.output, [*table.header, *added], columns)
    return 0


_TRAJECTORY_DESCRIPTION = """\
Module displacement curves of a trajectory (SPEC §6, the paper's Fig. 4).

--trajectory is a gait law (iso14242-paper: Eq. 22; paper-table-iv: the law of the
paper's Table IV) sampled at --rate-hz for --cycles cycles at --frequency-hz, or a
CSV t_s,alpha_deg,beta_deg,gamma_deg (s, deg; its rows give the times).
Output: t_s (s), L1_mm,L2_mm,L3_mm (module displacements, mm), then the commanded
attitudes in deg: alpha_deg,beta_deg,gamma_deg for --platform 1 or 2, or
p1_alpha_deg,...,p2_gamma_deg for both (the same attitude for both platforms),
then any extra columns of a trajectory CSV. With --model, compensated commands.

The commands are checked against the machine's limits first, as `hipcal check`
does (reachability, S- and U-joint angles, stroke, module velocity and
acceleration at --frequency-hz, conditioning; both platforms): commands that
exceed a limit are not written (exit 3, one line per exceeded limit on stderr)
unless --force is given, which writes them with a warning.
"""


def _configure_trajectory(p: argparse.ArgumentParser) -> None:
    from hipcal.motion import GAIT_LAWS

    p.add_argument("--trajectory", default=GAIT_LAWS[0], metavar="LAW|FILE",
                   help=f"gait law ({', '.join(GAIT_LAWS)}) or trajectory CSV "
                        "(t_s in s, attitudes in deg; '-' = standard input); "
                        "default %(default)s")
    p.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ",
                   help="sample rate of a gait law in Hz (default %(default)g)")
    p.add_argument("--cycles", type=float, default=1.0, metavar="N",
                   help="number of gait cycles (default %(default)g)")
    p.add_argument("--frequency-hz", type=float, default=1.0, metavar="HZ",
                   help="gait frequency in Hz (default %(default)g)")
    _add_platform_option(p, "follow the trajectory")
    p.add_argument("--force", action="store_true",
                   help="write the commands even if they exceed a limit of the machine "
                        "(warns on stderr)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="also write Fig. 4 (attitudes in deg and module displacements in mm "
                        "against time in s) as a PNG")
    add_model_options(p)
    add_output_option(p)


def _run_trajectory(args: argparse.Namespace) -> int:
    from hipcal.motion import trajectory

    model = load_model(args)
    platform = _platform_arg(args.platform, model.machine)
    tr = trajectory(args.trajectory, rate_hz=args.rate_hz, cycles=args.cycles,
                    frequency_hz=args.frequency_hz)
    modules = _commands(model, tr.attitudes, platform, tr.name, check_stroke=False)
    check = _limits_check(model, tr, args, modules=modules)
    if not check.ok:
        _print_violations(check, "warning: " if args.force else "")
        if not args.force:
            print("hipcal: refusing to write commands that exceed the machine's limits "
                  "(--force writes them anyway; 'hipcal check' prints the margins)",
                  file=sys.stderr)
            return EXIT_LIMIT
    att_deg = list(np.rad2deg(tr.attitudes).T)
    if platform == "both":
        att_header = [*_platform_columns(1), *_platform_columns(2)]
        att_deg = att_deg * 2
    else:
        att_header = list(ATTITUDE_COLUMNS)
    header = ["t_s", *MODULE_COLUMNS, *att_header]
    _refuse_columns(header, list(tr.extra), tr.name)
    header += list(tr.extra)
    columns = [tr.t_s, *modules.T, *att_deg, *tr.extra.values()]
    check_writable(args.output)
    if args.plot is not None:
        from hipcal.figures import plot_trajectory

        check_writable(args.plot)
        title = f"{tr.name}, platform {platform}" + (
            ", compensated" if args.model is not None else "")
        plot_trajectory(args.plot, tr.t_s, tr.attitudes, modules, title=title)
    write_output(args.output, header, columns)
    return 0

# ----------------------------------------------------------------------------------------
# check, show, animate (limits and drawings of the machine)

#: Exit code of ``check`` (and ``trajectory`` without --force) when a limit is exceeded.
EXIT_LIMIT = 3


def _trajectory_period(tr: Trajectory, args: argparse.Namespace) -> float | None:
    """Period of a gait law sampled over whole cycles (velocity wraps there), else None."""
    from hipcal.motion import GAIT_LAWS

    cycles = getattr(args, "cycles", 1.0)
    if tr.name in GAIT_LAWS and abs(cycles - round(cycles)) < 1e-9:
        return cycles / args.frequency_hz
    return None


def _limits_check(model: Model, tr: Trajectory, args: argparse.Namespace,
                  modules: np.ndarray | None = None) -> CheckResult:
    """:func:`hipcal.limits.check_trajectory` of trajectory ``tr`` for the model."""
    from hipcal.limits import check_trajectory

    return check_trajectory(model.machine, model.errors, tr.t_s, tr.attitudes,
                            modules=modules, period_s=_trajectory_period(tr, args))


def _pose_limits_check(model: Model, attitudes: np.ndarray, modules: np.ndarray
                       ) -> CheckResult:
    """Joint limits of independent poses (rows of ``hipcal ik``): every limit of
    :func:`hipcal.limits.check_trajectory` except velocity and acceleration, which need
    a timed trajectory."""
    from dataclasses import replace

    from hipcal.limits import check_trajectory

    machine = model.machine
    static = replace(machine, limits=replace(machine.limits, velocity_mm_s=None,
                                             acceleration_mm_s2=None))
    return check_trajectory(static, model.errors, np.arange(len(modules), dtype=float),
                            attitudes, modules=modules)


def _print_violations(check: CheckResult, prefix: str = "") -> None:
    """One stderr line per exceeded limit: its first violation (time, sample, leg)."""
    for v in check.first_violations():
        n = check.margin(v.limit).exceeded
        more = f" [{n} cases]" if n > 1 else ""
        print(f"hipcal: {prefix}{v.message()}{more}", file=sys.stderr)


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
    p.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ",
                   help="sample rate of a gait law in Hz (default %(default)g)")
    p.add_argument("--cycles", type=float, default=1.0, metavar="N",
                   help="number of gait cycles (default %(default)g)")
    p.add_argument("--frequency-hz", type=float, default=1.0, metavar="HZ",
                   help="gait frequency in Hz (default %(default)g): sets the module "
                        "velocities (mm/s) and accelerations (mm/s^2)")
    add_model_options(p)


def _run_check(args: argparse.Namespace) -> int:
    from hipcal.motion import GAIT_LAWS, trajectory

    if args.source is not None and args.trajectory is not None:
        raise InputError("give the trajectory either as TRAJECTORY or as --trajectory, "
                         "not both")
    source = args.source or args.trajectory or GAIT_LAWS[0]
    model = load_model(args)
    tr = trajectory(source, rate_hz=args.rate_hz, cycles=args.cycles,
                    frequency_hz=args.frequency_hz)
    check = _limits_check(model, tr, args)
    _print_violations(check)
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
modules 1-3 and legs 11-23 labelled (SPEC §2-§4). Lengths in mm.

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
                   help="output PNG (default %(default)s)")


def _run_show(args: argparse.Namespace) -> int:
    from hipcal.drawing import draw_machine

    model = load_model(args)
    attitude = _attitude_option(args.attitude)
    k = _exaggerate_option(args.exaggerate)
    check_writable(args.output)
    draw_machine(args.output, model.machine, model.errors, attitude, exaggerate=k)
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
    p.add_argument("--fps", type=float, default=25.0, metavar="N",
                   help="frames per second (default %(default)g)")
    p.add_argument("--cycles", type=float, default=1.0, metavar="N",
                   help="number of gait cycles of a gait law (default %(default)g)")
    p.add_argument("--frequency-hz", type=float, default=1.0, metavar="HZ",
                   help="gait frequency in Hz (default %(default)g)")
    p.add_argument("--exaggerate", type=float, default=1.0, metavar="K",
                   help="scale the model's errors by K before drawing (default %(default)g)")
    add_model_options(p)
    p.add_argument("-o", "--output", default="gait.gif", metavar="FILE.gif|FILE.mp4",
                   help="output animation (default %(default)s)")


def _frame_trajectory(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray]:
    """Frame times (s) and attitudes (rad) at 1/fps intervals of the trajectory."""
    from hipcal.motion import GAIT_LAWS, gait_attitudes, sample_times, trajectory

    fps = args.fps
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"--fps must be > 0, got {fps:g}")
    if args.trajectory in GAIT_LAWS:
        t = sample_times(fps, args.cycles, args.frequency_hz)
        return t, gait_attitudes(t, args.trajectory, args.frequency_hz)
    tr = trajectory(args.trajectory)
    span = tr.t_s[-1] - tr.t_s[0]
    n = int(np.floor(span * fps + 1e-9)) + 1
    if n > 100_000:
        raise InputError(f"{n} frames at --fps {fps:g}: too many", file=tr.name)
    t = tr.t_s[0] + np.arange(n) / fps
    att = np.column_stack([np.interp(t, tr.t_s, tr.attitudes[:, k]) for k in range(3)])
    return t, att


def _run_animate(args: argparse.Namespace) -> int:
    from hipcal.drawing import animate

    model = load_model(args)
    k = _exaggerate_option(args.exaggerate)
    t, att = _frame_trajectory(args)
    check_writable(args.output)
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
    return 0



@dataclass(frozen=True)
class Command:
    """One sub-command: its name, help texts, option set-up and action."""

    name: str
    help: str
    description: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


#: The sub-commands, in the order ``hipcal --help`` lists them.
COMMANDS: dict[str, Command] = {
    c.name: c for c in (
        Command("ik", "attitudes (deg) -> module displacements (mm)", _IK_DESCRIPTION,
                _configure_ik, _run_ik),
        Command("fk", "module displacements (mm) -> attitudes (deg)", _FK_DESCRIPTION,
                _configure_fk, _run_fk),
        Command("trajectory", "module displacement curves (mm) of a gait or trajectory",
                _TRAJECTORY_DESCRIPTION, _configure_trajectory, _run_trajectory),
        Command(*CALIBRATE),
        Command(*SIMULATE),
        Command(*IDENTIFIABILITY),
        Command(*PLAN),
        Command("check", "check a trajectory against the machine's limits (exit 3 if exceeded)",
                _CHECK_DESCRIPTION, _configure_check, _run_check),
        Command("show", "draw the machine at a pose (PNG)", _SHOW_DESCRIPTION,
                _configure_show, _run_show),
        Command("animate", "animate the machine through a trajectory (GIF/MP4)",
                _ANIMATE_DESCRIPTION, _configure_animate, _run_animate),
    )
}


# ----------------------------------------------------------------------------------------
# entry points


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hipcal", formatter_class=argparse.RawDescriptionHelpFormatter,
                description="Kinematics, calibration and compensation of 2(3HUS+S) hip "
                            "simulators. Files use mm and deg.")
    p.add_argument("--version", action="version", version=f"hipcal {hipcal.__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for c in COMMANDS.values():
        sp = sub.add_parser(c.name, help=c.help, description=c.description,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        c.configure(sp)
        sp.set_defaults(_run=c.run)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``hipcal`` with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:        # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        code = args._run(args)
        sys.stdout.flush()      # a closed pipe shows up here, not at interpreter exit
        return code
    except InputError as exc:
        print(f"hipcal: error: {exc.message}", file=sys.stderr)
        return 2
    except SolveError as exc:       # a solve that did not converge: not bad input
        print(f"hipcal: error: {exc.message}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # The reader went away (`hipcal trajectory | head`): stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:
        print("hipcal: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # the CLI edge: one line, the traceback only when debugging
        if os.environ.get("HIPCAL_DEBUG"):
            traceback.print_exc()
        text = " ".join(str(exc).split())
        print(f"hipcal: {type(exc).__name__}: {text} (internal error; please report)",
              file=sys.stderr)
        return 1


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
