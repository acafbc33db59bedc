"""The outputs of one command, checked together before it computes anything."""

from __future__ import annotations

import os
import stat
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from hipcal.errors import InputError
from hipcal.outputs.files import OutputTarget, _inside, check_output
from hipcal.outputs.folders import check_folder

__all__ = ["OutputPlan", "check_outputs"]


def _identity(path: str | os.PathLike[str]) -> tuple[str, tuple[int, int] | None]:
    try:
        st = os.stat(path)
        ino: tuple[int, int] | None = (st.st_dev, st.st_ino)
    except OSError:
        ino = None
    return os.path.realpath(path), ino


def _labelled(items: Mapping[str, object] | Sequence[object] | None,
              ) -> list[tuple[str | None, object]]:
    if items is None:
        return []
    if isinstance(items, Mapping):
        return [(k, v) for k, v in items.items() if v is not None]
    return [(None, v) for v in items if v is not None]


def _what(label: str | None, path: object) -> str:
    return f"{label} ({path})" if label else str(path)


@dataclass(frozen=True)
class OutputPlan:
    """The checked outputs of one command (see :func:`check_outputs`).

    Attributes
    ----------
    files : tuple of (label or None, path, OutputTarget or None)
        File outputs; the target is None for standard output.
    folders : tuple of (label or None, Path)
        Folder outputs (written by :func:`write_folder`).
    """

    files: tuple[tuple[str | None, str, OutputTarget | None], ...]
    folders: tuple[tuple[str | None, Path], ...]


def check_outputs(outputs: Mapping[str, object] | Sequence[object] = (),
                  inputs: Mapping[str, object] | Sequence[object] = (), *,
                  folders: Mapping[str, object] | Sequence[object] = ()) -> OutputPlan:
    """Check every output of one command before it computes anything.

    Parameters
    ----------
    outputs : mapping label -> path, or sequence of paths
        Output files (None entries are skipped; ``"-"`` is standard output). A
        label (the option, e.g. ``"--truth"``) is used in messages.
    inputs : mapping or sequence
        Input files of the same command (``"-"`` = standard input).
    folders : mapping or sequence
        Output folders (``calibrate --out``), checked by :func:`check_folder`.

    Returns
    -------
    OutputPlan

    Raises
    ------
    InputError
        One line naming the path and the reason: an output that is an input or
        another output (same resolved path or same inode), a folder that does not
        exist or is not writable, a parent that is a file, a directory or device
        where a file is expected, an output folder holding files hipcal did not write.
    """
    outs = _labelled(outputs)
    ins = [(k, v) for k, v in _labelled(inputs) if str(v) != "-"]
    dirs = _labelled(folders)
    files = []
    seen: list[tuple[str | None, object, tuple[str, tuple[int, int] | None]]] = []
    stdout_by: str | None = None
    for label, path in outs:
        if str(path) == "-":
            if stdout_by is not None:
                raise InputError(f"{_what(label, '-')} and {stdout_by} both write to standard "
                                 "output; give one of them a file name")
            stdout_by = _what(label, "-")
            files.append((label, "-", None))
            continue
        target = check_output(path)
        ident = _identity(path)
        for in_label, in_path in ins:
            if _same(ident, _identity(in_path)):
                raise InputError(f"is also the input {_what(in_label, in_path)}; writing it "
                                 "would destroy the input: choose another output name",
                                 file=str(path))
        devnull_like = target is not None and target.kind == "stream" and \
            stat.S_ISCHR(os.stat(path).st_mode)
        for o_label, o_path, o_ident in seen:
            if _same(ident, o_ident) and not devnull_like:
                raise InputError(f"{_what(label, path)} and {_what(o_label, o_path)} are the "
                                 "same file; give each output its own name")
        seen.append((label, path, ident))
        files.append((label, str(path), target))
    checked = []
    for label, d in dirs:
        out = Path(str(d))
        check_folder(out, [p for _, p in ins])
        real = os.path.realpath(out)
        for f_label, f_path, target in files:
            if target is not None and target.kind != "stream" and \
                    _inside(str(target.path), real):
                raise InputError(f"{_what(f_label, f_path)} is inside the output folder "
                                 f"{_what(label, out)}, which hipcal replaces")
        checked.append((label, out))
    return OutputPlan(tuple(files), tuple(checked))


def _same(a: tuple[str, tuple[int, int] | None], b: tuple[str, tuple[int, int] | None]) -> bool:
    return a[0] == b[0] or (a[1] is not None and a[1] == b[1])
