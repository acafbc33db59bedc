"""SIGINT and SIGTERM: turned into an exception, or held off for a few steps.

:func:`catch_signals` makes both raise :class:`Interrupted` (a KeyboardInterrupt
with ``exit_code`` 130 or 143), so that the ``except BaseException`` clean-ups of
:mod:`hipcal.outputs` run for SIGTERM too; :func:`deferred_signals` holds them while
a folder replacement is half done. The handlers are process state by nature; these
context managers always put the previous ones back.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

__all__ = ["Interrupted", "catch_signals", "deferred_signals", "interrupted_message"]

class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM received while :func:`catch_signals` is active.

    A subclass of KeyboardInterrupt, so code that cleans up on Ctrl-C cleans up on
    SIGTERM too. ``exit_code`` is 128 + signal number (130, 143).
    """

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(signal.Signals(signum).name)


_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _raise_interrupted(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def catch_signals() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted`.

    Use it around a command's whole run (the CLI's ``main``): files being written
    are then cleaned up by the ``except BaseException`` paths of this module, and
    the caller exits with ``exc.exit_code`` and :func:`interrupted_message`.
    Outside the main thread it does nothing.
    """
    with _handlers(_raise_interrupted):
        yield


@contextlib.contextmanager
def _handlers(handler: Callable[[int, object], None]) -> Iterator[bool]:
    """Install ``handler`` for SIGINT and SIGTERM in the block (main thread only; yields
    whether it did), then put the previous handlers back."""
    if not _main_thread():
        yield False
        return
    previous = {s: signal.getsignal(s) for s in _SIGNALS}
    for s in _SIGNALS:
        signal.signal(s, handler)
    try:
        yield True
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def interrupted_message(exc: BaseException) -> str:
    """The one line printed for an interruption ("hipcal: interrupted (SIGTERM) ...")."""
    name = exc.args[0] if isinstance(exc, Interrupted) else "SIGINT"
    return f"hipcal: interrupted ({name}); nothing half-written was left"


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM until the block ends, then deliver them.

    For the few steps that must not stop half-way (the renames of a folder
    replacement, the removal of temporary files). The signal is re-raised with the
    handler that was in place before, so its usual effect (KeyboardInterrupt,
    :class:`Interrupted`, or termination) happens right after the block.
    """
    pending: list[int] = []

    def hold(signum: int, frame: object) -> None:
        pending.append(signum)

    with _handlers(hold):
        yield
    if pending:
        signal.raise_signal(pending[0])
