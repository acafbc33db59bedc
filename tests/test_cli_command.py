"""cli.command and the lazy sub-command table of cli.main: each sub-command's module is
imported only when it is parsed; ``hipcal --help`` and ``hipcal ik`` on one pose stay
clear of numpy / scipy / numba / matplotlib (issue 13, cold start)."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hipcal.cli import COMMANDS, main
from hipcal.cli.command import Command, CommandTable

SRC = str(Path(__file__).resolve().parents[1] / "src")
HEAVY = ("scipy", "numba", "matplotlib")


def _modules_after(args: list[str], cwd: Path) -> tuple[int, set[str]]:
    """Exit code of ``hipcal ARGS`` in a fresh interpreter and the top-level packages and
    hipcal.cli modules it imported."""
    code = ("import sys\n"
            "from hipcal.entry import main\n"
            f"c = main({args!r})\n"
            "print(c)\n"
            "print(' '.join(sorted({m.split('.')[0] for m in sys.modules}"
            " | {m for m in sys.modules if m.startswith('hipcal.')})))\n")
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=cwd, env=env, check=True).stdout.splitlines()
    return int(out[-2]), set(out[-1].split())


def test_help_imports_no_numpy_and_no_sub_command(tmp_path):
    code, mods = _modules_after(["--help"], tmp_path)
    assert code == 0
    assert not mods & {"numpy", *HEAVY}, mods & {"numpy", *HEAVY}
    assert not {m for m in mods if m.startswith("hipcal.cli.")} - {
        "hipcal.cli.main", "hipcal.cli.command"}


def test_ik_on_one_pose_imports_nothing_heavy(tmp_path):
    (tmp_path / "att.csv").write_text("alpha_deg,beta_deg,gamma_deg\n1,-2,3\n")
    code, mods = _modules_after(["ik", "att.csv", "-o", "out.csv"], tmp_path)
    assert code == 0 and (tmp_path / "out.csv").exists()
    assert not mods & set(HEAVY), mods & set(HEAVY)
    assert "hipcal.cli.calibrate" not in mods and "hipcal.estimators" not in mods
    code, mods = _modules_after(["fk", "out.csv", "-o", "fk.csv"], tmp_path)
    assert code == 0 and not mods & set(HEAVY), mods & set(HEAVY)


def test_sub_command_help_imports_only_its_module(tmp_path):
    code, mods = _modules_after(["ik", "--help"], tmp_path)
    assert code == 0
    assert "hipcal.cli.kinematics" in mods
    assert not mods & {"hipcal.cli.calibrate", "hipcal.cli.plan", "hipcal.cli.check",
                       "hipcal.cli.adjust", "hipcal.cli.ingest"}
    assert not mods & set(HEAVY)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_table_help_is_the_commands_help(name):
    """``hipcal --help`` lists the table's one-line help: the same as the Command's."""
    table = CommandTable([(name, COMMANDS.help(name), COMMANDS.target(name))])
    assert not table.is_loaded(name)
    assert table.help(name) == table[name].help
    assert table[name].name == name and table.is_loaded(name)


def test_command_table_is_a_mapping():
    ik = importlib.import_module("hipcal.cli.kinematics").IK
    table = CommandTable([("ik", ik.help, "hipcal.cli.kinematics:IK"),
                          ("fk", "module displacements (mm) -> attitudes (deg)",
                           "hipcal.cli.kinematics:FK")])
    assert list(table) == ["ik", "fk"] and len(table) == 2 and "ik" in table
    assert table["ik"] is ik
    toy = Command("toy", "a toy (mm, deg)", "", lambda p: None, lambda a: 0)
    table["toy"] = toy
    assert list(table) == ["ik", "fk", "toy"] and table.help("toy") == toy.help
    del table["fk"]
    assert list(table) == ["ik", "toy"]
    with pytest.raises(KeyError):
        table["fk"]
    with pytest.raises(KeyError):
        table.help("nope")
    with pytest.raises(KeyError):
        del table["nope"]
    with pytest.raises(ValueError, match="module:ATTRIBUTE"):
        table.add("bad", "help", "hipcal.cli.kinematics")
    assert table.target("ik") == "hipcal.cli.kinematics:IK" and table.target("toy") is None
    assert "CommandTable" in repr(table)


def test_a_sub_command_added_from_outside_runs(monkeypatch, capsys):
    """The extension point: COMMANDS.add(name, help, "module:ATTRIBUTE")."""
    def configure(p: argparse.ArgumentParser) -> None:
        p.add_argument("--length-mm", type=float, default=1.0, help="a length in mm (deg)")

    def run(args: argparse.Namespace) -> int:
        print(f"length {args.length_mm} mm")
        return 0

    module = type(sys)("toy_hipcal_command")
    module.TOY = Command("toy", "a toy command (mm, deg)", "Toy.", configure, run)
    monkeypatch.setitem(sys.modules, "toy_hipcal_command", module)
    COMMANDS.add("toy", "a toy command (mm, deg)", "toy_hipcal_command:TOY")
    try:
        assert main(["--help"]) == 0
        assert "a toy command (mm, deg)" in capsys.readouterr().out
        assert main(["toy", "--length-mm", "2"]) == 0
        assert capsys.readouterr().out == "length 2.0 mm\n"
        assert main(["toy", "--lenght-mm", "2"]) == 2
        assert "did you mean --length-mm?" in capsys.readouterr().err
    finally:
        del COMMANDS["toy"]
    assert "toy" not in COMMANDS


def test_replaced_command_is_the_one_run(monkeypatch, capsys):
    monkeypatch.setitem(COMMANDS, "fk", dataclasses.replace(COMMANDS["fk"], run=lambda a: 7))
    assert main(["fk"]) == 7


def test_unknown_command_lists_the_commands(capsys):
    assert main(["ikk"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hipcal: error: argument COMMAND: invalid choice: 'ikk'")
    assert "'ik', 'fk'" in err and err.count("\n") == 1
