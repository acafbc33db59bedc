"""Wall time of one calibration (SPEC §7, issue 3 item 9).

Run:  python benchmarks/bench_calibrate.py

Not a test (pytest collects only tests/). Times
``calibrate(machine, dataset, method="map", compare=())``: the identifiability
analysis, the map estimation over all 123 parameters and leave-one-group-out
cross-validation (linearised folds, the default; ``--loo exact`` of the CLI refits
per group), one BLAS thread (:func:`hipcal.blas.small_algebra`, as the CLI), on a
simulated dataset of 20 groups of the ``iso14242-paper`` gait (``gait:20``), both
platforms measured, 5 repeats,
attitude noise 0.003 deg, displacement noise 0.001 mm, true errors drawn from
the priors (seed 1). A warm-up run comes first so numba compile (or cache load)
time is excluded; the figure is the best of 3 runs.

Target: <= 0.3 s wall on the 2-core development machine (issue 13; the paper's
MATLAB run took 20 min). Exit status 1 if the target is missed.
"""

from __future__ import annotations

import math
import sys
import time

from hipcal.blas import small_algebra
from hipcal.calibrate import calibrate
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.simulate import random_errors, simulate

TARGET_S = 0.3
REPEATS = 3
POSES = "gait:20"


def main() -> int:
    machine = default_machine()
    sim = simulate(machine, random_errors(machine, seed=1), poses_from_spec(POSES),
                   noise_deg=0.003, noise_mm=0.001, repeats=5, seed=1)
    dataset = sim.dataset

    def run():
        with small_algebra():
            return calibrate(machine, dataset, method="map", compare=())

    cal = run()                                   # warm-up: numba compile / cache load
    best, stages = math.inf, {}
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        cal = run()
        dt = time.perf_counter() - t0
        if dt < best:
            best, stages = dt, dict(cal.timings)
    idn = cal.identifiability
    print(f"calibrate (identifiability + map + leave-one-group-out), {POSES}, "
          f"{dataset.n_groups} groups x {int(dataset.repeats[0])} repeats, "
          f"{dataset.n_platforms} platforms, {idn.n_residuals} scalar measurements, "
          f"rank {idn.rank}")
    print("  stages of the best run: " + ", ".join(f"{k} {v:.3f} s" for k, v in stages.items()))
    ok = best <= TARGET_S
    print(f"calibrate: {best:.3f} s (best of {REPEATS})  target <= {TARGET_S:g} s  "
          f"{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
