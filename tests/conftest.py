"""Session-wide test settings (issue 13: the suite's time).

- BLAS on one thread in the test process. The suite's dense algebra is small (123 x 123
  normal matrices, SVDs of a few hundred rows): on this 2-core machine two OpenBLAS
  threads contend more than they help (an ``estimate()`` on the sensor campaign: 0.1 s of
  CPU on one thread, 0.25-0.85 s on two, with bit-identical results), and with two xdist
  workers they would contend with each other as well. The command line does the same
  for ``calibrate`` (:func:`hipcal.blas.small_algebra`); subprocesses are not affected.
- Byte-code caches are written even under PYTHONDONTWRITEBYTECODE (below).
- Under pytest-xdist, the test files are handed out longest first (a greedy longest-first
  schedule balances the two workers' ends): each run records every test's time in
  pytest's cache (``.pytest_cache``, key :data:`DURATIONS_KEY`) and the next run orders
  the files by the sum over their tests; a test not yet timed counts
  :data:`UNTIMED_SECONDS` (a ``slow`` case :data:`UNTIMED_SLOW_SECONDS`), so that a fresh
  checkout starts with the slow files and then the files with most tests. The controller
  reads the times once and hands them to the workers (identical collections, whatever
  another session writes meanwhile); xdist's own reordering by number of tests is
  switched off for this. In one process the order is as collected.
- Under pytest-xdist, on a cold numba cache (a fresh checkout, a changed kernel module),
  the controller compiles the kernels once in a subprocess before the workers start, so
  that two workers do not compile the same kernels side by side into the same cache.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# Byte-code caches (__pycache__, git-ignored) for the test run even where the environment
# says PYTHONDONTWRITEBYTECODE: without them every test process compiles the test modules
# and their assertion rewrites again (collection: 6.5 s of CPU, 2.6 s cached) and every
# ``hipcal`` subprocess compiles the package's modules again (~0.1 s of CPU each).
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)


@pytest.fixture(scope="session", autouse=True)
def _one_blas_thread() -> Iterator[None]:
    """Every BLAS library loaded in the test process runs on one thread (scipy's own
    OpenBLAS is loaded first so that it is limited too)."""
    try:
        import scipy.linalg  # noqa: F401 - loads scipy's BLAS, so that the limit covers it
        from threadpoolctl import threadpool_limits
    except ImportError:         # threadpoolctl is a dependency; without it, as before
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _is_xdist_controller(config: pytest.Config) -> bool:
    n = getattr(config.option, "numprocesses", None)
    return bool(n) and not hasattr(config, "workerinput")


def _kernel_cache_is_warm() -> bool:
    """True when every module with numba kernels (``jit.Kernels``) has cache index files
    (``__pycache__/<module>.*.nbi``) newer than its source: numba rewrites them when it
    compiles after a change of the source. A heuristic that costs no import."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return False
    package = SRC / "hipcal"
    for source in package.glob("*.py"):
        if "jit.Kernels(" not in source.read_text(encoding="utf-8"):
            continue
        index = list((package / "__pycache__").glob(f"{source.stem}.*.nbi"))
        if not index or min(f.stat().st_mtime for f in index) < source.stat().st_mtime:
            return False
    return True


def pytest_sessionstart(session: pytest.Session) -> None:
    """Under xdist, with a cold numba cache, compile the kernels once in a subprocess
    before the workers start (~10 s on a fresh checkout, which the first worker to need
    them would pay; both would, side by side, without this)."""
    if not _is_xdist_controller(session.config) or _kernel_cache_is_warm():
        return
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(SRC), *filter(None, [os.environ.get("PYTHONPATH")])]))
    # jit.warm(): every kinematics kernel; a joint-usage pass above limits._NUMBA_MIN
    # poses: the compiled limit kernels.
    code = ("from hipcal import jit, limits, machine, motion\n"
            "jit.warm()\n"
            "m = machine.default_machine()\n"
            "limits.joint_usage(m, None, motion.random_attitudes(20_000, seed=0))\n")
    subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                   timeout=600, check=False)


#: Cache key of the recorded test times: {node id: seconds of setup + call + teardown}.
DURATIONS_KEY = "hipcal/test_seconds"
#: Assumed time of a test not yet timed, s (the suite's median is ~0.02 s).
UNTIMED_SECONDS = 0.05
#: Assumed time of a ``slow`` case not yet timed, s ("seconds", pyproject's marker).
UNTIMED_SLOW_SECONDS = 2.0


class _TestSeconds:
    """Adds up each test's phases as the reports arrive (in the xdist controller, from
    both workers) and merges them into the cache at the end: tests that did not run keep
    their earlier time, so a partial run (-k, one file) leaves the others' as they were."""

    def __init__(self, cache: pytest.Cache) -> None:
        self.cache = cache
        self.seconds: dict[str, float] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        self.seconds[report.nodeid] = self.seconds.get(report.nodeid, 0.0) + report.duration

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        if not self.seconds:
            return
        known = self.cache.get(DURATIONS_KEY, {})
        if not isinstance(known, dict):
            known = {}
        known.update({k: round(v, 3) for k, v in self.seconds.items()})
        self.cache.set(DURATIONS_KEY, known)


_SECONDS = pytest.StashKey[dict]()


#: The times shipped with the tests (the slower ones, seconds on the 2-core machine): a
#: fresh clone (CI) has no cache, and without them its files would go out in collection
#: order (the suite took 87-89 s there against 76-81 s sorted). Refresh after a change
#: of the slow tests with ``python tests/conftest.py`` (from the cache of a full run).
SHIPPED_SECONDS = Path(__file__).with_name("test_seconds.json")
#: Shortest time kept in :data:`SHIPPED_SECONDS` (the rest count UNTIMED_SECONDS), s.
SHIPPED_MIN_SECONDS = 0.1


def _shipped_seconds(path: Path = SHIPPED_SECONDS) -> dict[str, float]:
    try:
        seconds = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return seconds if isinstance(seconds, dict) else {}


def _recorded_seconds(config: pytest.Config) -> dict[str, float]:
    """The shipped times, updated by this checkout's cache (its own runs' times)."""
    cache = getattr(config, "cache", None)
    seconds = cache.get(DURATIONS_KEY, {}) if cache is not None else {}
    return {**_shipped_seconds(), **(seconds if isinstance(seconds, dict) else {})}


def pytest_configure(config: pytest.Config) -> None:
    """Record the test times (outside xdist workers); under xdist, keep the order the
    workers sort (:func:`pytest_collection_modifyitems`) instead of xdist's reordering
    of the files by their number of tests (xdist >= 3.6; older versions keep it)."""
    if hasattr(config, "workerinput"):
        return
    cache = getattr(config, "cache", None)
    if cache is not None:
        config.pluginmanager.register(_TestSeconds(cache), "hipcal-test-seconds")
    if _is_xdist_controller(config) and hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """xdist controller, per worker: the recorded times, read once for all workers."""
    stash = node.config.stash
    if _SECONDS not in stash:
        stash[_SECONDS] = _recorded_seconds(node.config)
    node.workerinput[DURATIONS_KEY] = stash[_SECONDS]


def file_order(items: list[pytest.Item], seconds: dict[str, float]) -> list[pytest.Item]:
    """``items`` with the files longest first by the sum of their tests' ``seconds``
    (untimed tests: :data:`UNTIMED_SECONDS`, slow ones :data:`UNTIMED_SLOW_SECONDS`);
    the tests of a file keep their order, and equal files their collection order."""
    cost: dict[Path, float] = {}
    for item in items:
        default = UNTIMED_SLOW_SECONDS if item.get_closest_marker("slow") else UNTIMED_SECONDS
        t = seconds.get(item.nodeid, default)
        t = t if isinstance(t, int | float) and math.isfinite(t) and t >= 0 else default
        cost[item.path] = cost.get(item.path, 0.0) + float(t)
    return sorted(items, key=lambda item: -cost[item.path])


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """In an xdist worker: the test files longest first (:func:`file_order`, with the
    times the controller handed over: every worker sorts the same collection the same
    way, as xdist requires)."""
    if not hasattr(config, "workerinput"):
        return
    seconds = config.workerinput.get(DURATIONS_KEY)
    items[:] = file_order(items, seconds if isinstance(seconds, dict) else {})


if __name__ == "__main__":  # pragma: no cover - refreshes SHIPPED_SECONDS
    root = Path(__file__).resolve().parents[1]
    cache_file = root / ".pytest_cache" / "v" / DURATIONS_KEY
    recorded = json.loads(cache_file.read_text(encoding="utf-8"))
    kept = {k: round(v, 1) for k, v in sorted(recorded.items()) if v >= SHIPPED_MIN_SECONDS}
    SHIPPED_SECONDS.write_text(json.dumps(kept, indent=0) + "\n", encoding="utf-8")
    print(f"{SHIPPED_SECONDS}: {len(kept)} of {len(recorded)} tests")
