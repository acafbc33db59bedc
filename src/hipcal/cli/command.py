"""A sub-command (:class:`Command`), the parser with one-line errors, and the lazy table.

Kept free of numpy and of the library, so that ``hipcal --help`` and a usage error
start in a few tens of milliseconds (issue 13, cold start): :class:`CommandTable`
imports a sub-command's module only when that sub-command is parsed or run.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
from collections.abc import Callable, Iterable, Iterator, MutableMapping
from dataclasses import dataclass

__all__ = ["Command", "Parser", "CommandTable"]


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
        hint = _suggestion(self, message)
        self.exit(2, f"hipcal: error: {message}{hint} (see '{self.prog} --help')\n")


def _suggestion(parser: argparse.ArgumentParser, message: str) -> str:
    """"; did you mean --noise-deg?" for a mistyped option in argparse's ``message``."""
    if not message.startswith("unrecognized arguments:"):
        return ""
    known = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    for word in message.split(":", 1)[1].split():
        if word.startswith("-"):
            close = difflib.get_close_matches(word.split("=")[0], known, n=1, cutoff=0.6)
            if close:
                return f"; did you mean {close[0]}?"
    return ""


class CommandTable(MutableMapping[str, Command]):
    """Sub-command name -> :class:`Command`, each module imported at first look-up.

    Parameters
    ----------
    entries : iterable of (name, help, target)
        ``target`` is ``"package.module:ATTRIBUTE"``, the :class:`Command`; ``help``
        its one-line help, which ``hipcal --help`` lists without importing the module
        (a test checks that it equals the Command's). Order = the listing's order.

    Assigning a :class:`Command` (``table["name"] = cmd``) adds or replaces one
    directly; :meth:`add` adds one lazily.
    """

    def __init__(self, entries: Iterable[tuple[str, str, str]] = ()) -> None:
        self._lazy: dict[str, tuple[str, str]] = {}
        self._loaded: dict[str, Command] = {}
        self._order: list[str] = []
        for name, help_, target in entries:
            self.add(name, help_, target)

    def add(self, name: str, help: str, target: str) -> None:
        """List sub-command ``name`` (one-line ``help``), its Command at ``target``
        (``"module:ATTRIBUTE"``), imported when it is first needed."""
        if ":" not in target:
            raise ValueError(f"target must be 'module:ATTRIBUTE', got {target!r}")
        self._lazy[name] = (help, target)
        self._loaded.pop(name, None)
        if name not in self._order:
            self._order.append(name)

    def help(self, name: str) -> str:
        """The one-line help of ``name``, without importing its module."""
        if name in self._loaded:
            return self._loaded[name].help
        if name in self._lazy:
            return self._lazy[name][0]
        raise KeyError(name)

    def target(self, name: str) -> str | None:
        """``"module:ATTRIBUTE"`` of a lazily listed ``name`` (None if assigned)."""
        if name not in self._order:
            raise KeyError(name)
        return self._lazy[name][1] if name in self._lazy else None

    def is_loaded(self, name: str) -> bool:
        """True when ``name``'s module has been imported (or its Command assigned)."""
        return name in self._loaded

    def __getitem__(self, name: str) -> Command:
        if name not in self._loaded:
            if name not in self._lazy:
                raise KeyError(name)
            module, attribute = self._lazy[name][1].split(":")
            self._loaded[name] = getattr(importlib.import_module(module), attribute)
        return self._loaded[name]

    def __setitem__(self, name: str, command: Command) -> None:
        self._loaded[name] = command
        if name not in self._order:
            self._order.append(name)

    def __delitem__(self, name: str) -> None:
        if name not in self._order:
            raise KeyError(name)
        self._order.remove(name)
        self._lazy.pop(name, None)
        self._loaded.pop(name, None)

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._order))

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._order

    def __repr__(self) -> str:
        return f"CommandTable({self._order!r})"
