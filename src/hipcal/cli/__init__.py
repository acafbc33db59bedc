"""The ``hipcal`` command line (SPEC §11): parse, call the library, format.

``main(argv)`` returns the exit code: 0 on success, 2 on bad input (one line
``hipcal: error: <file>, row <n>, column <c>: <reason>`` on stderr), 3 when a
command would exceed a limit of the machine (``ik``, ``trajectory``, ``check``), 1 on
an internal error (set ``HIPCAL_DEBUG=1`` to see the traceback). Output files are
written atomically and only after every row succeeded, so a failed run leaves no
output and any earlier file untouched.

One module per group of sub-commands: :mod:`~hipcal.cli.kinematics` (ik, fk,
trajectory), :mod:`~hipcal.cli.calibrate` (calibrate, simulate, identifiability),
:mod:`~hipcal.cli.plan`, :mod:`~hipcal.cli.check` (check, show, animate); what they
share is in :mod:`~hipcal.cli.common`, including the one mapping of library words to
command-line words (parameter ``noise_deg`` -> flag ``--noise-deg``, pose ``k`` of an
array -> row ``k`` of the file); :mod:`~hipcal.cli.main` holds :data:`COMMANDS`.

Adding a sub-command
--------------------
Write two small functions in the module of its group, make its :class:`Command`, and
list it in :data:`COMMANDS` (:mod:`hipcal.cli.main`) by name, one-line help and
``"module:ATTRIBUTE"``: the module is imported only when the sub-command is parsed, so
that every other command starts without it (``COMMANDS.add(...)`` from outside the
package; a test checks that the listed help equals the Command's)::

    def _configure_show(p: argparse.ArgumentParser) -> None:
        add_model_options(p)            # --model / --machine, if the command needs a machine
        add_output_option(p)            # -o FILE, if it writes one table
        p.add_argument(...)             # state units (mm, deg) in every help text

    def _run_show(args: argparse.Namespace) -> int:
        model = load_model(args)        # the machine and error vector
        ...                             # call one library function; raise InputError on bad input
        write_output(args.output, header, columns)
        return 0

    SHOW = Command("show", "one-line help", DESCRIPTION, _configure_show, _run_show)

    # hipcal/cli/main.py
    ("show", "one-line help", "hipcal.cli.check:SHOW"),

Import what the command needs at the top of its module; what only one action needs
(matplotlib, scipy, the calibration) inside that action, so that ``--help`` stays fast.

No science here: anything beyond parsing and formatting belongs in the library, and
library errors carry ``option=`` / ``index=`` rather than text to rewrite.
"""

from __future__ import annotations

import importlib

from hipcal.cli.command import Command
from hipcal.cli.main import COMMANDS, main, run

__all__ = ["main", "run", "Command", "COMMANDS", "add_model_options", "add_output_option",
           "load_model", "write_output"]

# The helpers of hipcal.cli.common import numpy and the model: loaded at first use, so
# that `hipcal --help` does not (issue 13, cold start).
_FROM_COMMON = ("add_model_options", "add_output_option", "load_model", "write_output")


def __getattr__(name: str) -> object:
    if name in _FROM_COMMON:
        return getattr(importlib.import_module("hipcal.cli.common"), name)
    raise AttributeError(f"module 'hipcal.cli' has no attribute {name!r}")
