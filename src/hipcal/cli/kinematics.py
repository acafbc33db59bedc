"""Sub-commands ``ik``, ``fk`` and ``trajectory``: attitudes <-> module displacements."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from hipcal.cli.common import (
    ATTITUDE_COLUMNS,
    EXIT_LIMIT,
    MODULE_COLUMNS,
    Command,
    add_gait_options,
    add_model_options,
    add_output_option,
    add_platform_option,
    at_rows,
    attitudes_from_table,
    check_io,
    check_samples,
    compensated_commands,
    limits_check,
    load_model,
    platform_arg,
    platform_columns,
    print_violations,
    refuse_columns,
    write_output,
)
from hipcal.csvio import read_table
from hipcal.errors import InputError

__all__ = ["IK", "FK", "TRAJECTORY"]

_IK_DESCRIPTION = """\
Module displacements (slider commands) that put a platform at given attitudes.

Input CSV (header required, columns in any order, extra columns carried through):
  --platform 1 or 2:  alpha_deg,beta_deg,gamma_deg      rotations about X, Y, Z in deg
  --platform both:    p1_alpha_deg,...,p2_gamma_deg     both platforms' targets in deg
Output: the input columns, then L1_mm,L2_mm,L3_mm, the module displacements in mm
(platform-1 slider positions; the platform-2 sliders sit at L - slider_spacing).
With --model the output is the compensated command (docs/calibration-guide.md).
"""


def _configure_ik(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", nargs="?", default="-", metavar="INPUT",
                   help="attitudes CSV in deg ('-' = standard input, the default)")
    add_platform_option(p, "the input gives")
    add_model_options(p)
    add_output_option(p)
    p.add_argument("--force", action="store_true",
                   help="write the commands even when a pose exceeds a joint limit (S-joint "
                        "rotation, U-joint deflection, stroke, conditioning); they are checked "
                        "as by 'hipcal check' (rows are poses, not a timed trajectory: "
                        "velocity and acceleration are not checked)")


def _run_ik(args: argparse.Namespace) -> int:
    from contextlib import nullcontext

    from hipcal.backend import compiled_kernels, default_backend
    from hipcal.cli.common import BLOCK, compensated_blocks, write_input_and_columns
    from hipcal.limits import check_poses, combine_checks

    check_io(args, {"-o": args.output}, {"INPUT": args.input})
    model = load_model(args)
    platform = platform_arg(args.platform, model.machine)
    table = read_table(args.input)
    if platform == "both":
        targets = (platform_columns(1), platform_columns(2))
    else:
        targets = (ATTITUDE_COLUMNS,)
    table.require([c for cols in targets for c in cols])
    refuse_columns(table.header, MODULE_COLUMNS, table.path)
    att = [attitudes_from_table(table, cols) for cols in targets]
    # Blocks of rows: commands and their limit check in bounded memory; the check's
    # margins, counts and first violations are the whole file's. The backend is the
    # whole input's (a last short block would otherwise run in numpy).
    checks, modules = [], []
    whole = compiled_kernels() if default_backend(len(att[0])) == "numba" else nullcontext()
    with whole:
        for k, cmd in compensated_blocks(model, att[0], platform, table.path,
                                         attitudes2=att[1] if len(att) > 1 else None,
                                         row_number=table.row_number, block=BLOCK):
            b = slice(k, k + BLOCK)
            checks.append(check_poses(model.machine, model.errors, att[0][b],
                                      modules=cmd.modules, reached=cmd.reached,
                                      joints=cmd.q, legs=cmd.legs,
                                      sample_offset=k).summary())
            modules.append(cmd.modules)
    check = combine_checks(checks)
    if not check.ok:
        print_violations(check, "warning: " if args.force else "", file=table.path)
        if not args.force:
            print(f"hipcal: {table.path}: refusing to write commands that exceed the machine's "
                  "limits (--force writes them anyway)", file=sys.stderr)
            return EXIT_LIMIT
    write_input_and_columns(args.output, table, MODULE_COLUMNS, list(np.concatenate(modules).T))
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
    from hipcal.cli.common import write_input_and_columns
    from hipcal.kinematics import forward_kinematics

    check_io(args, {"-o": args.output}, {"INPUT": args.input})
    model = load_model(args)
    table = read_table(args.input)
    table.require(MODULE_COLUMNS)
    platforms = range(1, model.machine.n_platforms + 1)
    added = [c for j in platforms for c in platform_columns(j)]
    refuse_columns(table.header, added, table.path)
    modules = np.column_stack([table.column(c) for c in MODULE_COLUMNS])
    columns = []
    guess = None
    for j in platforms:
        # The platforms share the modules and differ by their errors: the one solved last
        # starts the next closer than home's prediction (~20 % fewer iterations).
        fk = forward_kinematics(model.machine, model.errors, modules, platform=j, guess=guess)
        try:
            fk.raise_on_failure()
        except InputError as exc:
            _refuse_beyond_stroke(model.machine, modules, fk.status, table)
            raise at_rows(exc, table.path, table.row_number) from None
        columns += list(np.rad2deg(fk.attitudes).T)
        guess = fk.attitudes
    write_input_and_columns(args.output, table, added, columns)
    return 0


def _refuse_beyond_stroke(machine, modules: np.ndarray, status: np.ndarray, table) -> None:
    """A failed FK row whose displacement is outside the stroke: say so, not "did not
    converge"."""
    lo, hi = machine.limits.stroke_mm
    for k in np.flatnonzero(status != 0):
        out = np.flatnonzero((modules[k] < lo) | (modules[k] > hi))
        if out.size:
            c = MODULE_COLUMNS[int(out[0])]
            raise InputError(f"{table.text(c)[k]} mm is outside the stroke {lo:g}–{hi:g} mm "
                             "(limits.stroke_mm of the machine)", file=table.path,
                             row=table.row_number(int(k)), column=c)


_TRAJECTORY_DESCRIPTION = """\
Module displacement curves of a trajectory (the paper's Fig. 4).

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
    add_gait_options(p)
    add_platform_option(p, "follow the trajectory")
    p.add_argument("--force", action="store_true",
                   help="write the commands even if they exceed a limit of the machine "
                        "(warns on stderr)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="also write Fig. 4 (attitudes in deg and module displacements in mm "
                        "against time in s) as a PNG")
    add_model_options(p)
    add_output_option(p)


def _run_trajectory(args: argparse.Namespace) -> int:
    from hipcal.motion import GAIT_LAWS, trajectory

    check_io(args, {"-o": args.output, "--plot": args.plot},
             {} if args.trajectory in GAIT_LAWS else {"--trajectory": args.trajectory})
    check_samples(args, args.trajectory)
    model = load_model(args)
    platform = platform_arg(args.platform, model.machine)
    tr = trajectory(args.trajectory, rate_hz=args.rate_hz, cycles=args.cycles,
                    frequency_hz=args.frequency_hz)
    cmd = compensated_commands(model, tr.attitudes, platform, tr.name)
    modules = cmd.modules
    check = limits_check(model, tr, args, cmd)
    if not check.ok:
        print_violations(check, "warning: " if args.force else "")
        if not args.force:
            print("hipcal: refusing to write commands that exceed the machine's limits "
                  "(--force writes them anyway; 'hipcal check' prints the margins)",
                  file=sys.stderr)
            return EXIT_LIMIT
    att_deg = list(np.rad2deg(tr.attitudes).T)
    if platform == "both":
        att_header = [*platform_columns(1), *platform_columns(2)]
        att_deg = att_deg * 2
    else:
        att_header = list(ATTITUDE_COLUMNS)
    header = ["t_s", *MODULE_COLUMNS, *att_header]
    refuse_columns(header, list(tr.extra), tr.name)
    header += list(tr.extra)
    columns = [tr.t_s, *modules.T, *att_deg, *tr.extra.values()]
    if args.plot is not None:
        from hipcal.report.figures import plot_trajectory

        title = f"{tr.name}, platform {platform}" + (
            ", compensated" if args.model is not None else "")
        plot_trajectory(args.plot, tr.t_s, tr.attitudes, modules, title=title)
    write_output(args.output, header, columns)
    if args.output != "-":
        plot = f" and {args.plot}" if args.plot is not None else ""
        print(f"wrote {args.output}{plot}: {len(tr)} samples")
    return 0


IK = Command("ik", "attitudes (deg) -> module displacements (mm)", _IK_DESCRIPTION,
             _configure_ik, _run_ik)
FK = Command("fk", "module displacements (mm) -> attitudes (deg)", _FK_DESCRIPTION,
             _configure_fk, _run_fk)
TRAJECTORY = Command("trajectory", "module displacement curves (mm) of a gait or trajectory",
                     _TRAJECTORY_DESCRIPTION, _configure_trajectory, _run_trajectory)
