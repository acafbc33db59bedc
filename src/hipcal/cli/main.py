"""``main(argv)`` and the table of sub-commands (SPEC §11)."""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings

import numpy as np

import hipcal
from hipcal.cli.adjust import ADJUST
from hipcal.cli.calibrate import CALIBRATE, IDENTIFIABILITY, SIMULATE
from hipcal.cli.check import ANIMATE, CHECK, SHOW
from hipcal.cli.common import Command, Parser, cli_message
from hipcal.cli.ingest import INGEST
from hipcal.cli.kinematics import FK, IK, TRAJECTORY
from hipcal.cli.plan import PLAN
from hipcal.errors import InputError, SolveError
from hipcal.outputs import interrupted_message

__all__ = ["main", "run", "COMMANDS"]

#: The sub-commands, in the order ``hipcal --help`` lists them.
COMMANDS: dict[str, Command] = {
    c.name: c for c in (IK, FK, TRAJECTORY, CALIBRATE, SIMULATE, IDENTIFIABILITY, PLAN, CHECK,
                        SHOW, ANIMATE, ADJUST, INGEST)
}


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="hipcal", formatter_class=argparse.RawDescriptionHelpFormatter,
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
        parser = _parser()
        args, extra = parser.parse_known_args(argv)
        if extra:
            # Reported by the sub-command's parser: it knows the options to suggest
            # ("did you mean --noise-deg?") and its --help is the one to read.
            sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
            sub.choices[args.command].error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:        # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    try:
        # numpy's RuntimeWarnings (overflow, invalid value) never appear beside the one
        # line of an error: bad values are refused by the input checks, and what remains
        # is reported through results (NaN, status), not warnings.
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            code = args._run(args)
        sys.stdout.flush()      # a closed pipe shows up here, not at interpreter exit
        return code
    except InputError as exc:
        print(f"hipcal: error: {cli_message(exc)}", file=sys.stderr)
        return 2
    except SolveError as exc:       # a solve that did not converge: not bad input
        print(f"hipcal: error: {cli_message(exc)}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # The reader went away (`hipcal trajectory | head`): stop quietly.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except KeyboardInterrupt as exc:    # SIGINT, or SIGTERM under hipcal.entry
        print(interrupted_message(exc), file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    except Exception as exc:  # the CLI edge: one line, the traceback only when debugging
        if os.environ.get("HIPCAL_DEBUG"):
            traceback.print_exc()
        text = " ".join(str(exc).split())
        print(f"hipcal: {type(exc).__name__}: {text} (internal error; please report)",
              file=sys.stderr)
        return 1


def run() -> None:
    """Console-script entry point (kept for installs that name ``hipcal.cli:run``): the same
    as :func:`hipcal.entry.run`, signals handled from here on."""
    from hipcal.entry import run as entry_run

    entry_run()
