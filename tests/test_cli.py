"""Tests of the command line (SPEC §11): ``main([...])`` called directly."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

import hipcal
from hipcal.cli import COMMANDS, main
from hipcal.cli.common import at_rows, cli_message, flag
from hipcal.csvio import read_table
from hipcal.errors import InputError
from hipcal.machine import Limits, default_machine, write_machine
from hipcal.model import Model, write_model
from hipcal.motion import gait_attitudes, random_attitudes
from hipcal.params import ErrorParameters, prior_std

ATT = ("alpha_deg", "beta_deg", "gamma_deg")
MOD = ("L1_mm", "L2_mm", "L3_mm")


def _p(j: int) -> list[str]:
    return [f"p{j}_{c}" for c in ATT]


def _write_csv(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    lines = [",".join(header)] + [",".join(str(c) for c in r) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _attitudes_deg() -> np.ndarray:
    """Gait samples and random workspace attitudes, deg, shape (12, 3)."""
    att = np.vstack([gait_attitudes(np.arange(6) / 6), random_attitudes(6, seed=3)])
    return np.rad2deg(att)


def _attitude_file(tmp_path: Path, columns: list[str] | tuple[str, ...] = ATT) -> Path:
    deg = _attitudes_deg()
    rows = [[f"pose{k}", *(f"{v:.12f}" for v in row)] for k, row in enumerate(deg)]
    return _write_csv(tmp_path / "att.csv", ["name", *columns], rows)


def _numbers(table, names) -> np.ndarray:
    return np.column_stack([table.column(c) for c in names])


@pytest.fixture(scope="module")
def random_model(tmp_path_factory) -> Path:
    """A model JSON with a full random error vector drawn from the priors."""
    machine = default_machine()
    rng = np.random.default_rng(20240611)
    errors = ErrorParameters.zeros(machine.n_platforms)
    errors = errors.with_values(rng.normal(size=len(errors.names)) * prior_std(machine))
    path = tmp_path_factory.mktemp("model") / "model.json"
    write_model(path, Model(machine, errors))
    return path


@pytest.fixture()
def model_args(request, random_model) -> list[str]:
    return ["--model", str(random_model)] if request.param else []


# ----------------------------------------------------------------------------------------
# ik and fk


@pytest.mark.parametrize("model_args", [False, True], ids=["nominal", "model"], indirect=True)
@pytest.mark.parametrize("platform", [1, 2])
def test_ik_fk_round_trip(tmp_path, platform, model_args, capsys):
    src = _attitude_file(tmp_path)
    ik_out, fk_out = tmp_path / "ik.csv", tmp_path / "fk.csv"
    assert main(["ik", str(src), "--platform", str(platform), "-o", str(ik_out),
                 *model_args]) == 0
    assert main(["fk", str(ik_out), "-o", str(fk_out), *model_args]) == 0
    out, err = capsys.readouterr()
    assert out == ""
    if model_args:
        # SPEC §7.6: the other platform's predicted miss is reported, on one line.
        other = 3 - platform
        assert err.count("\n") == 1 and f"platform {other} is predicted to miss" in err
    else:
        assert err == ""       # the nominal platforms move alike: nothing to report

    ik = read_table(ik_out)
    assert ik.header == ("name", *ATT, *MOD)
    src_table = read_table(src)
    for h in src_table.header:                      # carried through as text, unchanged
        assert ik.text(h) == src_table.text(h)
    fk = read_table(fk_out)
    assert fk.header == ("name", *ATT, *MOD, *_p(1), *_p(2))
    assert fk.text("L1_mm") == ik.text("L1_mm")
    back = _numbers(fk, _p(platform))
    np.testing.assert_allclose(back, _attitudes_deg(), rtol=0, atol=1e-7)


def test_model_changes_the_command(tmp_path, random_model):
    src = _attitude_file(tmp_path)
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert main(["ik", str(src), "-o", str(a)]) == 0
    assert main(["ik", str(src), "-o", str(b), "--model", str(random_model)]) == 0
    diff = _numbers(read_table(a), MOD) - _numbers(read_table(b), MOD)
    assert np.abs(diff).max() > 1e-2


def test_ik_platform_both_columns_and_carry_through(tmp_path, capsys):
    deg = _attitudes_deg()
    header = ["id", *_p(1), "note", *_p(2), "tail"]
    rows = [[k, *(f"{v:.12f}" for v in row), f"n {k}", *(f"{v:.12f}" for v in row), "x"]
            for k, row in enumerate(deg)]
    src = _write_csv(tmp_path / "both.csv", header, rows)
    assert main(["ik", str(src), "--platform", "both"]) == 0
    out = capsys.readouterr().out
    table = read_table("both-out.csv", text=out)
    assert table.header == (*header, *MOD)
    assert table.text("note") == [f"n {k}" for k in range(len(deg))]
    assert table.text("tail") == ["x"] * len(deg)
    assert table.text("id") == [str(k) for k in range(len(deg))]
    # Same target for both platforms at the nominal machine: both are reached.
    fk_in = tmp_path / "modules.csv"
    fk_in.write_text(out, encoding="utf-8")
    assert main(["fk", str(fk_in)]) == 2                # fk refuses to overwrite p1_*/p2_*
    assert "already has output column" in capsys.readouterr().err


def test_ik_platform_both_reaches_common_target(tmp_path, capsys):
    deg = _attitudes_deg()
    rows = [[*(f"{v:.12f}" for v in row)] * 2 for row in deg]
    src = _write_csv(tmp_path / "both.csv", [*_p(1), *_p(2)], rows)
    ik_out = tmp_path / "ik.csv"
    assert main(["ik", str(src), "--platform", "both", "-o", str(ik_out)]) == 0
    modules = _numbers(read_table(ik_out), MOD)
    _write_csv(tmp_path / "m.csv", list(MOD), [[f"{v:.10f}" for v in r] for r in modules])
    assert main(["fk", str(tmp_path / "m.csv")]) == 0
    fk = read_table("out", text=capsys.readouterr().out)
    np.testing.assert_allclose(_numbers(fk, _p(1)), deg, atol=1e-7)
    np.testing.assert_allclose(_numbers(fk, _p(2)), deg, atol=1e-7)


def test_ik_reads_stdin_writes_stdout(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdin", io.StringIO("alpha_deg,beta_deg,gamma_deg\n0,0,0\n"))
    assert main(["ik"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    table = read_table("out", text=out)
    assert table.header == (*ATT, *MOD)
    # Home pose of the nominal machine (ideal vector model, SPEC §2).
    np.testing.assert_allclose(_numbers(table, MOD), 611.3925264934, atol=1e-9)


def test_one_platform_machine_fk_writes_only_p1(tmp_path, capsys):
    m = default_machine().with_changes(h=(899.0,))
    toml = tmp_path / "one.toml"
    write_machine(toml, m)
    src = _write_csv(tmp_path / "m.csv", list(MOD), [[611.3925264934] * 3])
    assert main(["fk", str(src), "--machine", str(toml)]) == 0
    table = read_table("out", text=capsys.readouterr().out)
    assert table.header == (*MOD, *_p(1))
    assert main(["ik", str(_attitude_file(tmp_path)), "--platform", "2",
                 "--machine", str(toml)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


# ----------------------------------------------------------------------------------------
# trajectory


def test_trajectory_default(tmp_path, capsys):
    out = tmp_path / "traj.csv"
    assert main(["trajectory", "-o", str(out)]) == 0
    # it says what it wrote (issue 11 item 7), on stdout as the other commands do
    assert capsys.readouterr() == (f"wrote {out}: 100 samples\n", "")
    table = read_table(out)
    assert table.header == ("t_s", *MOD, *ATT)
    assert len(table) == 100
    np.testing.assert_allclose(table.column("t_s"), np.arange(100) / 100, atol=1e-12)
    np.testing.assert_allclose(_numbers(table, ATT),
                               np.rad2deg(gait_attitudes(np.arange(100) / 100)), atol=1e-9)
    # The module commands reproduce the attitudes (fk of the written commands).
    assert main(["fk", str(out)]) == 0
    fk = read_table("fk", text=capsys.readouterr().out)
    np.testing.assert_allclose(_numbers(fk, _p(1)), _numbers(table, ATT), atol=1e-7)


def test_trajectory_stdout_options_and_both(capsys):
    assert main(["trajectory", "--trajectory", "paper-table-iv", "--rate-hz", "10",
                 "--cycles", "2", "--frequency-hz", "2", "--platform", "both"]) == 0
    table = read_table("out", text=capsys.readouterr().out)
    assert table.header == ("t_s", *MOD, *_p(1), *_p(2))
    assert len(table) == 10
    np.testing.assert_array_equal(_numbers(table, _p(1)), _numbers(table, _p(2)))


def test_trajectory_from_file_with_model(tmp_path, random_model, capsys):
    t = np.arange(5) / 5
    deg = np.rad2deg(gait_attitudes(t))
    src = _write_csv(tmp_path / "t.csv", ["t_s", *ATT, "label"],
                     [[f"{tk:.3f}", *(f"{v:.12f}" for v in d), f"s{k}"]
                      for k, (tk, d) in enumerate(zip(t, deg, strict=True))])
    out = tmp_path / "cmd.csv"
    assert main(["trajectory", "--trajectory", str(src), "--platform", "2",
                 "--model", str(random_model), "-o", str(out)]) == 0
    assert capsys.readouterr().out == f"wrote {out}: 5 samples\n"
    table = read_table(out)
    assert table.header == ("t_s", *MOD, *ATT, "label")
    assert table.text("label") == [f"s{k}" for k in range(5)]
    assert main(["fk", str(out), "--model", str(random_model)]) == 0
    fk = read_table("fk", text=capsys.readouterr().out)
    np.testing.assert_allclose(_numbers(fk, _p(2)), deg, atol=1e-7)


def test_trajectory_plot(tmp_path, capsys):
    png, out = tmp_path / "fig4.png", tmp_path / "t.csv"
    assert main(["trajectory", "--plot", str(png), "-o", str(out)]) == 0
    assert png.stat().st_size > 0
    img = imread(png)
    assert img.shape[:2] == (480, 1200)
    assert img.std() > 0                         # not a blank canvas
    assert len(read_table(out)) == 100


def test_trajectory_bad_plot_folder_writes_nothing(tmp_path, capsys):
    out = tmp_path / "t.csv"
    code = main(["trajectory", "--plot", str(tmp_path / "no" / "f.png"), "-o", str(out)])
    assert code == 2
    assert "folder does not exist" in capsys.readouterr().err
    assert not out.exists()


# ----------------------------------------------------------------------------------------
# bad input: exit 2, one line naming file (and row), no output


def _bad_att(tmp_path: Path, cells: list[list[object]], header=ATT) -> tuple[list[str], str]:
    rows = [[0, 0, 0], [5, -3, 20], *cells]
    path = _write_csv(tmp_path / "att.csv", list(header), rows)
    return ["ik", str(path)], "att.csv"


def _case(name: str, tmp_path: Path) -> tuple[list[str], str, str | None]:
    """(argv, file that the message must name, 'row N' or None)."""
    if name == "unreachable-gamma-90":
        argv, f = _bad_att(tmp_path, [[0, 0, 0], [0, 0, 90]])
        return argv, f, "row 4"
    if name == "beta-90":
        argv, f = _bad_att(tmp_path, [[0, 95, 0]])
        return argv, f, "row 3"
    if name == "nan-cell":
        argv, f = _bad_att(tmp_path, [[0, "nan", 0]])
        return argv, f, "row 3"
    if name == "non-numeric-cell":
        argv, f = _bad_att(tmp_path, [["abc", 0, 0]])
        return argv, f, "row 3"
    if name == "missing-column":
        argv, f = _bad_att(tmp_path, [], header=("alpha_deg", "beta_deg", "gamma"))
        return argv, f, None
    if name == "both-missing-column":
        argv, f = _bad_att(tmp_path, [])
        return [*argv, "--platform", "both"], f, None
    if name == "no-such-input":
        return ["ik", str(tmp_path / "nope.csv")], "nope.csv", None
    if name == "fk-not-converged":
        path = _write_csv(tmp_path / "m.csv", list(MOD),
                          [[611.39, 611.39, 611.39], [611, 611, 2000]])
        return ["fk", str(path)], "m.csv", "row 2"
    if name == "trajectory-file-row":
        path = _write_csv(tmp_path / "t.csv", ["t_s", *ATT], [[0, 0, 0, 0], [0.1, 0, 0, 90]])
        return ["trajectory", "--trajectory", str(path)], "t.csv", "row 2"
    src = _write_csv(tmp_path / "att.csv", list(ATT), [[0, 0, 0]])
    if name == "malformed-model-json":
        (tmp_path / "model.json").write_text('{"format": "hipcal-model", "version": 1,,}')
        return ["ik", str(src), "--model", str(tmp_path / "model.json")], "model.json", None
    if name in ("model-missing-name", "model-unknown-name"):
        d = Model.nominal().to_dict()
        if name == "model-missing-name":
            del d["errors"]["dl_23"]
        else:
            d["errors"]["dq_11"] = 0.0
        (tmp_path / "model.json").write_text(json.dumps(d))
        return ["ik", str(src), "--model", str(tmp_path / "model.json")], "model.json", None
    if name == "malformed-machine-toml":
        (tmp_path / "m.toml").write_text("[geometry]\nl_mm = = 3\n")
        return ["ik", str(src), "--machine", str(tmp_path / "m.toml")], "m.toml", None
    if name == "machine-unknown-key":
        (tmp_path / "m.toml").write_text("[geometry]\nlever_mm = 300\n")
        return ["fk", str(src), "--machine", str(tmp_path / "m.toml")], "m.toml", None
    raise AssertionError(name)


BAD_CASES = ["unreachable-gamma-90", "beta-90", "nan-cell",
             "non-numeric-cell", "missing-column", "both-missing-column", "no-such-input",
             "fk-not-converged", "trajectory-file-row", "malformed-model-json",
             "model-missing-name", "model-unknown-name", "malformed-machine-toml",
             "machine-unknown-key"]


@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_exit_2_one_line_no_output(tmp_path, capsys, case, existing):
    argv, file, row = _case(case, tmp_path)
    out = tmp_path / "out.csv"
    if existing:
        out.write_text("keep me\n")
    assert main([*argv, "-o", str(out)]) == 2
    stdout, stderr = capsys.readouterr()
    assert stdout == ""
    assert stderr.count("\n") == 1 and stderr.endswith("\n")
    assert stderr.startswith("hipcal: error: ")
    assert file in stderr
    if row is not None:
        assert f", {row}" in stderr
    assert "Traceback" not in stderr
    if existing:
        assert out.read_text() == "keep me\n"
    else:
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def _stroke_machine(tmp_path: Path, lo: float, hi: float) -> str:
    path = tmp_path / "stroke.toml"
    write_machine(path, default_machine().with_changes(limits=Limits(stroke_mm=(lo, hi))))
    return str(path)


@pytest.mark.parametrize("existing", [False, True], ids=["new", "existing"])
def test_ik_beyond_the_stroke_exits_3_and_writes_nothing(tmp_path, capsys, existing):
    """Issue 9: a command beyond the stroke is a limit exceeded (exit 3, as `trajectory`
    and `check`), checked by hipcal.limits and named on stderr; nothing is written."""
    # home needs 611.39 mm on every module: below a 620..800 mm stroke, all else in limits
    argv, _ = _bad_att(tmp_path, [[0, 0, 0]])
    out = tmp_path / "out.csv"
    if existing:
        out.write_text("keep me\n")
    assert main([*argv, "--machine", _stroke_machine(tmp_path, 620.0, 800.0),
                 "-o", str(out)]) == 3
    stdout, err = capsys.readouterr()
    lines = err.splitlines()
    assert stdout == "" and len(lines) == 2
    # untimed rows: the place is the file's row, not "t = 0 s (sample 1)" (issue 10)
    assert lines[0].startswith("hipcal: stroke exceeded at ")
    assert "att.csv, row 1, module 1: 611.4 mm, allowed 620..800 mm" in lines[0]
    assert "att.csv: refusing to write" in lines[1] and "--force" in lines[1]
    assert out.read_text() == "keep me\n" if existing else not out.exists()


def test_ik_beyond_the_stroke_force_writes_with_a_warning(tmp_path, capsys):
    """Issue 9: --force overrides the stroke as it does every other limit."""
    argv, _ = _bad_att(tmp_path, [[0, 0, 0]])
    out = tmp_path / "out.csv"
    assert main([*argv, "--machine", _stroke_machine(tmp_path, 620.0, 800.0), "--force",
                 "-o", str(out)]) == 0
    stdout, err = capsys.readouterr()
    assert stdout == "" and err.startswith("hipcal: warning: stroke exceeded at ")
    assert "att.csv, row 1, module 1" in err
    table = read_table(out)
    assert len(table) == 3
    np.testing.assert_allclose(_numbers(table, MOD)[0], 611.3925264934, atol=1e-9)


def test_alpha_80_exceeds_the_stroke_and_the_s_joints(tmp_path, capsys):
    """alpha = 80 deg is assembled by the IK but needs module 2 beyond its 800 mm stroke
    and turns the S joints far past 30 deg: exit 3, both limits named, nothing written."""
    argv, _ = _bad_att(tmp_path, [[80, 0, 0]])
    assert main(argv) == 3
    out, err = capsys.readouterr()
    assert out == "" and "S-joint rotation exceeded" in err
    assert "att.csv, row 3, module 2: 821.2 mm, allowed 450..800 mm" in err
    assert main([*argv, "--force"]) == 0               # issue 9: --force covers the stroke
    assert "warning: stroke exceeded" in capsys.readouterr().err
    wide = tmp_path / "wide.toml"
    write_machine(wide, default_machine().with_changes(limits=Limits(stroke_mm=(400.0, 900.0))))
    # Within a wider stroke, alpha = 80 deg still turns the S joints far past 30 deg: exit 3,
    # nothing written, unless --force (issue 5: no command beyond a limit by accident).
    assert main([*argv, "--machine", str(wide)]) == 3
    out, err = capsys.readouterr()
    assert out == "" and "S-joint rotation exceeded" in err and "att.csv, row 3" in err
    assert "stroke" not in err
    assert main([*argv, "--machine", str(wide), "--force"]) == 0
    table = read_table("out", text=capsys.readouterr().out)
    assert table.column("L2_mm")[2] > 800.0


def test_unreachable_message_names_leg_and_reason(tmp_path, capsys):
    argv, _ = _bad_att(tmp_path, [[0, 0, 90]])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("hipcal: error: ")
    assert "att.csv, row 3: leg 1" in err and "unreachable" in err
    assert "failed" not in err                     # one row failed (on all three legs)
    argv, _ = _bad_att(tmp_path, [[0, 0, 90], [0, 0, 95]])
    assert main(argv) == 2
    assert "att.csv, row 3: " in (err := capsys.readouterr().err) and "(2 rows failed)" in err


def test_model_and_machine_together_is_an_error(tmp_path, random_model, capsys):
    src = _write_csv(tmp_path / "att.csv", list(ATT), [[0, 0, 0]])
    toml = tmp_path / "m.toml"
    write_machine(toml, default_machine())
    assert main(["ik", str(src), "--model", str(random_model), "--machine", str(toml)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--machine" in err


@pytest.mark.parametrize("argv", [
    ["ik", "--platform", "3"],
    ["trajectory", "--rate-hz", "abc"],
    ["nosuch"],
    [],
    ["trajectory", "--rate-hz", "-5"],
    ["trajectory", "--trajectory", "no-such-law"],
])
def test_usage_errors_exit_2_one_line(argv, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("hipcal: error: ")


# ----------------------------------------------------------------------------------------
# version, help, internal errors, console script


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"hipcal {hipcal.__version__}"


@pytest.mark.parametrize("command", list(COMMANDS))
def test_help_states_units(command, capsys):
    assert main([command, "--help"]) == 0
    text = capsys.readouterr().out
    assert "mm" in text and "deg" in text


def _boom(args):
    raise RuntimeError("kaboom\nsecond line")


@pytest.mark.parametrize("debug", [False, True])
def test_internal_error_exit_1(tmp_path, monkeypatch, capsys, debug):
    monkeypatch.setitem(COMMANDS, "ik", dataclasses.replace(COMMANDS["ik"], run=_boom))
    if debug:
        monkeypatch.setenv("HIPCAL_DEBUG", "1")
    else:
        monkeypatch.delenv("HIPCAL_DEBUG", raising=False)
    assert main(["ik"]) == 1
    err = capsys.readouterr().err
    assert "internal error; please report" in err
    assert ("Traceback" in err) is debug
    if not debug:
        assert err.count("\n") == 1


def test_console_script_entry(tmp_path):
    src = _write_csv(tmp_path / "att.csv", list(ATT), [[0, 0, 0], [0, 0, 90]])
    cmd = [sys.executable, "-c", "from hipcal.cli import run; run()"]
    ok = subprocess.run([*cmd, "trajectory", "--rate-hz", "4"], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stderr == ""
    assert len(ok.stdout.splitlines()) == 5
    bad = subprocess.run([*cmd, "ik", str(src)], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.count("\n") == 1 and "att.csv, row 2" in bad.stderr


# ----------------------------------------------------------------------------------------
# library words -> command-line words (hipcal.cli.common, issue 9)


def test_library_options_are_printed_as_flags(capsys):
    """Library errors name the parameter (``rate_hz``); the CLI prints its flag."""
    assert main(["trajectory", "--rate-hz", "-5"]) == 2
    assert capsys.readouterr().err == "hipcal: error: --rate-hz must be > 0, got -5.0\n"
    assert flag("drift_deg_per_s") == "--drift-deg-per-s"
    e = InputError("base needs 54 measurements", file="d.csv", option="method")
    assert cli_message(e) == "d.csv: --method base needs 54 measurements"
    assert cli_message(InputError("no such file", file="x.csv")) == "x.csv: no such file"


def test_pose_index_is_addressed_to_the_file_row():
    e = at_rows(InputError("leg 12: unreachable", index=2, count=3), "att.csv")
    assert (e.file, e.row, e.index) == ("att.csv", 3, None)
    assert e.message == "att.csv, row 3: leg 12: unreachable (3 rows failed)"
    assert at_rows(InputError("leg 12: unreachable", index=0, count=1), "a.csv").message == \
        "a.csv, row 1: leg 12: unreachable"
    assert at_rows(InputError("odd", option="platform"), "a.csv").option == "platform"
    addressed = InputError("bad cell", file="b.csv", row=2)
    assert at_rows(addressed, "a.csv") is addressed


def test_fk_failures_name_the_row_and_count_rows(tmp_path, capsys):
    path = _write_csv(tmp_path / "m.csv", list(MOD),
                      [[611.39] * 3, [611, 611, 2000], [611, 611, 2100]])
    assert main(["fk", str(path)]) == 2
    err = capsys.readouterr().err
    # issue 10: a row beyond the stroke is named as such, not "did not converge"
    assert err == (f"hipcal: error: {path}, row 2, column 'L3_mm': 2000 mm is outside the "
                   "stroke 450–800 mm (limits.stroke_mm of the machine)\n")
    path = _write_csv(tmp_path / "m2.csv", list(MOD),
                      [[611.39] * 3, [450, 450, 800], [450, 800, 450]])
    if main(["fk", str(path)]) == 2:      # within the stroke: the FK failure itself
        err = capsys.readouterr().err
        assert err.startswith(f"hipcal: error: {path}, row 2: platform 1: ")


# ----------------------------------------------------------------------------------------
# issue 10: named cases (the CLI and library edges)


def test_failed_ik_pose_is_nan_on_every_leg():
    """A failed pose held numbers on its converged legs ([770.07, nan, 611.39])."""
    from hipcal.kinematics import inverse_kinematics
    from hipcal.machine import default_machine as dm

    ik = inverse_kinematics(dm(), None, np.deg2rad([[0, 0, 0], [0, 0, 90]]))
    assert ik.status[1] != 0 and np.isnan(ik.modules[1]).all() and np.isnan(ik.sliders[1]).all()
    assert np.isfinite(ik.modules[0]).all()


@pytest.mark.parametrize("noise", [0.0, -1.0, math.inf, math.nan, 1e-300])
def test_library_refuses_a_bad_noise(noise):
    from hipcal.bundled import example_path
    from hipcal.data import read_dataset
    from hipcal.estimators import estimate
    from hipcal.identify import identifiability
    from hipcal.machine import default_machine as dm

    ds = read_dataset(example_path("paper"), 2)
    with pytest.raises(InputError) as exc:
        identifiability(dm(), ds, noise=math.radians(noise) if math.isfinite(noise) else noise)
    assert exc.value.option == "noise_deg"
    with pytest.raises(InputError) as exc:
        estimate(dm(), ds, noise_deg=noise)
    assert exc.value.option == "noise_deg"


@pytest.mark.parametrize("argv, text", [
    (["plan", "--seed", "-1"], "argument --seed: must be an integer from 0"),
    (["simulate", "--random-errors", "--seed", "-1", "-o", "d.csv"], "argument --seed"),
    (["identifiability", "--poses", "random:12", "--noise-deg", "1e-300"],
     "argument --noise-deg: must be a number from 1e-06 to 10 deg"),
    (["calibrate", "--noise-deg", "0"], "argument --noise-deg"),
    (["calibrate", "--paper-iterations", "100000"],
     "argument --paper-iterations: must be an integer from 1 to 1000"),
    (["animate", "--fps", "1e-300"], "argument --fps"),
    (["animate", "--fps", "1e4"], "argument --fps"),
    (["check", "--rate-hz", "1e7"], "at most 1,000,000 samples"),
    (["trajectory", "--rate-hz", "1e7"], "--rate-hz 1e+07 gives 1e+07 samples"),
    (["fk", "--outptu", "x.csv"], "did you mean --output? (see 'hipcal fk --help')"),
    (["calibrate", "--nosie-deg", "1"], "did you mean --noise-deg? (see 'hipcal calibrate"),
])
def test_option_ranges_are_refused_naming_the_option(tmp_path, monkeypatch, capsys, argv, text):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hipcal: error: ") and text in err, err
    assert list(tmp_path.iterdir()) == []


def test_outputs_are_checked_before_computing(tmp_path, capsys):
    src = _write_csv(tmp_path / "in.csv", list(MOD), [[611.39] * 3])
    before = src.read_bytes()
    assert main(["fk", str(src), "-o", str(src)]) == 2
    assert "is also the input" in capsys.readouterr().err and src.read_bytes() == before
    png = tmp_path / "same.png"
    assert main(["trajectory", "-o", str(png), "--plot", str(png)]) == 2
    assert "are the same file" in capsys.readouterr().err and not png.exists()


def test_calibrate_takes_dash_o(tmp_path, capsys):
    """-o/--output like every other command (issue 11 item 7); --out stays an alias."""
    from hipcal.cli.main import _parser

    for flag_ in ("-o", "--output", "--out"):
        args = _parser().parse_args(["calibrate", flag_, str(tmp_path / "x")])
        assert args.out == str(tmp_path / "x")


def test_calibrate_help_lists_the_dataset_columns(capsys):
    assert main(["calibrate", "--help"]) == 0
    out = capsys.readouterr().out
    for col in ("group", "L1_mm", "p1_alpha_deg", "p2_gamma_deg", "repeat", "t_s", "run",
                "reference", "sigma_deg", "v1_mm_s", "docs/formats.md"):
        assert col in out, col


def test_help_texts_point_to_docs_not_the_spec(capsys):
    for name in COMMANDS:
        assert main([name, "--help"]) == 0
        assert "SPEC §" not in capsys.readouterr().out, name


def _fk_runs(monkeypatch, run) -> None:
    """Make ``hipcal fk`` call ``run(args)`` instead of its action."""
    cm = sys.modules["hipcal.cli.main"]
    parser = cm._parser

    def patched():
        p = parser()
        sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
        sub.choices["fk"].set_defaults(_run=run)
        return p

    monkeypatch.setattr(cm, "_parser", patched)


def test_internal_error_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys):
    def boom(args):
        raise ZeroDivisionError("x")

    _fk_runs(monkeypatch, boom)
    monkeypatch.delenv("HIPCAL_DEBUG", raising=False)
    assert main(["fk"]) == 1
    err = capsys.readouterr().err
    assert err == "hipcal: ZeroDivisionError: x (internal error; please report)\n"
    monkeypatch.setenv("HIPCAL_DEBUG", "1")
    assert main(["fk"]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_runtime_warnings_never_printed_beside_the_error(monkeypatch, capsys):
    import warnings

    def noisy(args):
        np.log(np.zeros(1))               # RuntimeWarning: divide by zero
        warnings.warn("overflow", RuntimeWarning, stacklevel=1)
        raise InputError("bad", file="f.csv")

    _fk_runs(monkeypatch, noisy)
    assert main(["fk"]) == 2
    assert capsys.readouterr().err == "hipcal: error: f.csv: bad\n"


def test_ik_failure_rows_count_blank_lines(tmp_path, capsys):
    """Row numbers as a spreadsheet counts them: a blank line shifted them."""
    path = tmp_path / "att.csv"
    path.write_text("alpha_deg,beta_deg,gamma_deg\n\n0,0,0\n0,0,90\n")
    assert main(["ik", str(path)]) == 2
    # rows count from the first line after the header: the blank line is row 1
    assert f"{path}, row 3: leg 1" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------
# ik in blocks (issue 13): the same bytes and messages as the whole file at once


def _run_ik_blocks(monkeypatch, capsys, block: int, argv: list[str]) -> tuple[int, str, str]:
    import hipcal.cli.common as common

    monkeypatch.setattr(common, "BLOCK", block)
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.slow
@pytest.mark.parametrize("platform", ["1", "2", "both"])
def test_ik_in_blocks_writes_what_the_whole_file_writes(tmp_path, monkeypatch, capsys,
                                                        random_model, platform):
    att = np.rad2deg(random_attitudes(40, seed=9) * 1.3)     # some beyond the S limit
    cols = ATT if platform != "both" else (*_p(1), *_p(2))
    vals = att if platform != "both" else np.hstack([att, att])
    src = _write_csv(tmp_path / "a.csv", ["id", *cols],
                     [[f"r{k}", *(repr(float(v)) for v in row)] for k, row in enumerate(vals)])
    results = []
    # 40 rows: blocks of 7 end on 5 rows, blocks of 3 on one row (40 = 13 x 3 + 1), so
    # both uneven ends and a one-row block are run (block=1 costs 40 solves per run)
    for block in (1 << 20, 7, 3):
        out = tmp_path / f"o{block}.csv"
        argv = ["ik", str(src), "--platform", platform, "--model", str(random_model),
                "-o", str(out), "--force"]
        code, _, err = _run_ik_blocks(monkeypatch, capsys, block, argv)
        refused = _run_ik_blocks(monkeypatch, capsys, block, argv[:-1])
        results.append((code, err, out.read_bytes(), refused[0], refused[2]))
    assert results[0][0] == 0 and results[0][3] == 3 and "[" in results[0][1]
    assert results[1] == results[0] and results[2] == results[0]


def test_ik_in_blocks_runs_every_block_on_the_whole_inputs_backend(tmp_path, monkeypatch,
                                                                   capsys, random_model):
    """The backend is the whole input's: with 40 rows over the (lowered) numba threshold
    and blocks of 7, the last block of 5 rows runs compiled too, as every other one."""
    from hipcal import backend, kinematics

    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_IK", 30)
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_FK", 30)
    seen = []
    for name, at in (("_solve_ik", 0), ("_solve_fk", 1)):     # backend: after att / theta0
        solve = getattr(kinematics, name)

        def spy(K3, x, *rest, _solve=solve, _at=at, **kw):
            seen.append((len(x), rest[_at]))
            return _solve(K3, x, *rest, **kw)
        monkeypatch.setattr(kinematics, name, spy)
    src = _write_csv(tmp_path / "a.csv", list(ATT),
                     np.rad2deg(random_attitudes(40, seed=3)).tolist())
    argv = ["ik", str(src), "--model", str(random_model), "-o", str(tmp_path / "o.csv")]
    assert _run_ik_blocks(monkeypatch, capsys, 7, argv)[0] == 0
    assert (5, "numba") in seen and {b for _, b in seen} == {"numba"}, seen


def test_ik_unreachable_rows_counted_over_the_whole_file_in_blocks(tmp_path, monkeypatch,
                                                                  capsys):
    rows = [[1.0, 2.0, 3.0]] * 20
    for k in (5, 6, 13, 19):
        rows[k] = [0.0, 0.0, 80.0]
    src = _write_csv(tmp_path / "u.csv", list(ATT), rows)
    errs = {_run_ik_blocks(monkeypatch, capsys, b, ["ik", str(src)])[2] for b in (100, 4, 1)}
    assert errs == {f"hipcal: error: {src}, row 6: leg 11: unreachable: an S joint is farther "
                    "than the lever length from its U joint (4 rows failed)\n"}


def test_ik_quoted_cells_are_carried_through_in_blocks(tmp_path, monkeypatch, capsys):
    src = tmp_path / "q.csv"
    src.write_text('label,alpha_deg,beta_deg,gamma_deg\n"a,1",1,2,3\nb,-0.0000000000,0,0\n'
                   'c,5,-5,20\n')
    outs = set()
    for block in (100, 1):
        o = tmp_path / f"q{block}.csv"
        assert _run_ik_blocks(monkeypatch, capsys, block, ["ik", str(src), "-o", str(o)])[0] == 0
        outs.add(o.read_bytes())
    (text,) = outs
    assert text.decode().splitlines()[1].startswith('"a,1",1,2,3,')
    assert read_table(tmp_path / "q1.csv").text("alpha_deg")[1] == "0.0000000000"
