"""Wall time of one calibration (SPEC §7, issue 3 item 9; issue 13).

Run:  python benchmarks/bench_calibrate.py [--large]

Not a test (pytest collects only tests/). Times
``calibrate(machine, dataset, method="map", compare=())`` as the CLI runs it, one
BLAS thread (:func:`hipcal.blas.small_algebra`), on a simulated dataset of 20
groups of the ``iso14242-paper`` gait (``gait:20``), both platforms measured, 5
repeats, attitude noise 0.003 deg, displacement noise 0.001 mm, true errors drawn
from the priors (seed 1). A warm-up run comes first so numba compile (or cache
load) time is excluded; the figure is the best of 3 runs. The prediction's
evaluation sets (one per machine and process) are cleared before every run, so
each run pays what the CLI's single run pays.

The goal figure is the calibration core: identifiability + map + leave-one-group-out
(linearised folds, the default; ``--loo exact`` of the CLI refits per group) + the
design's accuracy prediction the report adds. The whole of ``calibrate()`` (with the
verdict, the two-station trade-off and the shim advice) and the default
``--compare paper`` run are printed beside it. ``--large`` adds 1,000 random groups
x 2 platforms (``--compare none``) in process, one run.

Target: core <= 0.3 s wall on the 2-core development machine (issue 13; the paper's
MATLAB run took 20 min). Exit status 1 if the target is missed.

Measured 2026-12-15 on the 2-core machine shared with other jobs (base = dbe1ef3, back
to back; timings swing 2x with the load):
- load 4-5, evaluation sets warm: core 0.159 s -> 0.085 s, calibrate() 0.318 -> 0.250 s;
- load 6-8, evaluation sets cold (as here): core 0.41-0.54 s -> 0.25-0.36 s, calibrate()
  0.75-1.05 s -> 0.61-0.85 s (the rest is the two-station trade-off and shim advice);
- 1,000 random groups x 2 platforms in process (load 5): 20.5 s (42 LM iterations,
  843 MB peak) -> 3.3 s (6 iterations, 264 MB); the whole ``hipcal calibrate --compare
  none`` 29.2 s / 887 MB -> 11.8 s / 299 MB (report figures and imports are most of it);
- 20,000 groups: MemoryError -> ``hipcal calibrate --compare none`` 131 s, 1.39 GB peak
  (load 5-7); ``hipcal identifiability`` on 100,000 groups: MemoryError -> 21 s, 628 MB.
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
CORE = ("identifiability", "estimate_map", "validate_map", "prediction")


def _best(machine, dataset, compare):
    import hipcal.predict

    clear = getattr(getattr(hipcal.predict, "_evaluation_set", None), "cache_clear", None)

    def run():
        if clear is not None:
            clear()                           # what one CLI process pays
        with small_algebra():
            return calibrate(machine, dataset, method="map", compare=compare)

    cal = run()                                   # warm-up: numba compile / cache load
    best, stages = math.inf, {}
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        cal = run()
        dt = time.perf_counter() - t0
        if dt < best:
            best, stages = dt, dict(cal.timings)
    return cal, best, stages


def main() -> int:
    machine = default_machine()
    sim = simulate(machine, random_errors(machine, seed=1), poses_from_spec(POSES),
                   noise_deg=0.003, noise_mm=0.001, repeats=5, seed=1)
    dataset = sim.dataset
    cal, best, stages = _best(machine, dataset, ())
    idn = cal.identifiability
    print(f"calibrate (identifiability + map + leave-one-group-out + prediction), {POSES}, "
          f"{dataset.n_groups} groups x {int(dataset.repeats[0])} repeats, "
          f"{dataset.n_platforms} platforms, {idn.n_residuals} scalar measurements, "
          f"rank {idn.rank}")
    print("  stages of the best run: " + ", ".join(f"{k} {v:.3f} s" for k, v in stages.items()))
    core = sum(stages.get(k, 0.0) for k in CORE)
    _, best_paper, _ = _best(machine, dataset, ("paper",))
    print(f"  whole calibrate(): {best:.3f} s; with the default --compare paper: "
          f"{best_paper:.3f} s")
    if "--large" in sys.argv[1:]:
        big = simulate(machine, random_errors(machine, seed=1), poses_from_spec("random:1000"),
                       seed=1).dataset
        t0 = time.perf_counter()
        with small_algebra():
            c = calibrate(machine, big, compare=())
        print(f"  1000 random groups x 2 platforms, --compare none: "
              f"{time.perf_counter() - t0:.2f} s ({c.estimate.iterations} LM iterations; "
              + ", ".join(f"{k} {v:.2f} s" for k, v in c.timings.items()) + ")")
    ok = core <= TARGET_S
    print(f"calibration core: {core:.3f} s (best of {REPEATS})  target <= {TARGET_S:g} s  "
          f"{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
