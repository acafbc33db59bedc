"""Time to plan 10 calibration groups from a pool of 2000 candidate poses (issue 4).

Run:  python benchmarks/bench_plan.py

Not a test (pytest collects only tests/). The whole of
:func:`hipcal.plan.plan_poses` on the default machine: the random:2000 pool with
its feasibility checks for both platforms (IK, S-joint rotation, stroke,
conditioning), the whitened prior-scaled attitude Jacobian of every pool pose, the
greedy D-optimal selection and the Fedorov exchange passes. A warm-up plan on a
small pool comes first so that numba's compile (or cache load) time is excluded;
the figure is the best of 3 runs, the first (cold) run is printed too.

Also printed (issue 13): the feasibility checks of a random:100000 pool, done in
chunks of :data:`hipcal.plan.pool.POOL_CHUNK` poses (bounded memory), and the time
to refuse random:1000000, whose information would exceed
:data:`hipcal.plan.selection.PLAN_MEMORY_BYTES` (the refusal comes before any work).

Target: <= 5 s on the project machine (2 cores). Exit status 1 if missed.
"""

from __future__ import annotations

import sys
import time

from hipcal.errors import InputError
from hipcal.machine import default_machine
from hipcal.plan import candidate_pool, plan_poses

TARGET_S = 5.0
REPEATS = 3


def main() -> int:
    machine = default_machine()
    plan_poses(machine, 3, pool="random:20")            # warm-up (numba, imports)
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        plan = plan_poses(machine, 10, pool="random:2000", seed=0)
        times.append(time.perf_counter() - t0)
    sel = plan.selection
    best = min(times)
    print(f"plan 10 groups from random:2000 (criterion d): best {best:.3f} s, first "
          f"{times[0]:.3f} s (selection {sel.time_s:.3f} s: {sel.swaps} exchange(s) in "
          f"{sel.passes} pass(es)); log det {sel.value:.2f}; {plan.pool.summary()}")
    t0 = time.perf_counter()
    big = candidate_pool(machine, "random:100000")
    print(f"pool random:100000 in chunks: {time.perf_counter() - t0:.2f} s, {len(big)} feasible")
    t0 = time.perf_counter()
    try:
        plan_poses(machine, 10, pool="random:1000000")
    except InputError as exc:
        print(f"random:1000000 refused in {time.perf_counter() - t0:.3f} s: {exc.reason}")
    ok = best <= TARGET_S
    print(f"target <= {TARGET_S:g} s: {'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
