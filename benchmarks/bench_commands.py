"""Whole-command wall time and peak memory: what the user waits for (issue 13).

Run:  python benchmarks/bench_commands.py [--quick] [--only NAME[,NAME]]

Not a test (pytest collects only tests/). Every figure is a subprocess running
the installed ``hipcal`` console script, CSV in and out, report and figures
included, measured with ``/usr/bin/time`` (wall seconds, peak resident memory).
Inputs are made first (outside the timing) in a temporary folder. Each command
runs once to warm the numba cache, then ``REPEATS`` times; the best is printed
beside the goal, with the machine's load average at the time.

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
HIPCAL = shutil.which("hipcal") or "hipcal"


def _attitudes_csv(path: Path, n: int, seed: int = 0) -> None:
    from hipcal.csvio import write_table
    from hipcal.motion import random_attitudes

    att = np.rad2deg(random_attitudes(n, seed=seed))
    write_table(path, ["alpha_deg", "beta_deg", "gamma_deg"], list(att.T))


def _prepare(folder: Path) -> dict[str, list[str]]:
    """Input files, and the command line of each benchmark."""
    from hipcal.machine import default_machine
    from hipcal.model import Model, write_model
    from hipcal.simulate import random_errors

    m = default_machine()
    write_model(folder / "model.json", Model(m, random_errors(m, seed=1)))
    _attitudes_csv(folder / "att100k.csv", 100_000)
    _attitudes_csv(folder / "att1m.csv", 1_000_000, seed=1)
    _attitudes_csv(folder / "att1.csv", 1, seed=2)
    subprocess.run([HIPCAL, "ik", str(folder / "att100k.csv"), "-o", str(folder / "mod100k.csv"),
                    "--force"], check=True, capture_output=True)
    subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1", "--poses", "gait:20",
                    "-o", str(folder / "d20.csv")], check=True, capture_output=True)
    subprocess.run([HIPCAL, "simulate", "--random-errors", "--seed", "1",
                    "--poses", "random:1000", "-o", str(folder / "d1000.csv")], check=True,
                   capture_output=True)
    f = str(folder)
    return {
        "help (cold start)": ([HIPCAL, "--help"], 0.3),
        "ik, 1 pose": ([HIPCAL, "ik", f + "/att1.csv", "-o", f + "/o1.csv"], 0.6),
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated benchmark names (substring match)")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        benches = _prepare(folder)
        print(f"hipcal {HIPCAL}; {os.cpu_count()} cores; load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"{'command':45s} {'goal s':>7s} {'best s':>7s} {'peak MB':>8s}  exit")
        for name, (cmd, goal) in benches.items():
            if args.only and not any(s in name for s in args.only.split(",")):
                continue
            _time(cmd, folder)                        # warm-up (numba cache, page cache)
            runs = [_time(cmd, folder) for _ in range(args.repeats)]
            wall = min(r[0] for r in runs)
            peak = max(r[1] for r in runs)
            print(f"{name:45s} {goal:7.2f} {wall:7.2f} {peak:8.0f}  {runs[-1][2]}", flush=True)
        print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
