"""Output files: where a path leads, checks before computing, atomic writes.

See :mod:`hipcal.outputs` for the rules (regular files replaced atomically, streams
written directly, directories and devices refused).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from hipcal.errors import InputError
from hipcal.outputs.signals import deferred_signals

__all__ = ["TMP_TAG", "OutputTarget", "output_target", "check_output", "atomic_write_bytes",
           "atomic_write_text", "atomic_write_many", "atomic_output", "clean_stale_temps",
           "umask"]

#: Marks hipcal's temporary files and folders (followed by ``PID-random``).
TMP_TAG = ".hipcal-tmp-"
_OLD_TAG = ".hipcal-old-"
_TRASH_TAG = ".hipcal-trash-"
_PROBE_TAG = ".hipcal-probe-"
_OWN_PREFIXES = (TMP_TAG, _OLD_TAG, _TRASH_TAG, _PROBE_TAG)


def umask() -> int:
    """The process umask (read without changing it for long)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ----------------------------------------------------------------------------------------
# where an output goes


@dataclass(frozen=True)
class OutputTarget:
    """What writing to a path means.

    Attributes
    ----------
    path : Path
        The path to write: the resolved target for ``kind`` "file" and "new" (a
        symlink is followed), the path as given for "stream".
    kind : {"new", "file", "stream"}
        "new" (nothing there yet), "file" (an existing regular file, replaced
        atomically) or "stream" (FIFO, character device, /proc or /dev/fd path:
        written directly).
    """

    path: Path
    kind: str


def _through_proc(path: str) -> bool:
    """True when ``path`` or its chain of symlinks passes /proc or /dev/fd."""
    cur = os.path.abspath(path)
    for _ in range(40):
        if cur.startswith(("/proc/", "/dev/fd/")) or cur in ("/dev/stdout", "/dev/stderr"):
            return True
        if not os.path.islink(cur):
            return False
        cur = os.path.abspath(os.path.join(os.path.dirname(cur), os.readlink(cur)))
    return False


def output_target(path: str | os.PathLike[str]) -> OutputTarget:
    """Classify an output path (see the module notes); refuse what hipcal must not write.

    Raises
    ------
    InputError
        A directory, block device, socket, or a symlink loop.
    """
    name = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return OutputTarget(Path(os.path.realpath(path)), "new")
    except NotADirectoryError:
        return OutputTarget(Path(os.path.abspath(path)), "new")   # refused by the parent check
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise InputError("symlink loop", file=name) from None
        raise InputError(f"cannot use as an output: {exc.strerror}", file=name) from None
    mode = st.st_mode
    if stat.S_ISDIR(mode):
        raise InputError("is a directory, expected a file name", file=name)
    if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode) or _through_proc(name):
        return OutputTarget(Path(path), "stream")
    if stat.S_ISREG(mode):
        return OutputTarget(Path(os.path.realpath(path)), "file")
    kind = "a block device" if stat.S_ISBLK(mode) else "a socket" if stat.S_ISSOCK(mode) \
        else "a special file"
    raise InputError(f"is {kind}; hipcal writes regular files, FIFOs and character devices "
                     "only", file=name)


_FS_IOC_GETFLAGS = 0x80086601
_IMMUTABLE_OR_APPEND = 0x00000010 | 0x00000020


def _immutable(path: Path) -> bool:
    """True for a file flagged immutable or append-only (chattr +i / +a), Linux only."""
    try:
        import array
        import fcntl

        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except (ImportError, OSError):
        return False
    try:
        buf = array.array("l", [0])
        fcntl.ioctl(fd, _FS_IOC_GETFLAGS, buf, True)
        return bool(buf[0] & _IMMUTABLE_OR_APPEND)
    except OSError:
        return False
    finally:
        os.close(fd)


def _check_folder_writable(folder: Path, shown: str, *, probe: bool = True) -> None:
    """Raise unless ``folder`` is an existing folder in which a file can be created."""
    for a in (folder, *folder.parents):
        if os.path.lexists(a):
            if not a.is_dir():
                raise InputError("is a file, not a folder, so nothing can be written below it",
                                 file=str(a))
            break
    if not folder.is_dir():
        raise InputError("folder does not exist", file=shown)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError("folder is not writable", file=shown)
    if not probe:
        return
    # os.access cannot see everything (chattr +i, read-only mounts seen as root, /proc):
    # create and remove a real file.
    try:
        fd, probe = tempfile.mkstemp(prefix=f"{_PROBE_TAG}{os.getpid()}-", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write in this folder: {exc.strerror}", file=shown) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_output(path: str | os.PathLike[str] | None, *,
                 probe: bool = True) -> OutputTarget | None:
    """Raise :class:`InputError` now if ``path`` could not be written later.

    ``None`` and ``"-"`` (standard output) always pass and give None. ``probe``
    creates and removes a file in the folder, which sees what ``os.access`` cannot
    (an immutable folder, a read-only mount as root, /proc).
    """
    if path is None or str(path) == "-":
        return None
    target = output_target(path)
    if target.kind == "stream":
        if not os.access(target.path, os.W_OK):
            raise InputError("not writable", file=str(path))
        return target
    parent = target.path.parent
    shown = str(Path(path).parent) if str(Path(path).parent) not in ("", ".") else str(parent)
    _check_folder_writable(parent, shown, probe=probe)
    if target.kind == "file" and _immutable(target.path):
        raise InputError("is immutable or append-only (chattr); hipcal cannot replace it",
                         file=str(path))
    return target


def _inside(path: str, folder: str) -> bool:
    folder = folder.rstrip(os.sep) + os.sep
    return path.startswith(folder)


# ----------------------------------------------------------------------------------------
# files


def _pid_from(name: str, tag: str) -> int | None:
    m = re.search(re.escape(tag) + r"(\d+)-", name)
    return int(m.group(1)) if m else None


def _stale(pid: int | None) -> bool:
    """True when the process that made a temporary name is gone.

    Our own pid counts as gone: one hipcal process writes one thing at a time, and
    in containers a dead run's pid is often reused by the next run.
    """
    if pid is None:
        return False
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def clean_stale_temps(folder: str | os.PathLike[str], name: str) -> list[str]:
    """Remove temporary files ``.NAME.hipcal-tmp-PID-*`` of dead processes in ``folder``.

    Returns the names removed.
    """
    prefix = f".{name}{TMP_TAG}"
    removed = []
    try:
        entries = os.listdir(folder)
    except OSError:
        return removed
    for e in entries:
        if (e.startswith(prefix) or e.startswith(_PROBE_TAG)) and \
                _stale(_pid_from(e, TMP_TAG if e.startswith(prefix) else _PROBE_TAG)):
            p = Path(folder, e)
            with contextlib.suppress(OSError):
                if p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p)
                else:
                    p.unlink()
                removed.append(e)
    return removed


def _new_mode(existing: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(existing).st_mode)
    except OSError:
        return 0o666 & ~umask()


def _temp_beside(target: Path, suffix: str = "") -> str:
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}{TMP_TAG}{os.getpid()}-",
                                   suffix=suffix, dir=target.parent)
    except OSError as exc:
        raise InputError(f"cannot write in this folder: {exc.strerror}",
                         file=str(target.parent)) from None
    os.close(fd)
    return tmp


def _remove_quietly(path: str) -> None:
    with deferred_signals(), contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes | Iterable[bytes]) -> None:
    """Write ``data`` to ``path`` atomically (or directly, for a stream; module notes).

    ``data`` is the bytes, or an iterable of chunks written one after the other (a large
    table formatted block by block never needs to be held whole: issue 13). A regular
    file keeps its permission bits; a new file gets 0666 less the umask; if producing a
    chunk fails, the temporary file is removed and the target is untouched.

    Raises
    ------
    InputError
        A path that cannot be written (see :func:`check_output`).
    """
    chunks = (data,) if isinstance(data, (bytes, bytearray, memoryview)) else data
    target = check_output(path, probe=False)
    if target is None:                       # "-": standard output
        sys.stdout.flush()
        for c in chunks:
            sys.stdout.buffer.write(c)
        sys.stdout.buffer.flush()
        return
    if target.kind == "stream":
        with open(target.path, "wb") as fh:
            for c in chunks:
                fh.write(c)
        return
    clean_stale_temps(target.path.parent, target.path.name)
    tmp = _temp_beside(target.path)
    try:
        with open(tmp, "wb") as fh:
            for c in chunks:
                fh.write(c)
        os.chmod(tmp, _new_mode(target.path))
        os.replace(tmp, target.path)
    except BaseException:
        _remove_quietly(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` as :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str], *, suffix: str = "") -> Iterator[Path]:
    """A temporary file name to write to; on success it becomes ``path`` (atomically).

    For writers that need a file name rather than bytes (matplotlib's animation
    writers). ``suffix`` ends the temporary name (writers that choose the format by
    the extension need it: ``suffix=".gif"``). For a stream (FIFO, /dev/null,
    ``"-"``) the finished temporary file is copied into it, then removed. On any
    exception (including an interruption) the temporary file is removed and the
    previous ``path`` is untouched.

    Examples
    --------
    >>> with atomic_output("a.gif", suffix=".gif") as tmp:   # doctest: +SKIP
    ...     writer.saving(fig, tmp, dpi)
    """
    target = check_output(path, probe=False)
    stream = target is None or target.kind == "stream"
    if stream:
        fd, tmp = tempfile.mkstemp(prefix=f"hipcal{TMP_TAG}{os.getpid()}-", suffix=suffix)
        os.close(fd)
    else:
        clean_stale_temps(target.path.parent, target.path.name)
        tmp = _temp_beside(target.path, suffix)
    try:
        yield Path(tmp)
        if not stream:
            os.chmod(tmp, _new_mode(target.path))
            os.replace(tmp, target.path)
        else:
            atomic_write_bytes("-" if target is None else target.path, Path(tmp).read_bytes())
            os.unlink(tmp)
    except BaseException:
        _remove_quietly(tmp)
        raise


def atomic_write_many(items: Mapping[str | os.PathLike[str], bytes]) -> None:
    """Write several files together: all of them or (on a failure) none.

    Every file is first written to its temporary name; only when all are complete
    are they renamed into place, with signals held off. (A crash of the machine
    between two renames can still leave some new and some old; a signal cannot.)
    """
    targets = [(check_output(p, probe=False), data) for p, data in items.items()]
    temps: list[tuple[str, Path]] = []
    try:
        for target, data in targets:
            assert target is not None, "atomic_write_many needs paths, not standard output"
            if target.kind == "stream":
                continue
            clean_stale_temps(target.path.parent, target.path.name)
            tmp = _temp_beside(target.path)
            temps.append((tmp, target.path))
            with open(tmp, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, _new_mode(target.path))
        with deferred_signals():
            for tmp, dest in temps:
                os.replace(tmp, dest)
            temps = []
        for target, data in targets:
            if target is not None and target.kind == "stream":
                with open(target.path, "wb") as fh:
                    fh.write(data)
    except BaseException:
        for tmp, _ in temps:
            _remove_quietly(tmp)
        raise
