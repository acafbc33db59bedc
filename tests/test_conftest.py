"""Tests of the suite's own scheduling (tests/conftest.py, issue 13): the files handed out
longest first by their recorded test times, the times merged into pytest's cache."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest
from conftest import (
    DURATIONS_KEY,
    SHIPPED_MIN_SECONDS,
    SHIPPED_SECONDS,
    UNTIMED_SECONDS,
    UNTIMED_SLOW_SECONDS,
    _recorded_seconds,
    _shipped_seconds,
    _TestSeconds,
    file_order,
    pytest_configure_node,
)


def _item(path: str, name: str, slow: bool = False) -> SimpleNamespace:
    return SimpleNamespace(path=Path(path), nodeid=f"{path}::{name}",
                           get_closest_marker=lambda mark: object() if slow and mark == "slow"
                           else None)


def _order(items) -> list[str]:
    return [i.nodeid for i in items]


def test_files_longest_first_tests_in_their_order():
    items = [_item("a.py", "t1"), _item("a.py", "t2"), _item("b.py", "t1"),
             _item("c.py", "t1"), _item("c.py", "t2")]
    seconds = {"a.py::t1": 1.0, "a.py::t2": 0.5, "b.py::t1": 3.0, "c.py::t1": 0.1,
               "c.py::t2": 0.1}
    assert _order(file_order(items, seconds)) == [
        "b.py::t1", "a.py::t1", "a.py::t2", "c.py::t1", "c.py::t2"]


def test_untimed_tests_count_a_default_and_slow_ones_more():
    # Nothing recorded (a fresh checkout): the file with a slow case first, then by the
    # number of tests; equal files keep their collection order.
    items = [_item("few.py", "t1"), _item("many.py", "t1"), _item("many.py", "t2"),
             _item("many.py", "t3"), _item("slow.py", "t1", slow=True),
             _item("same.py", "t1")]
    assert UNTIMED_SLOW_SECONDS > 3 * UNTIMED_SECONDS
    assert _order(file_order(items, {})) == [
        "slow.py::t1", "many.py::t1", "many.py::t2", "many.py::t3", "few.py::t1",
        "same.py::t1"]
    # A recorded time wins over the default, and a garbage entry counts as untimed.
    seconds = {"slow.py::t1": 0.01, "few.py::t1": 1.0, "same.py::t1": float("nan")}
    assert _order(file_order(items, seconds))[:2] == ["few.py::t1", "many.py::t1"]
    assert _order(file_order(items, seconds))[-1] == "slow.py::t1"


class _Cache:
    def __init__(self, value=None) -> None:
        self.data = {} if value is None else {DURATIONS_KEY: value}

    def get(self, key, default):
        return self.data.get(key, default)

    def set(self, key, value) -> None:
        self.data[key] = value


@pytest.mark.parametrize("earlier", [{"old.py::t": 4.0, "a.py::t": 9.0}, "not a dict"])
def test_times_add_up_the_phases_and_merge_into_the_cache(earlier):
    cache = _Cache(earlier)
    rec = _TestSeconds(cache)
    for phase_seconds in (0.25, 1.0, 0.0004):              # setup, call, teardown
        rec.pytest_runtest_logreport(SimpleNamespace(nodeid="a.py::t", duration=phase_seconds))
    rec.pytest_runtest_logreport(SimpleNamespace(nodeid="b.py::t", duration=2.0))
    rec.pytest_sessionfinish(None)
    expected = {"a.py::t": 1.25, "b.py::t": 2.0}
    if isinstance(earlier, dict):
        expected["old.py::t"] = 4.0                          # not run: kept
    assert cache.data[DURATIONS_KEY] == expected
    # A run that ran nothing leaves the cache alone.
    empty = _Cache({"x": 1.0})
    _TestSeconds(empty).pytest_sessionfinish(None)
    assert empty.data == {DURATIONS_KEY: {"x": 1.0}}


def test_every_worker_gets_the_times_read_once():
    cache = _Cache({"a.py::t": 1.5})
    config = SimpleNamespace(stash=pytest.Stash(), cache=cache)
    nodes = [SimpleNamespace(config=config, workerinput={}) for _ in range(2)]
    pytest_configure_node(nodes[0])
    cache.set(DURATIONS_KEY, {"a.py::t": 9.0})      # another session writes meanwhile
    pytest_configure_node(nodes[1])
    assert nodes[0].workerinput[DURATIONS_KEY] == {**_shipped_seconds(), "a.py::t": 1.5}
    assert nodes[1].workerinput[DURATIONS_KEY] == nodes[0].workerinput[DURATIONS_KEY]


def test_a_fresh_clone_sorts_by_the_shipped_times(tmp_path):
    """Without a cache (a fresh clone: CI) the shipped times order the files; this
    checkout's own times take precedence where it has them. The shipped file names test
    files of this suite and holds only the slower tests."""
    shipped = _shipped_seconds()
    assert len(shipped) > 50 and all(v >= SHIPPED_MIN_SECONDS for v in shipped.values())
    root = SHIPPED_SECONDS.parents[1]
    files = {k.split("::")[0] for k in shipped}
    assert all((root / f).is_file() for f in files), sorted(f for f in files
                                                             if not (root / f).is_file())
    some = next(iter(shipped))
    fresh = SimpleNamespace(cache=_Cache())
    assert _recorded_seconds(fresh) == shipped
    own = SimpleNamespace(cache=_Cache({some: 99.0, "new.py::t": 1.0}))
    assert _recorded_seconds(own) == {**shipped, some: 99.0, "new.py::t": 1.0}
    assert _shipped_seconds(tmp_path / "missing.json") == {}
    (tmp_path / "bad.json").write_text("[1, 2]")
    assert _shipped_seconds(tmp_path / "bad.json") == {}
