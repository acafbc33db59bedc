"""The report's figures rendered in forked worker processes (issue 13).

A report's five PNGs cost more than the calibration on this project's 2-core
machine, most of it matplotlib's Python-level drawing, and loading matplotlib
itself costs a few tenths of a second. :class:`FigureWorkers` forks a process
*before* the calibration; it loads matplotlib and draws one small figure
(fonts, mathtext) while the main process calibrates, then forks a second, warm
worker. :func:`render` later hands each worker half of the figures (by
:attr:`FigureJob.cost`) and gets PNG bytes back, while the main process writes
the tables; the main process never loads matplotlib.

Workers write no file: the main process writes every PNG (atomically, into the
folder being filled by :mod:`hipcal.outputs`), so the output safety layer is
unchanged. Workers ignore SIGINT (the main process cleans up and stops them) and
exit when their pipe closes, so an interrupted or killed main process leaves no
worker behind. A job a worker could not render (it died, or drawing raised) is
rendered again in the main process, which then raises the real error. The bytes
are the same either way: the same drawing code on the same numbers.

Without ``os.fork``, with one usable CPU, or on a machine already busy (no CPU
free beside the main process when the command starts, in each of a few looks at
the run queue: the workers would only take turns with it, measured slower),
:class:`FigureWorkers` starts nothing and :func:`render` draws in process.

``hipcal calibrate`` forks the workers as soon as its module is imported, which
loads no scipy, numba or matplotlib: the workers load matplotlib while the main
process loads scipy and numba. Drawing runs without the cyclic garbage collector
(in the workers for their whole life, in process for the drawing): matplotlib's
artists would be walked again and again for nothing, ~5-10 % of the drawing time.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import select
import signal
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

__all__ = ["FigureJob", "FigureWorkers", "render", "render_png"]

_HEADER = struct.Struct("<Q")       # length of the pickled message that follows
_PIPE_CHUNK = 4096                  # at most this much per write when select says "ready"


@dataclass(frozen=True)
class FigureJob:
    """One figure to render: the file it goes to and how to draw it.

    Attributes
    ----------
    file : str
        File name inside the report folder (``fig4_trajectory.png``).
    kind : str
        Key of :data:`hipcal.report.figures.DRAW`.
    args : tuple
        Positional arguments of the drawing function (arrays in mm, rad).
    kwargs : dict
        Its keyword arguments.
    cost : float
        Relative rendering time, to share the jobs between workers.
    """

    file: str
    kind: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    cost: float = 1.0


def render_png(job: FigureJob) -> bytes:
    """Draw ``job`` and render it to PNG bytes at the report's resolution, in this process."""
    from hipcal.mpl import png_bytes
    from hipcal.report.figures import DRAW, REPORT_DPI

    return png_bytes(DRAW[job.kind](*job.args, **job.kwargs), REPORT_DPI, fast=True)


def _key(job: FigureJob) -> bytes:
    """What identifies a job's figure: its pickle (file, kind and data; a few kB)."""
    return pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL)


# ------------------------------------------------------------------------------ pipes

#: Seconds the main process waits for the workers before rendering the rest itself
#: (a worker that hangs must not hang the command; rendering takes a few seconds).
TIMEOUT_S = 120.0


class _Late(OSError):
    """A worker did not answer within :data:`TIMEOUT_S`."""


def _wait(fd: int, deadline: float | None, write: bool = False) -> None:
    """Block until ``fd`` is ready (for writing if ``write``), or raise _Late at ``deadline``."""
    if deadline is None:
        return
    left = deadline - time.monotonic()
    ready = select.select([], [fd], [], max(left, 0.0))[1] if write else \
        select.select([fd], [], [], max(left, 0.0))[0]
    if not ready:
        raise _Late("worker timed out")


def _write_message(fd: int, obj: object, deadline: float | None = None) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_HEADER.pack(len(data)) + data)
    while view:
        _wait(fd, deadline, write=True)
        view = view[os.write(fd, view[:_PIPE_CHUNK] if deadline is not None else view):]


def _read_exactly(fd: int, n: int, deadline: float | None) -> bytes | None:
    chunks, left = [], n
    while left:
        _wait(fd, deadline)
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            return None                        # the other end closed
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def _read_message(fd: int, deadline: float | None = None) -> object | None:
    head = _read_exactly(fd, _HEADER.size, deadline)
    if head is None:
        return None
    data = _read_exactly(fd, _HEADER.unpack(head)[0], deadline)
    return None if data is None else pickle.loads(data)


# ------------------------------------------------------------------------------ workers

def _warm_up() -> None:
    """Load matplotlib, its fonts and the mathtext parser: one small figure."""
    from hipcal.mpl import new_figure, png_bytes

    fig = new_figure((2.0, 1.0), 20)
    ax = fig.subplots()
    ax.plot([0.0, 1.0], [0.0, 1.0], label=r"$\alpha$")
    ax.set_title(r"$\delta\gamma$ (deg)")
    ax.legend()
    png_bytes(fig, 20)


def _serve(request_fd: int, result_fd: int) -> None:
    """A worker's life: one request (a list of jobs), one reply (PNG bytes or None each)."""
    jobs = _read_message(request_fd)
    if not isinstance(jobs, list):
        return                                 # the main process is gone or needs nothing
    out: list[bytes | None] = []
    for job in jobs:
        try:
            out.append(render_png(job))
        except Exception:                      # the main process renders it again, and raises
            out.append(None)
    _write_message(result_fd, out)


def _worker_main(fds: list[tuple[int, int]]) -> None:
    """Body of the first forked worker; never returns (``os._exit``).

    It leads its own process group (so that the main process can stop all workers
    at once), warms up, forks the others warm, serves its own request and reaps them.
    """
    code = 0
    # A worker imports matplotlib, draws a few figures and exits: the cyclic collector
    # would only walk the artists (and every object inherited from the main process,
    # copying its pages) again and again, ~10 % of the drawing time (issue 13); what
    # the figures leave is freed at exit.
    gc.disable()
    try:
        os.setpgid(0, 0)
        signal.signal(signal.SIGINT, signal.SIG_IGN)      # Ctrl-C: the main process cleans up
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        _warm_up()
        children = []
        for k in range(1, len(fds)):
            pid = os.fork()
            if pid == 0:
                _only(fds, k)
                _serve(*fds[k])
                os._exit(0)
            children.append(pid)
        _only(fds, 0)
        _serve(*fds[0])
        for pid in children:
            os.waitpid(pid, 0)
    except BaseException:        # noqa: BLE001 - a worker never raises into the caller's code
        code = 1
    finally:
        os._exit(code)           # no atexit handlers, no flush of the parent's buffers


def _only(fds: list[tuple[int, int]], k: int) -> None:
    """Close every worker's pipe ends but those of worker ``k``."""
    for j, (r, w) in enumerate(fds):
        if j != k and r >= 0:
            os.close(r)
            os.close(w)
            fds[j] = (-1, -1)


#: Bytes a request pipe holds where the system allows (Linux ``F_SETPIPE_SZ``): the
#: figures are submitted while a worker may still be warming up, and the calibration
#: must not wait until it reads them (one report's jobs: ~60 kB for 20 groups).
PIPE_BYTES = 1 << 20


def _widen(fd: int) -> None:
    """Make the pipe of ``fd`` hold :data:`PIPE_BYTES`, if the system lets us."""
    try:
        import fcntl

        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
    except (ImportError, AttributeError, OSError):
        pass                       # the default buffer: a submission may then wait


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _others_running() -> float:
    """Threads of other processes running or ready to run, now (Linux ``/proc/loadavg``
    less this process's own running threads; elsewhere the 1-minute load average, which
    lags and counts this process too).

    This process's own threads do not count: right after numpy's import its OpenBLAS
    threads spin for some 40 ms, which made the command that forks its workers early
    think the machine busy and draw every figure itself.
    """
    try:
        return float(max(_run_queue() - _own_running(), 0))
    except (OSError, ValueError, IndexError):
        try:
            return os.getloadavg()[0]
        except (AttributeError, OSError):
            return 0.0


def _run_queue() -> int:
    """Threads running or ready to run on the machine, now (``/proc/loadavg``, Linux)."""
    with open("/proc/loadavg", encoding="ascii") as fh:
        return int(fh.read().split()[3].split("/")[0])


def _own_running() -> int:
    """Threads of this process running or ready to run (state R in ``/proc/self/task``),
    at least 1: the one asking."""
    n = 0
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return 1
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/stat", encoding="ascii", errors="replace") as fh:
                stat = fh.read()
        except OSError:                 # the thread ended meanwhile
            continue
        n += stat[stat.rfind(")") + 2:stat.rfind(")") + 3] == "R"
    return max(n, 1)


#: Looks at the run queue before deciding that the machine is busy, and the seconds
#: between them: one look can catch a thread that runs for a millisecond (a BLAS
#: thread starting, a kernel worker); a process that keeps a CPU busy is in every look.
BUSY_LOOKS = 3
BUSY_LOOK_INTERVAL_S = 0.002


def _default_count() -> int:
    """2 workers where a CPU is free beside the main process, else none (module notes).

    The machine counts as busy only if every one of :data:`BUSY_LOOKS` looks at the run
    queue says so (a few milliseconds, spent only when the first look says busy).
    """
    cpus = _usable_cpus()
    if cpus < 2:
        return 0
    for look in range(BUSY_LOOKS):
        if look:
            time.sleep(BUSY_LOOK_INTERVAL_S)
        if _others_running() + 2 <= cpus:
            return 2
    return 0


class FigureWorkers:
    """Worker processes for the report's figures, started at once (see the module notes).

    Use as a context manager around the calibration and :func:`render`; leaving
    it stops every worker still running. The workers serve one :func:`render`.

    Parameters
    ----------
    n : int, optional
        Number of workers; default 2 when a usable CPU is free beside this
        process (no other process running on a 2-CPU machine), else none.
    """

    def __init__(self, n: int | None = None) -> None:
        if n is None:
            n = _default_count()
        self._n = n if hasattr(os, "fork") else 0
        self._pid: int | None = None
        self._pipes: list[tuple[int, int]] = []     # (request write end, result read end)
        self._shares: list[list[int]] | None = None
        self._keys: list[bytes] = []                # each submitted job, pickled
        self._results: list[bytes | None] | None = None
        self._deadline = 0.0
        self._done = False

    @property
    def count(self) -> int:
        """How many workers serve :func:`render` (0: none was started)."""
        return len(self._pipes)

    def __enter__(self) -> FigureWorkers:
        if self._n <= 0 or self._pid is not None:
            return self
        # Worker k reads its request from req[k][0] and writes its reply to res[k][1].
        req = [os.pipe() for _ in range(self._n)]
        res = [os.pipe() for _ in range(self._n)]
        for r, _ in req:
            _widen(r)
        worker_fds = [(req[k][0], res[k][1]) for k in range(self._n)]
        pid = os.fork()
        if pid == 0:
            for k in range(self._n):
                os.close(req[k][1])
                os.close(res[k][0])
            _worker_main(worker_fds)
        try:
            os.setpgid(pid, pid)               # also done by the child; whichever runs first
        except OSError:
            pass
        for r, w in worker_fds:
            os.close(r)
            os.close(w)
        self._pid = pid
        self._pipes = [(req[k][1], res[k][0]) for k in range(self._n)]
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the workers: close their pipes (they exit at end of file) and reap them;
        workers still busy (an interrupted or failed run) are killed."""
        for w, r in self._pipes:
            for fd in (w, r):
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._pipes = []
        if self._pid is None:
            return
        pid, self._pid = self._pid, None
        try:
            if not self._done:
                os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        except (ChildProcessError, ProcessLookupError, PermissionError):
            pass

    def submit(self, jobs: list[FigureJob]) -> None:
        """Send the jobs to the workers (once), largest cost first to the least loaded.

        The first call sends; later calls send nothing (the CLI submits the figures
        while it still calibrates, :func:`hipcal.calibrate.calibrate`'s ``on_figures``,
        and the report submits them again): :func:`render` uses a worker's PNG only for
        a job equal to the one submitted at its place (:meth:`submitted`).
        """
        if self._shares is not None or not self._pipes:
            return
        self._keys = [_key(job) for job in jobs]
        loads = [0.0] * len(self._pipes)
        shares: list[list[int]] = [[] for _ in self._pipes]
        for i in sorted(range(len(jobs)), key=lambda i: -jobs[i].cost):
            k = loads.index(min(loads))
            shares[k].append(i)
            loads[k] += jobs[i].cost
        self._shares = shares
        self._deadline = time.monotonic() + TIMEOUT_S
        try:
            for (w, _), share in zip(self._pipes, shares, strict=True):
                _write_message(w, [jobs[i] for i in share], self._deadline)
        except OSError:              # a worker died (BrokenPipe) or hangs: collect() gets
            self._shares = None      # nothing, the main process renders everything

    def submitted(self, jobs: list[FigureJob]) -> list[bool]:
        """For each of ``jobs``, whether the job submitted at its place is equal to it
        (the same figure, file and data: their pickles compare equal)."""
        return [k < len(self._keys) and _key(job) == self._keys[k]
                for k, job in enumerate(jobs)]

    def collect(self, n: int) -> list[bytes | None]:
        """The PNG bytes of the first ``n`` submitted jobs, None where a worker gave none.

        The workers answer once: a second call returns what the first received.
        """
        if self._results is None:
            self._results = self._receive()
        out = self._results[:n]
        return out + [None] * (n - len(out))

    def _receive(self) -> list[bytes | None]:
        out: list[bytes | None] = [None] * len(self._keys)
        if self._shares is None:
            return out
        try:
            for (_, r), share in zip(self._pipes, self._shares, strict=True):
                got = _read_message(r, self._deadline)
                if isinstance(got, list) and len(got) == len(share):
                    for i, data in zip(share, got, strict=True):
                        out[i] = data if isinstance(data, bytes) else None
        except (OSError, EOFError, pickle.UnpicklingError):
            return out
        self._done = all(d is not None for d in out)
        return out


def render(jobs: list[FigureJob], workers: FigureWorkers | None = None) -> list[bytes]:
    """PNG bytes of each job, in order: by the workers if given and running, else here.

    Raises
    ------
    ValueError
        A job whose data the drawing refuses (raised by the in-process rendering).
    """
    done: list[bytes | None] = [None] * len(jobs)
    if workers is not None and workers.count:
        workers.submit(jobs)                 # nothing sent if submitted before
        done = [data if same else None for data, same in
                zip(workers.collect(len(jobs)), workers.submitted(jobs), strict=True)]
    with _collector_paused():
        return [data if data is not None else render_png(job)
                for job, data in zip(jobs, done, strict=True)]


@contextlib.contextmanager
def _collector_paused() -> Iterator[None]:
    """No cyclic garbage collection within the block (as in a worker): a report's figures
    are a few thousand artists that it would walk again and again, for nothing."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()
