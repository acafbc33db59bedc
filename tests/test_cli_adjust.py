"""hipcal adjust: the command writes its folder, and refuses what it cannot adjust (exit 2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hipcal.cli import main
from hipcal.machine import default_machine
from hipcal.model import Model, read_model, write_model

EXAMPLE = Path(__file__).resolve().parents[1] / "src/hipcal/examples/example_gait_truth.json"


def test_adjust_writes_shims_and_the_adjusted_model(tmp_path, capsys) -> None:
    out = tmp_path / "adj"
    assert main(["adjust", "--model", str(EXAMPLE), "--rate-hz", "25", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "platform-2 slider shims" in text and "wrote" in text

    def strict(c: str) -> None:
        raise ValueError(c)

    d = json.loads((out / "adjust.json").read_text(), parse_constant=strict)
    u = [d["shim_mm"][k] for k in ("1", "2", "3")]
    before = read_model(EXAMPLE).errors
    after = read_model(out / "model.json").errors
    for i, x in enumerate(u):
        assert after[f"dL_2{i + 1}"] == pytest.approx(before[f"dL_2{i + 1}"] + x, abs=1e-9)
    assert {"adjust.md", "adjust.html"} <= {p.name for p in out.iterdir()}


def test_adjust_refuses_a_one_platform_machine(tmp_path, capsys) -> None:
    m = default_machine().with_changes(h=(899.0,))
    path = tmp_path / "one.json"
    write_model(path, Model.nominal(m))
    assert main(["adjust", "--model", str(path), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "platform" in err
    assert not (tmp_path / "o").exists()


def test_adjust_bad_weights_name_the_option(tmp_path, capsys) -> None:
    assert main(["adjust", "--model", str(EXAMPLE), "--weights", "1,2", "-o",
                 str(tmp_path / "o")]) == 2
    assert "--weights" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
