"""Determinism (issue 10): the same command with the same --seed writes byte-identical
files. simulate and plan write no timestamp at all; calibrate's only date is the
``calibration.date`` field of model.json (the report repeats it and adds timings)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _run(args: list[str], cwd: Path) -> None:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    p = subprocess.run(["hipcal", *args], cwd=cwd, capture_output=True, text=True, env=env,
                       timeout=300, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("command", [
    ["simulate", "--random-errors", "--poses", "random:4", "--seed", "11", "--repeats", "2",
     "-o", "d.csv", "--truth", "t.json"],
    ["plan", "--groups", "3", "--pool", "random:40", "--seed", "11", "-o", "p.csv"],
], ids=["simulate", "plan"])
def test_same_seed_writes_identical_bytes(tmp_path, command):
    outs = []
    for k in (1, 2):
        cwd = tmp_path / str(k)
        cwd.mkdir()
        _run(command, cwd)
        outs.append({p.name: p.read_bytes() for p in sorted(cwd.iterdir())})
    assert outs[0] == outs[1]
    assert len(outs[0]) == (2 if command[0] == "simulate" else 1)


def test_other_seed_writes_other_data(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for cwd, seed in ((a, "1"), (b, "2")):
        cwd.mkdir()
        _run(["simulate", "--random-errors", "--poses", "random:3", "--seed", seed, "-o",
              "d.csv"], cwd)
    assert (a / "d.csv").read_bytes() != (b / "d.csv").read_bytes()
