"""Throughput of IK and FK with errors (SPEC §5), in poses per second.

Run:  python benchmarks/bench_kinematics.py

Not a test (pytest collects only tests/). Random workspace poses
(``hipcal.motion.random_attitudes``), a random error vector (0.5 mm / 0.2 deg std,
all 123 parameters), platform 1. A warm-up call comes first so numba compile
(or cache load) time is excluded; each figure is the best of 5 runs in process CPU
time (one core; robust to the other processes of a loaded machine, whose load is
printed).

Single-threaded: the numba kernels are plain serial loops (no ``prange``), so
NUMBA_NUM_THREADS does not matter; it is set to 1 anyway before numba is imported.

Targets at N = 1e5 (numba backend), issue 13: IK >= 1,000,000 poses/s, FK >= 300,000
poses/s. Exit status 1 if a target is missed.

Then the pieces of ``hipcal ik --model M`` at N = 1e5 in process (issue 13): CSV read,
compensated commands (IK of platform 1, FK of platform 2), the limit check of both
platforms, CSV formatting, each the best of 3 (no targets: the whole-command figures
are benchmarks/bench_commands.py's).
"""

from __future__ import annotations

import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from hipcal.kinematics import OK, forward_kinematics, inverse_kinematics  # noqa: E402
from hipcal.machine import default_machine  # noqa: E402
from hipcal.motion import random_attitudes  # noqa: E402
from hipcal.params import ErrorParameters  # noqa: E402

TARGET_IK = 1_000_000.0
TARGET_FK = 300_000.0
SIZES = (1_000, 10_000, 100_000)
REPEATS = 5


def random_errors(seed: int = 1) -> ErrorParameters:
    z = ErrorParameters.zeros(2)
    std = np.where(z.is_angle, math.radians(0.2), 0.5)
    return z.with_values(np.random.default_rng(seed).normal(0.0, std))


def best_time(f, repeats: int = REPEATS) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.process_time()
        f()
        best = min(best, time.process_time() - t0)
    return best


def bench(machine, errors, n: int, backend: str) -> tuple[float, float]:
    att = random_attitudes(n, seed=n)
    ik = inverse_kinematics(machine, errors, att, platform=1, backend=backend)
    if not (ik.status == OK).all():
        raise RuntimeError(f"IK failed on {(ik.status != OK).sum()} of {n} poses")
    modules = ik.modules
    fk = forward_kinematics(machine, errors, modules, platform=1, backend=backend)
    if not (fk.status == OK).all():
        raise RuntimeError(f"FK failed on {(fk.status != OK).sum()} of {n} poses")
    if np.abs(fk.attitudes - att).max() > 1e-10:
        raise RuntimeError("FK(IK(theta)) != theta")
    t_ik = best_time(lambda: inverse_kinematics(machine, errors, att, platform=1,
                                                backend=backend))
    t_fk = best_time(lambda: forward_kinematics(machine, errors, modules, platform=1,
                                                backend=backend))
    return n / t_ik, n / t_fk


def bench_pipeline(machine, errors, n: int = 100_000) -> None:
    """Seconds of each stage of ``hipcal ik --model`` on ``n`` poses, in process."""
    import tempfile
    from pathlib import Path

    from hipcal.compensate import command_modules
    from hipcal.csvio import format_rows, read_table, write_table
    from hipcal.limits import check_poses

    att = random_attitudes(n, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "att.csv"
        write_table(path, ["alpha_deg", "beta_deg", "gamma_deg"], list(np.rad2deg(att).T))
        t_read = best_time(lambda: read_table(path))
    cmd = command_modules(machine, errors, att, platform=1)
    stages = {
        "CSV read": t_read,
        "commands (IK p1 + FK p2)": best_time(lambda: command_modules(machine, errors, att,
                                                                      platform=1)),
        "limit check (both platforms)": best_time(lambda: check_poses(
            machine, errors, att, modules=cmd.modules, reached=cmd.reached, joints=cmd.q,
            legs=cmd.legs)),
        "CSV format": best_time(lambda: format_rows(list(cmd.modules.T))),
    }
    print(f"hipcal ik --model pieces at N={n:,} (s, best of {REPEATS})")
    for name, sec in stages.items():
        print(f"  {name:32s} {sec:7.3f}")
    print(f"  {'total':32s} {sum(stages.values()):7.3f}")


def main() -> int:
    machine = default_machine()
    errors = random_errors()
    # Warm-up: numba compile or cache load, excluded from the timings.
    warm = random_attitudes(10, seed=0)
    for backend in ("numba", "numpy"):
        ik = inverse_kinematics(machine, errors, warm, backend=backend)
        forward_kinematics(machine, errors, ik.modules, backend=backend)

    print(f"IK / FK with errors, platform 1, single thread, best of {REPEATS} in CPU time "
          f"(poses/s); load average {os.getloadavg()[0]:.1f}")
    print(f"{'backend':>8} {'N':>8} {'IK':>12} {'FK':>12}")
    results = {}
    for n in SIZES:
        ik_rate, fk_rate = bench(machine, errors, n, "numba")
        results[n] = (ik_rate, fk_rate)
        print(f"{'numba':>8} {n:>8} {ik_rate:>12,.0f} {fk_rate:>12,.0f}")
    ik_rate, fk_rate = bench(machine, errors, 10_000, "numpy")
    print(f"{'numpy':>8} {10_000:>8} {ik_rate:>12,.0f} {fk_rate:>12,.0f}   (reference)")

    bench_pipeline(machine, errors)
    ik_rate, fk_rate = results[100_000]
    ok_ik = ik_rate >= TARGET_IK
    ok_fk = fk_rate >= TARGET_FK
    print(f"IK at N=1e5: {ik_rate:,.0f} poses/s, target {TARGET_IK:,.0f}: "
          f"{'PASS' if ok_ik else 'FAIL'}")
    print(f"FK at N=1e5: {fk_rate:,.0f} poses/s, target {TARGET_FK:,.0f}: "
          f"{'PASS' if ok_fk else 'FAIL'}")
    return 0 if (ok_ik and ok_fk) else 1


if __name__ == "__main__":
    sys.exit(main())
