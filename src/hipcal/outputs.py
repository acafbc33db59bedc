"""Output safety: atomic files and folders, checks before computing, signals.

Every file hipcal writes goes through :func:`atomic_write_bytes`: the data go to a
temporary file in the target's folder, named ``.NAME.hipcal-tmp-PID-XXXXXXXX``, which
is then renamed over ``NAME``. A failure, SIGINT or SIGTERM leaves the earlier file
untouched and no temporary file; a SIGKILL leaves only the recognisable temporary
file, removed by the next write of the same name (when process PID is gone).

Rules for what an output path may be (the same for every command):

- a new name or an existing regular file: written atomically (a symlink is
  followed, so the link stays and its target is replaced);
- a FIFO or a character device (``/dev/null``, a terminal), or any path that
  leads through ``/proc`` or ``/dev/fd`` (``/proc/self/fd/1``, ``/dev/stdout``):
  a stream, written directly, never replaced;
- a directory, a block device or a socket: refused (:class:`InputError`).

:func:`check_outputs` runs every check before any computation (folder exists and
is writable, by a real probe; outputs differ from the inputs and from each other,
by resolved path and by inode). :func:`write_folder` writes an output folder
(``calibrate --out DIR``) whole, replacing only files hipcal wrote there, and
recovers what an interrupted earlier run left. :func:`catch_signals` turns
SIGINT/SIGTERM into :class:`Interrupted` (exit 130/143); :func:`deferred_signals`
holds them off while a replacement is half done.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from hipcal.errors import InputError

__all__ = ["TMP_TAG", "MANIFEST", "Interrupted", "OutputTarget", "OutputPlan",
           "output_target", "check_output", "check_outputs", "check_folder",
           "atomic_write_bytes", "atomic_write_text", "atomic_write_many", "atomic_output",
           "write_folder",
           "recover_folder", "clean_stale_temps", "deferred_signals", "catch_signals",
           "interrupted_message", "umask", "CALIBRATE_FILES"]

#: Marks hipcal's temporary files and folders (followed by ``PID-random``).
TMP_TAG = ".hipcal-tmp-"
_OLD_TAG = ".hipcal-old-"
_TRASH_TAG = ".hipcal-trash-"
_PROBE_TAG = ".hipcal-probe-"
#: The list of what hipcal wrote into an output folder.
MANIFEST = ".hipcal-manifest.json"
_JOURNAL = ".hipcal-swap.json"
_OWN_PREFIXES = (TMP_TAG, _OLD_TAG, _TRASH_TAG, _PROBE_TAG)

#: What ``hipcal calibrate`` wrote into a folder before manifests existed; a folder
#: holding ``report.md`` and only these names is taken as hipcal's own.
CALIBRATE_FILES = frozenset({
    "model.json", "report.md", "report.html", "fig4_trajectory.png", "fig6_errors.png",
    "fig7_attitude_errors.png", "spectrum.png", "joint_usage.png"})


def umask() -> int:
    """The process umask (read without changing it for long)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ----------------------------------------------------------------------------------------
# signals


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


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (or directly, for a stream; module notes).

    A regular file keeps its permission bits; a new file gets 0666 less the umask.

    Raises
    ------
    InputError
        A path that cannot be written (see :func:`check_output`).
    """
    target = check_output(path, probe=False)
    if target is None:                       # "-": standard output
        sys.stdout.flush()
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()
        return
    if target.kind == "stream":
        with open(target.path, "wb") as fh:
            fh.write(data)
        return
    clean_stale_temps(target.path.parent, target.path.name)
    tmp = _temp_beside(target.path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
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
    text = json.dumps({"format": "hipcal-output", "files": sorted(names)}, indent=1) + "\n"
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
    tmp.write_text(json.dumps({"old": old_names, "new": new_names}), encoding="utf-8")
    os.replace(tmp, old / _JOURNAL)
