"""Whole-command wall time and peak memory: what the user waits for (issue 13).

Run:  python benchmarks/bench_commands.py [--quick] [--only NAME[,NAME]] [--large] [--figures]
      python benchmarks/bench_commands.py --cold-start [--repeats 5]
      python benchmarks/bench_commands.py --threshold

``--cold-start`` runs only the start-up figures (``--help``, one pose, one row,
each sub-command's ``--help``), with their small inputs; ``--threshold`` measures,
in fresh processes, numpy against numba (import and cache load included) for IK
and FK at growing N: where they cross is ``hipcal.backend.NUMBA_MIN_POSES_*``.
Before/after: run it under ``PYTHONPATH=<checkout>/src`` for each checkout.

Not a test (pytest collects only tests/). Every figure is a subprocess running
the installed ``hipcal`` console script, CSV in and out, report and figures
included, measured with ``/usr/bin/time`` (wall seconds, peak resident memory).
Inputs are made first (outside the timing) in a temporary folder. Each command
runs once to warm the numba cache, then ``REPEATS`` times; the best is printed
beside the goal, with the machine's load average at the time.

The ``--large`` entries (20,000-group calibration, 100,000-group identifiability,
the refused 10^6-pose plan; their goal is peak memory as much as time) take minutes:
they run only with ``--large``, once each, without a warm-up.

``--figures`` prints instead, in process, each report figure's rendering time
(20 groups x 2 platforms, best of ``REPEATS``) and the whole set rendered here
and by :class:`hipcal.report.workers.FigureWorkers` (what ``hipcal calibrate``
waits for after the calibration).

Exit status 0 always: this prints figures, it does not judge them; the README
table is copied from its output. For a "before" figure run it with another source
first on the path (``PYTHONPATH=/tmp/base/src python benchmarks/bench_commands.py
--only ik``): the subprocesses inherit it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPEATS = 3
#: Entries run only with --large, once (minutes each; memory goals: 4 GB, refusal).
LARGE = ("calibrate, 20000 groups, --compare none", "identifiability, 100000 groups",
         "plan --pool random:1000000 (refused)")
HIPCAL = shutil.which("hipcal") or "hipcal"


def _attitudes_csv(path: Path, n: int, seed: int = 0) -> None:
    from hipcal.csvio import write_table
    from hipcal.motion import random_attitudes

    att = np.rad2deg(random_attitudes(n, seed=seed))
    write_table(path, ["alpha_deg", "beta_deg", "gamma_deg"], list(att.T))


def _cold_start(folder: Path) -> dict[str, tuple[list[str], float | None]]:
    """The start-up benchmarks (issue 13, cold start) and their one-pose inputs."""
    _attitudes_csv(folder / "att1.csv", 1, seed=2)
    subprocess.run([HIPCAL, "ik", str(folder / "att1.csv"), "-o", str(folder / "mod1.csv"),
                    "--force"], check=True, capture_output=True)
    (folder / "traj3.csv").write_text("t_s,alpha_deg,beta_deg,gamma_deg\n0,0,0,0\n"
                                      "0.1,1,-2,3\n0.2,2,-4,6\n")
    f = str(folder)
    benches: dict[str, tuple[list[str], float | None]] = {
        "help (cold start)": ([HIPCAL, "--help"], 0.3),
        "ik, 1 pose": ([HIPCAL, "ik", f + "/att1.csv", "-o", f + "/o1.csv"], 0.6),
        "fk, 1 row": ([HIPCAL, "fk", f + "/mod1.csv", "-o", f + "/f1.csv"], None),
        "check, 3 samples": ([HIPCAL, "check", f + "/traj3.csv"], None),
    }
    for name in ("ik", "calibrate", "plan", "check", "show", "ingest"):
        benches[f"{name} --help"] = ([HIPCAL, name, "--help"], None)
    return benches


_THRESHOLD_CODE = """
import sys, time
t0 = time.perf_counter()
import numpy as np
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.simulate import random_errors
kind, backend, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
m = default_machine()
e = random_errors(m, seed=1)
att = random_attitudes(n, seed=0)
mods = inverse_kinematics(m, e, att, backend="numpy").modules if kind == "fk" else None
t0 = time.perf_counter()
if kind == "ik":
    inverse_kinematics(m, e, att, backend=backend)
else:
    forward_kinematics(m, e, mods, backend=backend)
print(time.perf_counter() - t0)
"""


def _threshold(repeats: int) -> None:
    """numpy vs numba (numba imported and its cached kernels loaded in the timing) in
    fresh processes, best of ``repeats``: the N where numba starts to pay."""
    run = [sys.executable, "-c", _THRESHOLD_CODE]
    for kind in ("ik", "fk"):
        subprocess.run([*run, kind, "numba", "10"], check=True, capture_output=True)  # cache
        print(f"{kind}: {'N':>8s} {'numpy s':>8s} {'numba s':>8s}  (numba: import + load + run)")
        for n in (100, 1_000, 3_000, 10_000, 30_000, 100_000):
            best = {}
            for backend in ("numpy", "numba"):
                best[backend] = min(float(subprocess.run([*run, kind, backend, str(n)],
                                                         check=True, capture_output=True,
                                                         text=True).stdout)
                                    for _ in range(repeats))
            print(f"{kind}: {n:8d} {best['numpy']:8.3f} {best['numba']:8.3f}", flush=True)


def _prepare(folder: Path, large: bool = False) -> dict[str, list[str]]:
    """Input files, and the command line of each benchmark."""
    from hipcal.machine import default_machine
    from hipcal.model import Model, write_model
    from hipcal.simulate import random_errors

    m = default_machine()
    write_model(folder / "model.json", Model(m, random_errors(m, seed=1)))
    _attitudes_csv(folder / "att100k.csv", 100_000)
    _attitudes_csv(folder / "att1m.csv", 1_000_000, seed=1)
    subprocess.run([HIPCAL, "ik", str(folder / "att100k.csv"), "-o", str(folder / "mod100k.csv"),
                    "--force"], check=True, capture_output=True)
    subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1", "--poses", "gait:20",
                    "-o", str(folder / "d20.csv")], check=True, capture_output=True)
    subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1",
                    "--poses", "random:1000", "-o", str(folder / "d1000.csv")], check=True,
                   capture_output=True)
    if large:
        for n in (20_000, 100_000):
            subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1", "--poses",
                            f"random:{n}", "-o", str(folder / f"d{n}.csv")], check=True,
                           capture_output=True)
    f = str(folder)
    return {
        "ik --model, 100k poses": ([HIPCAL, "ik", "--model", f + "/model.json", "--platform",
                                    "1", f + "/att100k.csv", "-o", f + "/o100k.csv",
                                    "--force"], 1.0),
        "ik --model, 1M poses": ([HIPCAL, "ik", "--model", f + "/model.json", "--platform", "1",
                                  f + "/att1m.csv", "-o", f + "/o1m.csv", "--force"], 5.0),
        "fk, 100k rows": ([HIPCAL, "fk", f + "/mod100k.csv", "-o", f + "/f100k.csv"], 1.0),
        # trajectory and check share the ik path (commands, FK of platform 2, limits);
        # no goal of their own in issue 13: that of ik on as many poses
        "trajectory --model, 100k samples": ([HIPCAL, "trajectory", "--model",
                                              f + "/model.json", "--rate-hz", "100000",
                                              "-o", f + "/t100k.csv", "--force"], 1.0),
        "check --model, 100k samples": ([HIPCAL, "check", "--model", f + "/model.json",
                                         "--rate-hz", "100000"], 1.0),
        "calibrate, 20 groups x 2 platforms": ([HIPCAL, "calibrate", f + "/d20.csv", "--out",
                                                f + "/c20"], 2.0),
        "calibrate (bundled example)": ([HIPCAL, "calibrate", "--out", f + "/cex"], 3.0),
        "calibrate --example paper": ([HIPCAL, "calibrate", "--example", "paper", "--out",
                                       f + "/cpaper", "--force"], 3.0),
        "calibrate, 1000 groups, --compare none": ([HIPCAL, "calibrate", f + "/d1000.csv",
                                                    "--compare", "none", "--out",
                                                    f + "/c1000"], 10.0),
        "plan, 10 of random:2000": ([HIPCAL, "plan", "--groups", "10", "-o",
                                     f + "/plan.csv"], 5.0),
        LARGE[0]: ([HIPCAL, "calibrate", f + "/d20000.csv", "--compare", "none", "--out",
                    f + "/c20000"], 180.0),
        LARGE[1]: ([HIPCAL, "identifiability", f + "/d100000.csv"], 60.0),
        LARGE[2]: ([HIPCAL, "plan", "--pool", "random:1000000", "-o", f + "/p1m.csv"], 2.0),
    }


def _time(cmd: list[str], cwd: Path) -> tuple[float, float, int]:
    """(wall s, peak MB, exit code) of one run."""
    out = cwd / "time.txt"
    t0 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-f", "%e %M", "-o", str(out), *cmd], cwd=cwd,
                       capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak_kb = float(out.read_text().split()[-1]) if out.exists() else float("nan")
    return wall, peak_kb / 1024.0, p.returncode


def _figures(folder: Path, repeats: int) -> None:
    """Each report figure's rendering time in process, then the set serially and forked."""
    from hipcal.calibrate import calibrate
    from hipcal.data import read_dataset
    from hipcal.machine import default_machine
    from hipcal.report.sections import figures
    from hipcal.report.workers import FigureWorkers, render, render_png

    subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1", "--poses",
                    "random:20", "--platforms", "1,2", "-o", str(folder / "d20.csv")],
                   check=True, capture_output=True)
    m = default_machine()
    cal = calibrate(m, read_dataset(folder / "d20.csv", m.n_platforms), compare=())
    _, _, jobs = figures(cal)
    render_png(jobs[-1])                                  # load matplotlib and its fonts
    print(f"report figures in process; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for job in jobs:
        best = min(_wall(lambda job=job: render_png(job)) for _ in range(repeats))
        print(f"  {job.file:28s} {best:6.3f} s")
    serial = min(_wall(lambda: render(jobs)) for _ in range(repeats))
    forked = []
    for _ in range(repeats):
        with FigureWorkers(2) as workers:                # started even on a busy machine
            time.sleep(1.0)                               # the calibration, in the CLI
            forked.append(_wall(lambda workers=workers: render(jobs, workers)))
    print(f"  {'all, one after the other':28s} {serial:6.3f} s")
    print(f"  {'all, by the workers':28s} {min(forked):6.3f} s")


def _wall(f: object) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated benchmark names (substring match)")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    ap.add_argument("--cold-start", action="store_true",
                    help="only the start-up figures (help, one pose, one row)")
    ap.add_argument("--threshold", action="store_true",
                    help="numpy vs cached numba by N, in fresh processes")
    ap.add_argument("--large", action="store_true", help="also the minutes-long entries")
    ap.add_argument("--figures", action="store_true",
                    help="time each report figure in process instead")
    args = ap.parse_args()
    if args.threshold:
        _threshold(args.repeats)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.figures:
            _figures(folder, args.repeats)
            return 0
        benches = _cold_start(folder)
        if not args.cold_start:
            benches.update(_prepare(folder, args.large))
        print(f"hipcal {HIPCAL}; {os.cpu_count()} cores; load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"{'command':45s} {'goal s':>7s} {'best s':>7s} {'peak MB':>8s}  exit")
        for name, (cmd, goal) in benches.items():
            if args.only and not any(s in name for s in args.only.split(",")):
                continue
            if name in LARGE and not args.large:
                continue
            if name not in LARGE:
                _time(cmd, folder)                    # warm-up (numba cache, page cache)
            runs = [_time(cmd, folder) for _ in range(1 if name in LARGE else args.repeats)]
            wall = min(r[0] for r in runs)
            peak = max(r[1] for r in runs)
            goal_s = f"{goal:7.2f}" if goal is not None else f"{'-':>7s}"
            print(f"{name:45s} {goal_s} {wall:7.2f} {peak:8.0f}  {runs[-1][2]}", flush=True)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
