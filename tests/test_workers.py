"""Tests of hipcal.report.workers: figures rendered in forked workers, the same bytes as
in process; a dead or failing worker falls back to the main process; nothing left over."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from hipcal.calibrate import calibrate
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.report import FIGURE_FILES, write_report
from hipcal.report.sections import figures
from hipcal.report.workers import FigureJob, FigureWorkers, render, render_png
from hipcal.simulate import random_errors, simulate

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="workers need os.fork")


@pytest.fixture(scope="module")
def handed():
    """A calibration (with its --compare paper refit) and the figure jobs it handed over
    before it ended, as hipcal calibrate gets them (calibrate(on_figures=...))."""
    m = default_machine()
    sim = simulate(m, random_errors(m, 4), poses_from_spec("gait:6"), repeats=1)
    got = []
    cal = calibrate(m, sim.dataset, compare=("paper",), on_figures=got.append)
    assert len(got) == 1
    return cal, got[0]


@pytest.fixture(scope="module")
def cal(handed):
    return handed[0]


@pytest.fixture(scope="module")
def serial(cal, tmp_path_factory):
    """The report of ``cal`` written in process (no workers): the reference bytes."""
    folder = tmp_path_factory.mktemp("serial")
    return write_report(cal, folder), folder


def _spectrum_job(k: int = 0) -> FigureJob:
    s = np.r_[np.logspace(3, -2, 10 + k), 1e-12, 0.0]
    return FigureJob(f"s{k}.png", "spectrum", (s, 10, 1e-7), cost=1.0 + k)


def _gone(pid: int) -> bool:
    """No process of the group ``pid`` is left (a zombie counts as left)."""
    try:
        os.killpg(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_workers_write_the_same_folder_as_in_process(cal, serial, tmp_path):
    files, serial = serial
    forked = tmp_path / "forked"
    forked.mkdir()
    with FigureWorkers(2) as workers:
        assert workers.count == 2
        files2 = write_report(cal, forked, workers=workers)
    assert [p.name for p in files] == [p.name for p in files2]
    for p in files:                       # PNGs, report.md/.html and summary.json alike
        assert (forked / p.name).read_bytes() == p.read_bytes(), p.name
    assert {p.name for p in files} >= set(FIGURE_FILES.values())


def test_jobs_are_shared_by_cost_and_returned_in_order(cal, serial):
    _, _, jobs = figures(cal)
    with FigureWorkers(2) as workers:
        workers.submit(jobs)
        shares = workers._shares
        got = workers.collect(len(jobs))
    assert sorted(i for s in shares for i in s) == list(range(len(jobs)))
    assert all(shares)                                   # both workers have work
    loads = [sum(jobs[i].cost for i in s) for s in shares]
    assert max(loads) <= sum(loads) / 2 + max(j.cost for j in jobs)
    assert got == [(serial[1] / j.file).read_bytes() for j in jobs]    # as in process


def test_workers_leave_no_process_behind():
    w = FigureWorkers(2)
    with w:
        pid = w._pid
        assert render([_spectrum_job(0), _spectrum_job(1)], w)[0][:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)                      # reaped
    assert _gone(pid)
    # Stopped before any figure (an input error after the fork): killed and reaped at once.
    t0 = time.perf_counter()
    with FigureWorkers(2) as w:
        pid = w._pid
    assert time.perf_counter() - t0 < 5.0
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)


def test_a_dead_worker_is_replaced_by_the_main_process():
    jobs = [_spectrum_job(0), _spectrum_job(1), _spectrum_job(2)]
    want = [render_png(j) for j in jobs]
    with FigureWorkers(2) as w:
        os.killpg(w._pid, signal.SIGKILL)
        os.waitpid(w._pid, 0)
        assert render(jobs, w) == want
    with FigureWorkers(2) as w:
        assert render([], w) == []


def test_a_figure_that_fails_raises_in_the_main_process():
    bad = FigureJob("x.png", "spectrum", (np.zeros((2, 2)), 1, 1e-7))
    with FigureWorkers(2) as w, pytest.raises(ValueError, match="singular_values"):
        render([_spectrum_job(0), bad], w)


def test_workers_ignore_sigint():
    # Ctrl-C reaches the whole process group of a terminal: the main process cleans up
    # and stops the workers; a worker must not die half-way on its own.
    with FigureWorkers(2) as w:
        time.sleep(0.2)
        os.killpg(w._pid, signal.SIGINT)
        assert render([_spectrum_job(0), _spectrum_job(1)], w) == [
            render_png(_spectrum_job(0)), render_png(_spectrum_job(1))]
        assert w._done                               # both came from the workers


def test_no_workers_renders_in_process():
    with FigureWorkers(0) as w:
        assert w.count == 0
        assert render([_spectrum_job(0)], w) == [render_png(_spectrum_job(0))]
    assert render([_spectrum_job(0)]) == [render_png(_spectrum_job(0))]


def test_the_main_process_never_loads_matplotlib():
    # The CLI's parent sends jobs only: matplotlib loads in the workers, while it calibrates.
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from hipcal.report.workers import FigureJob, FigureWorkers, render\n"
            "with FigureWorkers(2) as w:\n"
            "    out = render([FigureJob('s.png', 'spectrum', (np.r_[3.0, 1.0, 0.0], 2, 1e-7))]"
            ", w)\n"
            "assert out[0][:4] == b'\\x89PNG' and w._done\n"
            "print('matplotlib' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(
                           Path(__file__).resolve().parents[1] / "src")))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "False"


def test_workers_only_where_a_cpu_is_free(monkeypatch):
    from hipcal.report import workers as w

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(w, "_others_running", lambda: 0.0)
    assert w._default_count() == 2
    monkeypatch.setattr(w, "_others_running", lambda: 1.0)        # busy: take turns
    assert w._default_count() == 0 and FigureWorkers().count == 0
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(4)))
    assert w._default_count() == 2
    monkeypatch.setattr(w, "_others_running", lambda: 0.0)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})      # one CPU
    assert w._default_count() == 0


def test_a_moment_of_load_does_not_count_as_busy(monkeypatch):
    # One look at the run queue may catch a thread that runs for a millisecond; the
    # machine is busy only if every look says so.
    from hipcal.report import workers as w

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    monkeypatch.setattr(w, "BUSY_LOOK_INTERVAL_S", 0.0)
    looks = iter([1.0, 0.0])
    monkeypatch.setattr(w, "_others_running", lambda: next(looks))
    assert w._default_count() == 2
    seen = []
    monkeypatch.setattr(w, "_others_running", lambda: seen.append(1) or 1.0)
    assert w._default_count() == 0 and len(seen) == w.BUSY_LOOKS


def test_workers_do_not_collect_cycles(monkeypatch):
    # A worker draws a few figures and exits: no cyclic collection (each would walk the
    # artists and the objects inherited from the main process).
    import gc

    from hipcal.report import workers as w

    states = []
    monkeypatch.setattr(w, "_warm_up", lambda: states.append(gc.isenabled()))
    monkeypatch.setattr(w, "_serve", lambda *fds: None)
    monkeypatch.setattr(w, "_only", lambda fds, k: None)
    monkeypatch.setattr(w.os, "setpgid", lambda *a: None)
    monkeypatch.setattr(w.signal, "signal", lambda *a: None)
    monkeypatch.setattr(w.os, "_exit", lambda code: states.append(code))
    enabled = gc.isenabled()
    try:
        w._worker_main([(-1, -1)])
    finally:
        if enabled:
            gc.enable()
    assert states == [False, 0]


def test_rendering_in_process_pauses_the_collector(monkeypatch):
    import gc

    from hipcal.report import workers as w

    states = []
    monkeypatch.setattr(w, "render_png", lambda job: states.append(gc.isenabled()) or b"png")
    enabled = gc.isenabled()
    gc.enable()
    try:
        assert w.render([_spectrum_job(0), _spectrum_job(1)]) == [b"png", b"png"]
        assert states == [False, False] and gc.isenabled()      # restored after
        gc.disable()
        w.render([_spectrum_job(0)])
        assert not gc.isenabled()                               # as it was
    finally:
        (gc.enable if enabled else gc.disable)()


def test_own_threads_do_not_count_as_other_load(monkeypatch):
    # numpy's OpenBLAS threads spin for ~40 ms after its import: a running thread of
    # this process is no reason to draw the figures in process.
    import hashlib
    import threading

    from hipcal.report import workers as w

    monkeypatch.setattr(w, "_run_queue", lambda: 3)
    monkeypatch.setattr(w, "_own_running", lambda: 2)
    assert w._others_running() == 1.0
    monkeypatch.setattr(w, "_own_running", lambda: 4)
    assert w._others_running() == 0.0
    monkeypatch.undo()
    if not os.path.exists("/proc/self/task"):
        return
    stop = threading.Event()

    def busy() -> None:                 # hashing large data runs without the GIL
        data = bytes(1 << 24)
        while not stop.is_set():
            hashlib.sha256(data).digest()

    t = threading.Thread(target=busy)
    t.start()
    try:
        end = time.monotonic() + 5.0
        seen = 1
        while seen < 2 and time.monotonic() < end:
            seen = max(seen, w._own_running())
    finally:
        stop.set()
        t.join()
    assert seen >= 2


def test_others_running_reads_the_run_queue():
    from hipcal.report import workers as w

    n = w._others_running()
    assert n >= 0.0 and n == int(n) or not os.path.exists("/proc/loadavg")


def test_a_hanging_worker_times_out(monkeypatch):
    from hipcal.report import figures as f
    from hipcal.report import workers as w

    parent = os.getpid()

    def slow_in_a_worker(*args):
        if os.getpid() != parent:
            time.sleep(60)
        return f.DRAW["spectrum"](*args)

    monkeypatch.setitem(f.DRAW, "slow", slow_in_a_worker)
    monkeypatch.setattr(w, "TIMEOUT_S", 1.5)
    job = FigureJob("x.png", "slow", _spectrum_job(0).args)
    t0 = time.perf_counter()
    with FigureWorkers(2) as workers:
        assert render([job, _spectrum_job(1)], workers) == [render_png(_spectrum_job(0)),
                                                            render_png(_spectrum_job(1))]
        assert not workers._done
    assert time.perf_counter() - t0 < 30.0        # not the worker's 60 s


def test_figures_handed_over_during_the_calibration_are_the_reports(handed, serial,
                                                                    tmp_path):
    # hipcal calibrate submits the figures from calibrate(on_figures=...), before the
    # calibration ends: the same jobs as the report's, used as they are by write_report.
    import pickle

    cal, early_cal = handed
    assert early_cal.gait is cal.gait and early_cal.attitude_errors is cal.attitude_errors
    early, final = figures(early_cal)[2], figures(cal)[2]
    assert [pickle.dumps(j) for j in early] == [pickle.dumps(j) for j in final]
    files, serial = serial
    forked = tmp_path / "forked"
    forked.mkdir()
    with FigureWorkers(2) as workers:
        workers.submit(early)
        assert workers.submitted(final) == [True] * len(final)
        write_report(cal, forked, workers=workers)
        assert workers._done                         # every PNG came from the workers
    for p in files:
        assert (forked / p.name).read_bytes() == p.read_bytes(), p.name


def test_a_job_other_than_the_submitted_one_is_rendered_here():
    jobs = [_spectrum_job(2), _spectrum_job(1)]
    with FigureWorkers(2) as w:
        w.submit([_spectrum_job(0), _spectrum_job(1)])
        w.submit(jobs)                                   # sends nothing: submitted once
        assert w.submitted(jobs) == [False, True]
        assert w.submitted(jobs + [_spectrum_job(3)]) == [False, True, False]
        assert render(jobs, w) == [render_png(j) for j in jobs]
        assert w.collect(3) == w.collect(2) + [None]      # answered once, kept
    assert render_png(_spectrum_job(2)) != render_png(_spectrum_job(0))


def test_request_pipes_hold_a_whole_report():
    # Submitted while the workers may still be warming up: the write must not wait.
    fcntl = pytest.importorskip("fcntl")
    if not hasattr(fcntl, "F_GETPIPE_SZ"):
        pytest.skip("no F_GETPIPE_SZ here")
    from hipcal.report import workers as w

    big = FigureJob("big.png", "spectrum", (np.r_[np.logspace(3, -2, 40_000), 0.0], 10, 1e-7))
    with FigureWorkers(2) as workers:
        sizes = [fcntl.fcntl(req, fcntl.F_GETPIPE_SZ) for req, _ in workers._pipes]
        if min(sizes) < w.PIPE_BYTES:
            pytest.skip("the system caps pipes below PIPE_BYTES")
        t0 = time.perf_counter()
        workers.submit([big, _spectrum_job(0)])         # ~320 kB: more than a default pipe
        assert time.perf_counter() - t0 < 0.5
        assert workers.collect(2)[1] == render_png(_spectrum_job(0))
