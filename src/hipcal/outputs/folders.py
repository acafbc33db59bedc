"""Output folders (``calibrate --out DIR``): written whole, only hipcal's files
replaced, recovered after a crash. See :func:`write_folder` for how."""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from hipcal.errors import InputError
from hipcal.jsonio import dumps_strict
from hipcal.outputs.files import (
    _OLD_TAG,
    _OWN_PREFIXES,
    _PROBE_TAG,
    _TRASH_TAG,
    TMP_TAG,
    _check_folder_writable,
    _inside,
    _pid_from,
    _stale,
    atomic_write_text,
    umask,
)
from hipcal.outputs.signals import deferred_signals

__all__ = ["MANIFEST", "CALIBRATE_FILES", "check_folder", "write_folder", "recover_folder"]

#: The list of what hipcal wrote into an output folder.
MANIFEST = ".hipcal-manifest.json"
_JOURNAL = ".hipcal-swap.json"

#: What ``hipcal calibrate`` wrote into a folder before manifests existed; a folder
#: holding ``report.md`` and only these names is taken as hipcal's own.
CALIBRATE_FILES = frozenset({
    "model.json", "report.md", "report.html", "fig4_trajectory.png", "fig6_errors.png",
    "fig7_attitude_errors.png", "spectrum.png", "joint_usage.png"})


# ----------------------------------------------------------------------------------------
# folders


def _own(name: str) -> bool:
    return name.startswith(_OWN_PREFIXES)


def _read_manifest(out: Path) -> list[str] | None:
    p = out / MANIFEST
    if not p.is_file():
        return None
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
        files = d["files"]
        if d.get("format") != "hipcal-output" or not all(isinstance(f, str) for f in files):
            raise ValueError
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(f"damaged {MANIFEST}: hipcal cannot tell which files it wrote; "
                         "remove the folder or choose another", file=str(out)) from None
    return [f for f in files if f and "/" not in f and f not in (".", "..")]


def _hipcal_entries(out: Path, legacy: frozenset[str]) -> tuple[list[str], list[str]]:
    """(hipcal's entries, foreign entries) of an existing output folder."""
    entries = sorted(e for e in os.listdir(out) if not _own(e))
    manifest = _read_manifest(out)
    if manifest is not None:
        mine = set(manifest) | {MANIFEST}
    elif "report.md" in entries:
        mine = set(legacy)
    else:
        mine = set()
    return [e for e in entries if e in mine], [e for e in entries if e not in mine]


def check_folder(out_dir: str | os.PathLike[str], inputs: Iterable[object] = (), *,
                 legacy: frozenset[str] = CALIBRATE_FILES) -> list[str] | None:
    """Check that :func:`write_folder` may write ``out_dir``; change nothing.

    Returns
    -------
    list of str or None
        The entries hipcal wrote there before (to be replaced), None for a new folder.

    Raises
    ------
    InputError
        ``out_dir`` is a file; its parent (new folder) or itself is not writable;
        an input lies inside it; it holds files hipcal did not write (listed in
        its manifest, or for older folders: ``report.md`` and the names ``legacy``).
    """
    out = Path(out_dir)
    shown = str(out_dir)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError("exists and is not a folder", file=shown)
    real = os.path.realpath(out)
    for inp in inputs:
        if inp is None or str(inp) == "-":
            continue
        if _inside(os.path.realpath(str(inp)), real) or os.path.realpath(str(inp)) == real:
            raise InputError(f"the input {inp} is inside the output folder; hipcal replaces "
                             "its output folder: choose another --out", file=shown)
    if not out.is_dir():
        parent = Path(real).parent
        _check_folder_writable(parent, str(parent))
        return None
    _check_folder_writable(out, shown)
    mine, foreign = _hipcal_entries(out, legacy)
    if foreign:
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise InputError(f"holds files hipcal did not write ({', '.join(foreign[:5])}{more}); "
                         "hipcal replaces only its own output: choose a new or empty folder",
                         file=shown)
    return mine


def _write_manifest(folder: Path, names: list[str]) -> None:
    text = dumps_strict({"format": "hipcal-output", "files": sorted(names)}, indent=1) + "\n"
    atomic_write_text(folder / MANIFEST, text)


def _rmtree(p: Path) -> None:
    with deferred_signals():
        shutil.rmtree(p, ignore_errors=True)


def _remove_entry(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif os.path.lexists(p):
        p.unlink()


def _rollback(out: Path, old: Path) -> None:
    """Undo an interrupted swap in ``out`` from the journal in ``old`` (see write_folder)."""
    try:
        journal = json.loads((old / _JOURNAL).read_text(encoding="utf-8"))
        old_names, new_names = list(journal["old"]), list(journal["new"])
    except (OSError, ValueError, KeyError, TypeError):
        # No complete journal: the swap had not started moving anything.
        shutil.rmtree(old, ignore_errors=True)
        return
    for n in new_names:
        if n in old_names and not os.path.lexists(old / n):
            continue          # still the old entry: phase 1 had not reached it
        _remove_entry(out / n)
    for n in old_names:
        if os.path.lexists(old / n):
            os.replace(old / n, out / n)
    shutil.rmtree(old, ignore_errors=True)


def recover_folder(out_dir: str | os.PathLike[str]) -> list[str]:
    """Clean up after an interrupted :func:`write_folder` of ``out_dir`` (dead processes only).

    An interrupted replacement is rolled back (the previous output comes back);
    temporary and trash folders are removed; an older hipcal's ``.NAME.old-*``
    folder holding the previous output is moved back when ``out_dir`` is missing.

    Returns
    -------
    list of str
        What was done, one line each (empty when nothing was left over).
    """
    out = Path(out_dir)
    done: list[str] = []
    with deferred_signals():
        if out.is_dir():
            entries = sorted(os.listdir(out))
            for e in entries:
                if e.startswith(_OLD_TAG) and _stale(_pid_from(e, _OLD_TAG)):
                    _rollback(out, out / e)
                    done.append(f"restored the previous output from {e}")
            for e in sorted(os.listdir(out)):
                for tag in (_TRASH_TAG, TMP_TAG, _PROBE_TAG):
                    if e.startswith(tag) and _stale(_pid_from(e, tag)):
                        _remove_entry(out / e)
                        done.append(f"removed {e}")
        parent = Path(os.path.realpath(out)).parent
        name = Path(os.path.realpath(out)).name
        if parent.is_dir() and name:
            for e in sorted(os.listdir(parent)):
                p = parent / e
                if e.startswith(f".{name}{TMP_TAG}") and _stale(_pid_from(e, TMP_TAG)):
                    _remove_entry(p)
                    done.append(f"removed {e}")
                elif re.fullmatch(re.escape(f".{name}.old-") + r"[a-z0-9_]{8}", e) and \
                        p.is_dir():
                    if os.path.lexists(p / name) and not os.path.lexists(out):
                        os.replace(p / name, out)
                        done.append(f"restored the previous output from {e}")
                    if not any(True for _ in p.iterdir()):
                        p.rmdir()
                        done.append(f"removed {e}")
                elif re.fullmatch(re.escape(f".{name}.tmp-") + r"[a-z0-9_]{8}", e) and \
                        p.is_dir():
                    _remove_entry(p)
                    done.append(f"removed {e}")
    return done


def write_folder(out_dir: str | os.PathLike[str], write: Callable[[Path], None], *,
                 inputs: Iterable[object] = (),
                 legacy: frozenset[str] = CALIBRATE_FILES) -> list[str]:
    """Run ``write(tmp)`` into a temporary folder and make its files the output folder.

    Parameters
    ----------
    out_dir : path-like
        The output folder; ``"."`` (the current folder) works.
    write : callable(Path) -> None
        Writes the files into the folder it is given (which exists and is empty).
    inputs : iterable of path-like
        The command's input files; none may lie inside ``out_dir``.
    legacy : frozenset of str
        Names taken as hipcal's in a folder written before manifests existed.

    Returns
    -------
    list of str
        The names now in the folder that hipcal wrote (the manifest lists them).

    Notes
    -----
    A new folder is written as ``PARENT/.NAME.hipcal-tmp-PID-*`` and renamed into
    place. An existing folder may hold only hipcal's files (else InputError); they
    are replaced in place, so ``--out .`` works: the new files go to
    ``DIR/.hipcal-tmp-PID-*``; then, with signals held, a journal (old and new
    names) is written into ``DIR/.hipcal-old-PID-*``, the old entries are moved
    there, the new ones moved in, and the old folder renamed to
    ``.hipcal-trash-PID-*`` and removed. After a SIGKILL at any point,
    :func:`recover_folder` (run first by every call) rolls an unfinished swap
    back from the journal, so the previous output is never lost.
    """
    out = Path(out_dir)
    inputs = list(inputs)
    recover_folder(out)
    old_names = check_folder(out, inputs, legacy=legacy)
    if old_names is None:
        return _write_new(out, write)
    return _replace_in(out, write, old_names)


def _fill(tmp: Path, write: Callable[[Path], None]) -> list[str]:
    os.chmod(tmp, 0o777 & ~umask())   # mkdtemp makes 0700; give the usual mode
    write(tmp)
    names = sorted(e for e in os.listdir(tmp) if e != MANIFEST)
    _write_manifest(tmp, names)
    return names


def _write_new(out: Path, write: Callable[[Path], None]) -> list[str]:
    real = Path(os.path.realpath(out))
    tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}{TMP_TAG}{os.getpid()}-",
                                dir=real.parent))
    try:
        names = _fill(tmp, write)
        with deferred_signals():
            os.rename(tmp, real)
    except BaseException:
        _rmtree(tmp)
        raise
    return names


def _replace_in(out: Path, write: Callable[[Path], None], old_names: list[str]) -> list[str]:
    tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_TAG}{os.getpid()}-", dir=out))
    try:
        names = _fill(tmp, write)
    except BaseException:
        _rmtree(tmp)
        raise
    new_names = [*names, MANIFEST]
    with deferred_signals():
        old = Path(tempfile.mkdtemp(prefix=f"{_OLD_TAG}{os.getpid()}-", dir=out))
        try:
            # The journal is complete before anything moves (written through a rename).
            _write_journal(old, old_names, new_names)
            for n in old_names:                       # phase 1: old entries aside
                os.replace(out / n, old / n)
            for n in new_names:                       # phase 2: new entries in
                os.replace(tmp / n, out / n)
        except BaseException:
            _rollback(out, old)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        trash = out / f"{_TRASH_TAG}{os.getpid()}-{old.name[-8:]}"
        os.rename(old, trash)                         # done: what is left is trash
        shutil.rmtree(trash, ignore_errors=True)
        shutil.rmtree(tmp, ignore_errors=True)
    return names


def _write_journal(old: Path, old_names: list[str], new_names: list[str]) -> None:
    tmp = old / f"{_JOURNAL}.part"
    tmp.write_text(dumps_strict({"old": old_names, "new": new_names}), encoding="utf-8")
    os.replace(tmp, old / _JOURNAL)
