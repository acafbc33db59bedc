"""Named tables that extensions add to: sensor models and estimation methods (a leaf)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Generic, TypeVar

from hipcal.errors import InputError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Mapping[str, T], Generic[T]):
    """A read-only mapping name -> entry, in registration order, that only grows.

    Parameters
    ----------
    what : str
        What the entries are, for messages ("sensor model").
    option : str
        The library parameter that selects an entry (``"sensor"``), for messages.
    """

    def __init__(self, what: str, option: str) -> None:
        self._what, self._option = what, option
        self._entries: dict[str, T] = {}

    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def add(self, name: str, entry: T) -> T:
        """Register ``entry`` under a new ``name``; returns it."""
        if not name or name in self._entries:
            raise ValueError(f"{self._what} name {name!r} is empty or taken")
        self._entries[name] = entry
        return entry

    def lookup(self, name: str) -> T:
        """The entry ``name``, or :class:`InputError` listing the known names."""
        if name not in self._entries:
            raise InputError(f"must be one of {', '.join(self._entries)}, got {name!r}",
                             option=self._option)
        return self._entries[name]
