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
import itertools
import math
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

from hipcal.cli.command import Command, Parser
from hipcal.csvio import Table, check_writable, format_rows, write_table, write_text_blocks
from hipcal.errors import InputError
from hipcal.machine import Machine, machine_or_default
from hipcal.model import Model, read_model
from hipcal.outputs import OutputPlan, check_outputs

if TYPE_CHECKING:
    from hipcal.compensate import Commands
    from hipcal.limits import CheckResult
    from hipcal.motion import Trajectory

__all__ = ["MODULE_COLUMNS", "ATTITUDE_COLUMNS", "EXIT_LIMIT", "Command", "Parser",
           "platform_columns", "add_model_options", "add_output_option", "add_platform_option",
           "add_gait_options",
           "load_model", "platform_arg", "write_output", "refuse_columns", "attitudes_from_table",
           "flag", "cli_message", "at_rows", "compensated_commands", "limits_check",
           "print_violations", "trajectory_period", "check_io", "seed_type", "noise_type",
           "count_type", "positive_type", "check_samples", "MAX_SAMPLES", "compensated_blocks",
           "BLOCK"]

#: Most samples a gait law may be cut into (``--rate-hz`` x cycles / frequency): bounds
#: the memory and time of ``check``, ``trajectory`` and ``animate``.
MAX_SAMPLES = 1_000_000

#: Column names of SPEC §10.4.
MODULE_COLUMNS = ("L1_mm", "L2_mm", "L3_mm")
ATTITUDE_COLUMNS = ("alpha_deg", "beta_deg", "gamma_deg")

#: Exit code of ``check`` (and of ``ik``, ``trajectory`` without --force) when a limit is
#: exceeded.
EXIT_LIMIT = 3


def platform_columns(j: int) -> tuple[str, str, str]:
    """``p{j}_alpha_deg, p{j}_beta_deg, p{j}_gamma_deg``."""
    return tuple(f"p{j}_{c}" for c in ATTITUDE_COLUMNS)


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


def at_rows(exc: InputError, file: str,
            row_number: Callable[[int], int] | None = None) -> InputError:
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
    row = exc.index + 1 if row_number is None else row_number(exc.index)
    return InputError(exc.detail + more, file=file, row=row, column=exc.column,
                      option=exc.option)


# ----------------------------------------------------------------------------------------
# option types: refused at parse time, exit 2 with the option named


def seed_type(text: str) -> int:
    """``--seed``: an integer 0 <= seed < 2**63 (numpy SeedSequence refuses negatives)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2^63 - 1, got {text}")
    return v


def positive_type(low: float, high: float, unit: str = "") -> Callable[[str], float]:
    """A float option within [low, high] (finite, positive): rates, fps, noise."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and low <= v <= high):
            raise argparse.ArgumentTypeError(
                f"must be a number from {low:g} to {high:g}{unit}, got {text}")
        return v
    parse.__name__ = "number"
    return parse


#: ``--noise-deg`` of identifiability, calibrate and plan: an attitude std that is
#: positive, not denormal (1e-6 deg is far below any sensor) and below 10 deg.
noise_type = positive_type(1e-6, 10.0, " deg")


def count_type(low: int, high: int) -> Callable[[str], int]:
    """An integer option within [low, high] (iterations, counts)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= v <= high:
            raise argparse.ArgumentTypeError(f"must be an integer from {low} to {high}, "
                                             f"got {text}")
        return v
    parse.__name__ = "integer"
    return parse


def check_samples(args: argparse.Namespace, source: str, rate: float | None = None,
                  option: str = "--rate-hz") -> None:
    """Refuse a gait law sampled into more than :data:`MAX_SAMPLES` samples."""
    from hipcal.motion import GAIT_LAWS

    if source not in GAIT_LAWS:
        return
    rate = args.rate_hz if rate is None else rate
    cycles, freq = getattr(args, "cycles", 1.0), getattr(args, "frequency_hz", 1.0)
    if not (math.isfinite(cycles) and math.isfinite(freq) and freq > 0):
        return      # the library names these
    n = rate * abs(cycles) / freq
    if n > MAX_SAMPLES:
        raise InputError(f"{option} {rate:g} gives {n:.3g} samples over {cycles:g} cycle(s) at "
                         f"{freq:g} Hz; at most {MAX_SAMPLES:,} samples are allowed")


def check_io(args: argparse.Namespace, outputs: dict[str, object] | None = None,
             inputs: dict[str, object] | None = None,
             folders: dict[str, object] | None = None) -> OutputPlan:
    """:func:`hipcal.outputs.check_outputs` before computing; ``--model``/``--machine``
    (when the command has them) count as inputs."""
    ins = dict(inputs or {})
    for opt in ("model", "machine", "errors"):
        v = getattr(args, opt, None)
        if isinstance(v, str):
            ins[f"--{opt}"] = v
    return check_outputs(outputs or {}, ins, folders=folders or {})


# ----------------------------------------------------------------------------------------
# shared options


def add_model_options(p: argparse.ArgumentParser) -> None:
    """``--model`` and ``--machine``: which machine the command works on."""
    g = p.add_argument_group("machine")
    g.add_argument("--model", metavar="MODEL.json",
                   help="calibrated model (docs/formats.md: machine and errors in mm, deg); "
                        "default: the nominal machine")
    g.add_argument("--machine", metavar="M.toml",
                   help="machine file (docs/formats.md: lengths in mm, angles in deg) for the "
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
                        "squares over both platforms (docs/calibration-guide.md)")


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


def write_input_and_columns(path: str, table: Table, header: Sequence[str],
                            columns: Sequence[np.ndarray], block: int | None = None) -> None:
    """Write the input ``table``'s cells as they are, then the added float ``columns``
    (``header`` their names): the input's text copied line by line and the numbers
    formatted :data:`BLOCK` rows at a time; cell by cell (:func:`write_output`) where an
    input cell needs CSV quoting. The same bytes either way."""
    block = block or BLOCK
    full = [*table.header, *header]
    if not table.carries_text():
        write_output(path, full, [table.text(h) for h in table.header] + list(columns))
        return
    check_writable(path)
    # a generator: each block is formatted as the file takes it, never all at once; the
    # input's lines are a slice of its bytes (Table.row_block), no str per row
    write_text_blocks(path, itertools.chain(
        [",".join(full) + "\n"],
        (format_rows([c[k:k + block] for c in columns], prefix=table.row_block(k, k + block),
                     as_bytes=True) for k in range(0, len(table), block))))


def refuse_columns(have: Sequence[str], adding: Sequence[str], file: str) -> None:
    """Refuse to add output columns the input already has."""
    clash = [c for c in adding if c in have]
    if clash:
        raise InputError(f"the input already has output column(s) {', '.join(clash)}; "
                         "remove or rename them", file=file)


def attitudes_from_table(table: Table, columns: Sequence[str]) -> np.ndarray:
    """Attitude columns (deg) of ``table`` as rad, shape (N, 3), |beta| < 90 deg checked."""
    deg = table.columns(columns)          # one copy, (N, 3), converted in place
    big = np.flatnonzero(np.abs(deg[:, 1]) >= 90.0)
    if big.size:
        k = int(big[0])
        raise InputError(f"|beta| must be < 90 deg, got {table.cell(k, columns[1])}",
                         file=table.path, row=table.row_number(k), column=columns[1])
    return np.deg2rad(deg, out=deg)


# ----------------------------------------------------------------------------------------
# commands and limits (hipcal.compensate, hipcal.limits)


#: Poses per block of the compensated commands and their limit check in ``ik``: bounds
#: the memory of 10^6 poses (joints of both platforms: 2.3 KB per pose, plus the leg
#: geometry) without slowing the kernels. Each block's arrays stay below the 4 MB from
#: which numpy asks for transparent huge pages: with 65,536 rows their first touch cost
#: 0.2-0.7 s more kernel time in 3 runs of 4 on this VM (100k rows), none with 16,384.
BLOCK = 16_384


def compensated_commands(model: Model, attitudes: np.ndarray, platform: int | str, file: str,
                         attitudes2: np.ndarray | None = None,
                         row_number: Callable[[int], int] | None = None) -> Commands:
    """:func:`hipcal.compensate.command_modules` for the model (modules (N, 3) mm and the
    attitudes they reach), errors addressed to the rows of ``file``; the other platform's
    miss goes to stderr.

    The limits (stroke included) are the caller's: :func:`hipcal.limits.check_poses` or
    :func:`hipcal.limits.check_trajectory`."""
    ((_, cmd),) = compensated_blocks(model, attitudes, platform, file, attitudes2,
                                     row_number, block=max(1, len(attitudes)))
    return cmd


def compensated_blocks(model: Model, attitudes: np.ndarray, platform: int | str, file: str,
                       attitudes2: np.ndarray | None = None,
                       row_number: Callable[[int], int] | None = None, *,
                       block: int = BLOCK) -> Iterator[tuple[int, Commands]]:
    """:func:`compensated_commands` block by block: yields (first row index, commands of
    the rows from there, ``block`` at most), then prints the other platform's largest
    miss over all blocks. An unreachable row is reported as for the whole input: the
    first such row and how many rows failed in the whole file."""
    from hipcal.compensate import command_modules
    from hipcal.errors import SolveError

    worst = None
    n = len(attitudes)
    for k in range(0, n, block):
        b = slice(k, k + block)
        try:
            cmd = command_modules(model.machine, model.errors, attitudes[b], platform=platform,
                                  attitudes2=None if attitudes2 is None else attitudes2[b])
        except InputError as exc:
            raise at_rows(_whole_input_error(exc, model, attitudes, platform, attitudes2,
                                             k, block), file, row_number) from None
        except SolveError:
            if n <= block:
                raise
            # ("both" did not converge): the pose of the whole input's error
            command_modules(model.machine, model.errors, attitudes, platform=platform,
                            attitudes2=attitudes2)
            raise
        worst = cmd.worst_miss_deg() if worst is None else np.fmax(worst,
                                                                   cmd.worst_miss_deg())
        yield k, cmd
    if worst is not None:
        _report_other_platform(worst, platform)


def _whole_input_error(exc: InputError, model: Model, attitudes: np.ndarray,
                       platform: int | str, attitudes2: np.ndarray | None, start: int,
                       block: int) -> InputError:
    """The error :func:`hipcal.compensate.command_modules` raises for the whole input,
    from ``exc``, its error on the block at ``start`` (the first block that failed)."""
    from hipcal.compensate import command_modules
    from hipcal.kinematics import inverse_kinematics

    if start == 0 and len(attitudes) <= block:
        return exc
    if platform in (1, 2) and exc.index is not None:
        # The corrected platform's IK failed (its only error here): count the failed rows
        # of the blocks after this one with the same IK.
        more = 0
        for k in range(start + block, len(attitudes), block):
            ik = inverse_kinematics(model.machine, model.errors, attitudes[k:k + block],
                                    platform=platform)
            more += int((ik.status != 0).sum())
        return InputError(exc.detail, file=exc.file, row=exc.row, column=exc.column,
                          option=exc.option, index=start + exc.index,
                          count=(exc.count or 1) + more, item=exc.item)
    try:   # "both": the stages fail in order over the whole input; rare, so solve it whole
        command_modules(model.machine, model.errors, attitudes, platform=platform,
                        attitudes2=attitudes2)
    except InputError as whole:
        return whole
    return exc


def _report_other_platform(worst: np.ndarray, platform: int | str) -> None:
    """SPEC §7.6: say how far the platform that is not fully corrected will be off, from
    its largest miss per angle (P, 3) deg (:meth:`hipcal.compensate.Commands.worst_miss_deg`)."""
    if worst.shape[0] < 2:
        return
    for j in range(worst.shape[0]):
        if platform == j + 1 or not np.isfinite(worst[j]).any():
            continue
        w = worst[j]
        if w.max() < 1e-6:
            continue
        print(f"hipcal: note: with these commands platform {j + 1} is predicted to miss the "
              f"same attitudes by up to {w[0]:.4f} / {w[1]:.4f} / {w[2]:.4f} deg "
              "(alpha / beta / gamma; docs/calibration-guide.md)", file=sys.stderr)


def trajectory_period(tr: Trajectory, args: argparse.Namespace) -> float | None:
    """Period of a gait law sampled over whole cycles (velocity wraps there), else None."""
    from hipcal.motion import GAIT_LAWS

    cycles = getattr(args, "cycles", 1.0)
    if tr.name in GAIT_LAWS and abs(cycles - round(cycles)) < 1e-9:
        return cycles / args.frequency_hz
    return None


def limits_check(model: Model, tr: Trajectory, args: argparse.Namespace,
                 commands: Commands | None = None) -> CheckResult:
    """:func:`hipcal.limits.check_trajectory` of trajectory ``tr`` for the model, with the
    module commands ``commands`` if given (then their attitudes, joints and legs: no FK or
    IK is solved again), else those of platform 1's IK."""
    from hipcal.limits import check_trajectory
    from hipcal.motion import GAIT_LAWS

    c = commands
    try:
        return check_trajectory(model.machine, model.errors, tr.t_s, tr.attitudes,
                                period_s=trajectory_period(tr, args),
                                **({} if c is None else {"modules": c.modules,
                                                         "reached": c.reached,
                                                         "joints": c.q, "legs": c.legs}))
    except InputError as exc:
        if tr.name in GAIT_LAWS:
            raise
        raise at_rows(exc, tr.name) from None


def print_violations(check: CheckResult, prefix: str = "", file: str | None = None) -> None:
    """One stderr line per exceeded limit: its first violation (time, sample, leg).

    With ``file`` (untimed rows of an input file, ``ik``) the place is "FILE, row k"
    rather than a time and sample."""
    import re

    for v in check.first_violations():
        n = check.margin(v.limit).exceeded
        more = f" [{n} cases]" if n > 1 else ""
        text = v.message()
        if file is not None:
            text = re.sub(r"at t = \S+ s \(sample (\d+)\)", rf"at {file}, row \1", text)
        print(f"hipcal: {prefix}{text}{more}", file=sys.stderr)
