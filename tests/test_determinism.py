"""Determinism (issue 10): the same command with the same --seed writes byte-identical
files. simulate and plan write no timestamp at all; calibrate's only date is the
``calibration.date`` field of model.json (the report repeats it and adds timings)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _run(args: list[str], cwd: Path) -> None:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    p = subprocess.run(["hipcal", *args], cwd=cwd, capture_output=True, text=True, env=env,
                       timeout=300, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stderr


def test_simulate_same_seed_writes_identical_bytes(tmp_path):
    outs = []
    for k, seed in ((1, "11"), (2, "11"), (3, "12")):
        cwd = tmp_path / str(k)
        cwd.mkdir()
        _run(["simulate", "--random-errors", "--poses", "random:4", "--seed", seed,
              "--repeats", "2", "-o", "d.csv", "--truth", "t.json"], cwd)
        outs.append({p.name: p.read_bytes() for p in sorted(cwd.iterdir())})
    assert sorted(outs[0]) == ["d.csv", "t.json"]
    assert outs[0] == outs[1]
    assert outs[2]["d.csv"] != outs[0]["d.csv"]        # the seed matters


def test_plan_same_seed_writes_identical_bytes(tmp_path):
    outs = []
    for k in (1, 2):
        cwd = tmp_path / str(k)
        cwd.mkdir()
        _run(["plan", "--groups", "3", "--pool", "random:40", "--seed", "11", "-o", "p.csv"],
             cwd)
        outs.append((cwd / "p.csv").read_bytes())
    assert outs[0] == outs[1]
