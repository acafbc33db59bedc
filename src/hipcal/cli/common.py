"""What every sub-command shares: options, model loading, output, limits, error wording.

The library names its parameters (``noise_deg``) and the poses of its arrays
(``pose 3``); the command line names flags (``--noise-deg``) and file rows
(``att.csv, row 3``). The mapping is here and nowhere else: :func:`flag` renders a
library option as its flag, :func:`at_rows` addresses a library error about pose
``index`` to row ``index + 1`` of the input file, and :func:`cli_message` is the
one line ``hipcal`` prints for any :class:`~hipcal.errors.InputError`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hipcal.csvio import Table, check_writable, write_table
from hipcal.errors import InputError
from hipcal.machine import Machine, machine_or_default
from hipcal.model import Model, read_model

if TYPE_CHECKING:
    from hipcal.compensate import Commands
    from hipcal.limits import CheckResult
    from hipcal.motion import Trajectory

__all__ = ["MODULE_COLUMNS", "ATTITUDE_COLUMNS", "EXIT_LIMIT", "Command", "Parser",
           "platform_columns", "add_model_options", "add_output_option", "add_platform_option",
           "add_gait_options",
           "load_model", "platform_arg", "write_output", "refuse_columns", "attitudes_from_table",
           "flag", "cli_message", "at_rows", "compensated_commands", "limits_check",
           "print_violations", "trajectory_period"]

#: Column names of SPEC §10.4.
MODULE_COLUMNS = ("L1_mm", "L2_mm", "L3_mm")
ATTITUDE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg")

#: Exit code of ``check`` (and of ``ik``, ``trajectory`` without --force) when a limit is
#: exceeded.
EXIT_LIMIT = 3


def platform_columns(j: int) -> tuple[str, str, str]:
    """``p{j}_alpha_deg, p{j}_beta_deg, p{j}_gamma_deg``."""
    return tuple(f"p{j}_{c}" for c in ATTITUDE_COLUMNS)


@dataclass(frozen=True)
class Command:
    """One sub-command: its name, help texts, option set-up and action."""

    name: str
    help: str
    description: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2), like every other hipcal error."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"hipcal: error: {message} (see '{self.prog} --help')\n")


# ----------------------------------------------------------------------------------------
# library errors in command-line words


def flag(option: str) -> str:
    """The flag of library parameter ``option``: ``noise_deg`` -> ``--noise-deg``.

    Every hipcal flag is its library parameter's name with dashes.
    """
    return "--" + option.replace("_", "-")


def cli_message(exc: InputError) -> str:
    """The one line ``hipcal: error:`` prints for ``exc``: its option named as the flag."""
    if exc.option is None:
        return exc.message
    return InputError(f"{flag(exc.option)} {exc.detail}", file=exc.file, row=exc.row,
                      column=exc.column, key=exc.key, index=exc.index, count=exc.count,
                      item=exc.item).message


def at_rows(exc: InputError, file: str) -> InputError:
    """A library error about the input array addressed to ``file``, whose rows it holds.

    Pose ``index`` (0-based) becomes row ``index + 1``, "(k poses failed)" becomes
    "(k rows failed)". An error that already names a file is returned as it is.
    """
    if exc.file is not None:
        return exc
    if exc.index is None:
        return InputError(exc.detail, file=file, row=exc.row, column=exc.column,
                          option=exc.option)
    more = f" ({exc.count} rows failed)" if exc.count is not None and exc.count > 1 else ""
    return InputError(exc.detail + more, file=file, row=exc.index + 1, column=exc.column,
                      option=exc.option)


# ----------------------------------------------------------------------------------------
# shared options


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


def add_platform_option(p: argparse.ArgumentParser, what: str) -> None:
    """``--platform 1|2|both``: the platform whose attitudes ``what``."""
    p.add_argument("--platform", choices=("1", "2", "both"), default="1",
                   help=f"platform whose attitudes {what} (default 1); 'both' = least "
                        "squares over both platforms (SPEC §7.6)")


def add_gait_options(p: argparse.ArgumentParser, *, rate: bool = True, cycles_note: str = "",
                     frequency_note: str = "") -> None:
    """``--rate-hz`` (unless ``rate`` is False), ``--cycles``, ``--frequency-hz``: how a gait
    law is sampled (:func:`hipcal.motion.trajectory`)."""
    if rate:
        p.add_argument("--rate-hz", type=float, default=100.0, metavar="HZ",
                       help="sample rate of a gait law in Hz (default %(default)g)")
    p.add_argument("--cycles", type=float, default=1.0, metavar="N",
                   help=f"number of gait cycles{cycles_note} (default %(default)g)")
    p.add_argument("--frequency-hz", type=float, default=1.0, metavar="HZ",
                   help=f"gait frequency in Hz (default %(default)g){frequency_note}")


def load_model(args: argparse.Namespace) -> Model:
    """The machine and error vector that ``--model`` / ``--machine`` select."""
    if args.model is not None and args.machine is not None:
        raise InputError("--machine cannot be combined with --model: the model file names its "
                         "machine (or means the bundled one)")
    if args.model is not None:
        return read_model(args.model)
    machine = machine_or_default(args.machine)
    return Model.nominal(machine)


def platform_arg(text: str, machine: Machine) -> int | str:
    """``--platform`` checked against the machine (an option error, not a file error)."""
    platform = "both" if text == "both" else int(text)
    if machine.n_platforms == 1 and platform != 1:
        raise InputError(f"--platform {text}: the machine has one platform (use --platform 1)")
    return platform


# ----------------------------------------------------------------------------------------
# tables in and out


def write_output(path: str, header: Sequence[str], columns: Sequence[Sequence[object]]) -> None:
    """Write one table (atomically for a file; ``-`` = standard output)."""
    check_writable(path)
    write_table(path, header, columns)


def refuse_columns(have: Sequence[str], adding: Sequence[str], file: str) -> None:
    """Refuse to add output columns the input already has."""
    clash = [c for c in adding if c in have]
    if clash:
        raise InputError(f"the input already has output column(s) {', '.join(clash)}; "
                         "remove or rename them", file=file)


def attitudes_from_table(table: Table, columns: Sequence[str]) -> np.ndarray:
    """Attitude columns (deg) of ``table`` as rad, shape (N, 3), |beta| < 90 deg checked."""
    deg = np.column_stack([table.column(c) for c in columns])
    big = np.flatnonzero(np.abs(deg[:, 1]) >= 90.0)
    if big.size:
        k = int(big[0])
        raise InputError(f"|beta| must be < 90 deg, got {table.text(columns[1])[k]}",
                         file=table.path, row=k + 1, column=columns[1])
    return np.deg2rad(deg)


# ----------------------------------------------------------------------------------------
# commands and limits (hipcal.compensate, hipcal.limits)


def compensated_commands(model: Model, attitudes: np.ndarray, platform: int | str, file: str,
                         attitudes2: np.ndarray | None = None) -> Commands:
    """:func:`hipcal.compensate.command_modules` for the model (modules (N, 3) mm and the
    attitudes they reach), errors addressed to the rows of ``file``; the other platform's
    miss goes to stderr.

    The limits (stroke included) are the caller's: :func:`hipcal.limits.check_poses` or
    :func:`hipcal.limits.check_trajectory`."""
    from hipcal.compensate import command_modules

    try:
        cmd = command_modules(model.machine, model.errors, attitudes, platform=platform,
                              attitudes2=attitudes2)
    except InputError as exc:
        raise at_rows(exc, file) from None
    _report_other_platform(cmd)
    return cmd


def _report_other_platform(cmd: Commands) -> None:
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


def trajectory_period(tr: Trajectory, args: argparse.Namespace) -> float | None:
    """Period of a gait law sampled over whole cycles (velocity wraps there), else None."""
    from hipcal.motion import GAIT_LAWS

    cycles = getattr(args, "cycles", 1.0)
    if tr.name in GAIT_LAWS and abs(cycles - round(cycles)) < 1e-9:
        return cycles / args.frequency_hz
    return None


def limits_check(model: Model, tr: Trajectory, args: argparse.Namespace,
                 modules: np.ndarray | None = None, reached: np.ndarray | None = None
                 ) -> CheckResult:
    """:func:`hipcal.limits.check_trajectory` of trajectory ``tr`` for the model."""
    from hipcal.limits import check_trajectory

    return check_trajectory(model.machine, model.errors, tr.t_s, tr.attitudes,
                            modules=modules, period_s=trajectory_period(tr, args),
                            reached=reached)


def print_violations(check: CheckResult, prefix: str = "") -> None:
    """One stderr line per exceeded limit: its first violation (time, sample, leg)."""
    for v in check.first_violations():
        n = check.margin(v.limit).exceeded
        more = f" [{n} cases]" if n > 1 else ""
        print(f"hipcal: {prefix}{v.message()}{more}", file=sys.stderr)
