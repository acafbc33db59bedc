"""``main(argv)`` and the table of sub-commands (SPEC §11).

A sub-command's module is imported only when that sub-command is parsed (issue 13,
cold start): ``hipcal --help`` lists the one-line helps of :data:`COMMANDS` without
importing any of them (nor numpy), and ``hipcal ik`` imports :mod:`hipcal.cli.kinematics`
and what it needs, not the calibration.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
import warnings

import hipcal
from hipcal.cli.command import CommandTable, Parser
from hipcal.errors import InputError, SolveError
from hipcal.outputs import interrupted_message

__all__ = ["main", "run", "COMMANDS"]

#: The sub-commands, in the order ``hipcal --help`` lists them: name -> Command, each
#: module imported at first look-up. A new one: ``COMMANDS.add(name, one-line help,
#: "module:ATTRIBUTE")`` (or assign a Command).
COMMANDS = CommandTable([
    ("ik", "attitudes (deg) -> module displacements (mm)", "hipcal.cli.kinematics:IK"),
    ("fk", "module displacements (mm) -> attitudes (deg)", "hipcal.cli.kinematics:FK"),
    ("trajectory", "module displacement curves (mm) of a gait or trajectory",
     "hipcal.cli.kinematics:TRAJECTORY"),
    ("calibrate", "calibrate from measured attitudes and write a report",
     "hipcal.cli.calibrate:CALIBRATE"),
    ("simulate", "simulate a measured dataset from a known machine",
     "hipcal.cli.calibrate:SIMULATE"),
    ("identifiability", "what a dataset or pose set can determine",
     "hipcal.cli.calibrate:IDENTIFIABILITY"),
    ("plan", "plan calibration poses and predict the accuracy they give",
     "hipcal.cli.plan:PLAN"),
    ("check", "check a trajectory against the machine's limits (exit 3 if exceeded)",
     "hipcal.cli.check:CHECK"),
    ("show", "draw the machine at a pose (PNG)", "hipcal.cli.check:SHOW"),
    ("animate", "animate the machine through a trajectory (GIF/MP4)",
     "hipcal.cli.check:ANIMATE"),
    ("adjust", "platform-2 slider shims so that both platforms follow one command",
     "hipcal.cli.adjust:ADJUST"),
    ("ingest", "turn raw transducer and IMU logs into a calibration dataset",
     "hipcal.cli.ingest:INGEST"),
])


class _SubParser(Parser):
    """A sub-command's parser: its options are added (its module imported) only when it
    is used, at the first parse or help."""

    command: str = ""
    configured: bool = False

    def _configure(self) -> None:
        if not self.configured and self.command:
            c = COMMANDS[self.command]
            self.description = c.description
            c.configure(self)
            self.configured = True

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[no-untyped-def]
        self._configure()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._configure()
        return super().format_help()


def _parser() -> argparse.ArgumentParser:
    p = Parser(prog="hipcal", formatter_class=argparse.RawDescriptionHelpFormatter,
               description="Kinematics, calibration and compensation of 2(3HUS+S) hip "
                           "simulators. Files use mm and deg.")
    p.add_argument("--version", action="version", version=f"hipcal {hipcal.__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True,
                           parser_class=_SubParser)
    for name in COMMANDS:
        sp = sub.add_parser(name, help=COMMANDS.help(name),
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        sp.command = name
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
    # The action: set by a test or tool on the sub-parser (set_defaults(_run=...)), else
    # the table's.
    action = getattr(args, "_run", None) or COMMANDS[args.command].run
    try:
        import numpy as np

        # numpy's RuntimeWarnings (overflow, invalid value) never appear beside the one
        # line of an error: bad values are refused by the input checks, and what remains
        # is reported through results (NaN, status), not warnings.
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            code = action(args)
        sys.stdout.flush()      # a closed pipe shows up here, not at interpreter exit
        return code
    except InputError as exc:
        print(f"hipcal: error: {_message(exc)}", file=sys.stderr)
        return 2
    except SolveError as exc:       # a solve that did not converge: not bad input
        print(f"hipcal: error: {_message(exc)}", file=sys.stderr)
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


def _message(exc: InputError) -> str:
    from hipcal.cli.common import cli_message

    return cli_message(exc)


def run() -> None:
    """Console-script entry point (kept for installs that name ``hipcal.cli:run``): the same
    as :func:`hipcal.entry.run`, signals handled from here on."""
    from hipcal.entry import run as entry_run

    entry_run()
