"""One BLAS thread for small dense algebra, unless the user chose (issue 13)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hipcal.blas import THREAD_VARIABLES, small_algebra


def test_small_algebra_limits_blas_to_one_thread(monkeypatch):
    threadpoolctl = pytest.importorskip("threadpoolctl")
    for v in THREAD_VARIABLES:
        monkeypatch.delenv(v, raising=False)
    with small_algebra():
        blas = [p for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]
        assert all(p["num_threads"] == 1 for p in blas)
        a = np.eye(3) * 2.0
        np.testing.assert_allclose(np.linalg.solve(a, np.ones(3)), 0.5)


def test_small_algebra_respects_the_users_thread_count(monkeypatch):
    threadpoolctl = pytest.importorskip("threadpoolctl")
    # Two threads first: the suite runs on one (tests/conftest.py), and a limit to one
    # could not be told from the user's choice then.
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = {p["filepath"]: p["num_threads"] for p in threadpoolctl.threadpool_info()
                  if p["user_api"] == "blas"}
        assert before and all(n == min(2, os.cpu_count() or 1) for n in before.values())
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
        with small_algebra():
            now = {p["filepath"]: p["num_threads"] for p in threadpoolctl.threadpool_info()
                   if p["user_api"] == "blas"}
    assert now == before
