"""The console-script entry point: signals handled from the first instant.

``hipcal`` spends its first second importing numpy, scipy and numba; a Ctrl-C then
used to print a traceback. :func:`run` installs the SIGINT/SIGTERM handlers of
:func:`hipcal.outputs.catch_signals` *before* importing the CLI, so an interruption
at any moment prints one line and exits 130 (SIGINT) or 143 (SIGTERM), and the
files being written are cleaned up (:mod:`hipcal.outputs`).

Meant as ``[project.scripts] hipcal = "hipcal.entry:run"``.
"""

from __future__ import annotations

import os
import signal
import sys

from hipcal.outputs import Interrupted, catch_signals, interrupted_message

__all__ = ["run", "main"]


def main(argv: list[str] | None = None) -> int:
    """Run the CLI with ``argv``; return the exit code (interruptions included)."""
    received: list[int] = []
    try:
        with catch_signals():
            # Remember which signal came: a CLI that catches KeyboardInterrupt itself
            # returns 130 even for SIGTERM.
            def note(signum: int, frame: object) -> None:
                received.append(signum)
                raise Interrupted(signum)

            for s in (signal.SIGINT, signal.SIGTERM):
                signal.signal(s, note)
            from hipcal.cli import main as cli_main

            code = cli_main(argv)
    except KeyboardInterrupt as exc:
        print(interrupted_message(exc), file=sys.stderr)
        code = getattr(exc, "exit_code", 130)
    except Exception as exc:
        # A signal inside a C-extension import (numpy) surfaces as an ImportError: it was
        # still the interruption, not a broken install.
        if not received:
            raise
        print(interrupted_message(Interrupted(received[-1])), file=sys.stderr)
        code = 128 + received[-1]
        del exc
    if received and code == 130:
        code = 128 + received[-1]
    return code


def _numpy_environment(environ: dict[str, str] | None = None) -> None:
    """Settings numpy reads at its import, unless the user set them.

    ``NUMPY_MADVISE_HUGEPAGE=0``: numpy asks for transparent huge pages for every array
    of 4 MB or more; on the 2-core VM the benchmarks run on, their first touch cost
    0.2-0.7 s of kernel time per large ``ik`` / ``fk`` (sys time 0.65-0.75 s against 0.2 s
    on 10^6 poses, 0.16-0.47 s against 0.09-0.13 s for ``fk`` on 10^5 rows) for nothing
    measurable in return. A lab whose machine gains from them sets it to 1.
    """
    env = os.environ if environ is None else environ
    env.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


def run() -> None:
    """Console-script entry point.

    Once the command has returned, the process leaves without the interpreter's
    teardown (freeing numba's, scipy's and numpy's modules one by one: 0.1-0.2 s of
    CPU after a ``calibrate``, issue 13): what it printed is flushed and the log
    handlers are closed first. A flush that fails (a closed pipe) takes the ordinary
    exit, which reports it; an exception (a bug) its traceback, as before.
    """
    _numpy_environment()                     # before anything imports numpy
    code = main()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        sys.exit(code)
    logging = sys.modules.get("logging")     # its handlers, if the command used any
    if logging is not None:
        logging.shutdown()
    os._exit(code)


if __name__ == "__main__":
    run()
