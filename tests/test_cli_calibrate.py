"""``hipcal calibrate``, ``hipcal simulate`` and ``hipcal identifiability`` (SPEC §11).

Called through ``hipcal.cli.main([...])`` in a temporary working directory.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from hipcal.bundled import example_path
from hipcal.cli import main
from hipcal.data import read_dataset
from hipcal.machine import default_machine
from hipcal.model import read_model
from hipcal.simulate import random_errors

PNG = b"\x89PNG\r\n\x1a\n"


def _report():
    import hipcal.report  # noqa: F401  (hipcal calibrate writes its report; fail if broken)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------------------
# successful runs


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """``hipcal calibrate`` with no arguments, run once for the module."""
    _report()
    import contextlib
    import io
    import os

    cwd = tmp_path_factory.mktemp("calibrate-default")
    old = os.getcwd()
    out, err = io.StringIO(), io.StringIO()
    try:
        os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["calibrate"])
    finally:
        os.chdir(old)
    return code, out.getvalue(), err.getvalue(), cwd


def test_calibrate_without_arguments_writes_hipcal_out(default_run):
    code, out, err, cwd = default_run
    assert code == 0, err
    folder = cwd / "hipcal-out"
    assert folder.is_dir()
    for name in ("model.json", "report.md", "report.html"):
        assert (folder / name).is_file() and (folder / name).stat().st_size > 0, name
    pngs = sorted(folder.glob("*.png"))
    # Fig. 4, Fig. 6, Fig. 7 and the singular-value spectrum (SPEC §9)
    assert len(pngs) >= 4, [p.name for p in pngs]
    for p in pngs:
        assert p.read_bytes()[:8] == PNG, p.name
    # nothing else left behind in the working directory (no temporary folders)
    assert sorted(p.name for p in cwd.iterdir()) == ["hipcal-out"]


def test_calibrate_without_arguments_model_and_summary(default_run):
    code, out, err, cwd = default_run
    model = read_model(cwd / "hipcal-out" / "model.json")
    assert model.calibration["method"] == "map"
    assert model.calibration["rank"] == 54
    assert model.calibration["groups"] == 10
    assert len(model.errors.names) == 123
    # the summary: rank, method, before -> after in-sample and held-out
    assert "rank 54" in out
    assert "method: map" in out
    assert "in-sample" in out and "held-out" in out and "->" in out
    for j in (1, 2):
        assert f"platform {j}" in out
    # the calibrated model is far better than the nominal one on the bundled data
    m = model.calibration["metrics"]
    for j in (1, 2):
        before = m["in_sample"]["before"][f"platform{j}"]["rms_deg"]
        after = m["in_sample"]["after"][f"platform{j}"]["rms_deg"]
        assert max(after.values()) < 0.01 < max(before.values())
    report = (cwd / "hipcal-out" / "report.md").read_text(encoding="utf-8")
    assert "54" in report and "123" in report
    html = (cwd / "hipcal-out" / "report.html").read_text(encoding="utf-8")
    assert "data:image/png;base64," in html
    # self-contained: nothing loaded from the network
    assert re.search(r"""src\s*=\s*["']https?:""", html) is None
    assert re.search(r"""<link[^>]+href\s*=\s*["']https?:""", html) is None


def test_calibrate_paper_example_says_30_measurements(capsys, tmp_path, monkeypatch):
    _report()
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, ["calibrate", "--example", "paper", "--compare", "none"])
    assert code == 0, err
    assert "30 scalar" in out
    report = (tmp_path / "hipcal-out" / "report.md").read_text(encoding="utf-8")
    assert "30 scalar" in report
    model = read_model(tmp_path / "hipcal-out" / "model.json")
    assert model.calibration["scalar_measurements"] == 30
    assert model.calibration["groups"] == 5


def test_calibrate_replaces_an_earlier_hipcal_output(capsys, tmp_path, monkeypatch):
    _report()
    monkeypatch.chdir(tmp_path)
    old = tmp_path / "hipcal-out"
    old.mkdir()
    (old / "report.md").write_text("old report\n")
    (old / "stale.png").write_bytes(b"stale")
    # issue 10: a file hipcal did not write (no manifest names it) makes it refuse, untouched
    code, out, err = _run(capsys, ["calibrate", "--example", "paper", "--compare", "none"])
    assert code == 2 and "holds files hipcal did not write (stale.png)" in err
    assert (old / "report.md").read_text() == "old report\n"
    # the files its manifest names are hipcal's: replaced, and the stale one removed
    (old / ".hipcal-manifest.json").write_text(
        json.dumps({"format": "hipcal-output", "files": ["report.md", "stale.png"]}))
    code, out, err = _run(capsys, ["calibrate", "--example", "paper", "--compare", "none"])
    assert code == 0, err
    assert (old / "report.md").read_text() != "old report\n"
    assert not (old / "stale.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hipcal-out"]


def test_simulate_writes_dataset_and_truth(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, ["simulate", "--random-errors", "--seed", "4", "--poses",
                                   "gait:6", "--repeats", "3", "-o", "sim.csv"])
    assert code == 0, err
    assert "sim.csv" in out
    ds = read_dataset(tmp_path / "sim.csv", 2)
    assert ds.n_groups == 6 and ds.n_rows == 18
    np.testing.assert_array_equal(ds.repeats, 3)
    truth = read_model(tmp_path / "sim-truth.json")
    m = default_machine()
    # --seed 4 seeds three independent streams (errors, poses, noise); the errors use the first
    error_seed = np.random.SeedSequence(4).spawn(3)[0]
    np.testing.assert_allclose(truth.errors.values, random_errors(m, error_seed).values,
                               rtol=1e-12, atol=1e-15)
    assert truth.simulation["poses"] == "gait:6"
    assert truth.simulation["seed"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim-truth.json", "sim.csv"]
    # ... and the simulated dataset round-trips into a calibration-ready dataset
    code, out, err = _run(capsys, ["identifiability", "sim.csv"])
    assert code == 0, err
    assert "rank" in out


def test_simulate_with_errors_file_and_one_platform(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert _run(capsys, ["simulate", "--random-errors", "--seed", "1", "--poses", "gait:2",
                         "-o", "a.csv", "--truth", "t.json"])[0] == 0
    code, out, err = _run(capsys, ["simulate", "--errors", "t.json", "--poses", "gait:3",
                                   "--platforms", "1", "--noise-deg", "0", "--noise-mm", "0",
                                   "-o", "b.csv"])
    assert code == 0, err
    ds = read_dataset(tmp_path / "b.csv", 2)
    assert ds.measured[:, 0].all() and not ds.measured[:, 1].any()
    truth = read_model(tmp_path / "b-truth.json")
    np.testing.assert_allclose(truth.errors.values, read_model(tmp_path / "t.json").errors.values)


def test_identifiability_random50_prints_rank_54(capsys):
    code, out, err = _run(capsys, ["identifiability", "--poses", "random:50"])
    assert code == 0, err
    assert "rank 54 of 123" in out
    assert "300 scalar measurements" in out
    code, out, err = _run(capsys, ["identifiability", "--poses", "gait:10", "--all"])
    assert code == 0, err
    assert "rank 54 of 123" in out
    assert "dal1_11" in out and "not observable" in out


# ----------------------------------------------------------------------------------------
# bad input: exit 2, one line on stderr, no output folder, an earlier one untouched

GAIT_ROWS = list(csv.reader(example_path("gait").read_text(encoding="utf-8").splitlines()))
HEADER = GAIT_ROWS[0]


def _write(path: Path, rows: list[list[str]]) -> Path:
    path.write_text("\n".join(",".join(r) for r in rows) + "\n", encoding="utf-8")
    return path


def _bad_empty(d: Path) -> tuple[Path, tuple[str, ...]]:
    p = d / "empty.csv"
    p.write_text("")
    return p, ("empty.csv",)


def _bad_missing_columns(d: Path):
    keep = [i for i, h in enumerate(HEADER) if h != "L3_mm"]
    return _write(d / "missing.csv", [[r[i] for i in keep] for r in GAIT_ROWS]), \
        ("missing.csv", "L3_mm")


def _bad_non_numeric(d: Path):
    rows = [list(r) for r in GAIT_ROWS]
    rows[7][HEADER.index("p2_beta_deg")] = "12.5deg"
    return _write(d / "text.csv", rows), ("text.csv", "row 7", "p2_beta_deg")


def _bad_no_attitude(d: Path):
    rows = [list(r) for r in GAIT_ROWS]
    for c in [h for h in HEADER if h.startswith(("p1_", "p2_"))]:
        rows[12][HEADER.index(c)] = ""
    return _write(d / "noatt.csv", rows), ("noatt.csv", "row 12", "p1_alpha_deg")


def _bad_base_underdetermined(d: Path):
    """3 groups (18 scalar measurements) with --method base: the machine has 54."""
    rows = [GAIT_ROWS[0]] + [r for r in GAIT_ROWS[1:] if int(r[0]) <= 3]
    return _write(d / "three.csv", rows), ("three.csv", "base")


def _good_gait(d: Path):
    """Good data, but a solver allowed too few evaluations to converge."""
    return _write(d / "gait.csv", [list(r) for r in GAIT_ROWS]), ("gait.csv", "converge")


def _bad_inconsistent(d: Path):
    """Measured attitudes wildly inconsistent with any machine: no model can fit them."""
    rng = np.random.default_rng(1)
    rows = [list(r) for r in GAIT_ROWS]
    for r in rows[1:]:
        for c in HEADER:
            if c.startswith(("p1_", "p2_")) and "beta" not in c:
                r[HEADER.index(c)] = f"{rng.uniform(-80, 80):.6f}"
    return _write(d / "wild.csv", rows), ("wild.csv", "does not fit")


BAD = {
    "empty-file": (_bad_empty, ()),
    "missing-columns": (_bad_missing_columns, ()),
    "non-numeric-cell": (_bad_non_numeric, ()),
    "row-without-attitude": (_bad_no_attitude, ()),
    "base-fewer-residuals-than-base-parameters": (_bad_base_underdetermined,
                                                  ("--method", "base")),
    # Measured attitudes no machine can explain: the solve converges, but the model misses
    # the data by orders of magnitude, so nothing is written (--force would).
    "data-inconsistent-with-any-machine": (_bad_inconsistent, ()),
}


@pytest.mark.parametrize("case", list(BAD))
def test_calibrate_bad_input(case, capsys, tmp_path, monkeypatch):
    _report()
    make, extra = BAD[case]
    data_dir = tmp_path / "data"
    data_dir.mkdir()
    path, words = make(data_dir)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    # an earlier hipcal output must survive a failed run untouched
    earlier = work / "hipcal-out"
    earlier.mkdir()
    (earlier / "report.md").write_text("earlier report\n")
    (earlier / "model.json").write_text("{}\n")
    before = _snapshot(earlier)
    code, out, err = _run(capsys, ["calibrate", str(path), "--compare", "none", *extra])
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hipcal: error: ")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert _snapshot(earlier) == before
    assert sorted(p.name for p in work.iterdir()) == ["hipcal-out"]
    # and with a fresh --out: no folder at all
    code, out, err = _run(capsys, ["calibrate", str(path), "--compare", "none", "--out",
                                   "fresh", *extra])
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (work / "fresh").exists()
    assert sorted(p.name for p in work.iterdir()) == ["hipcal-out"]


def test_calibrate_non_converging_solve_exits_1(capsys, tmp_path, monkeypatch):
    """A solve that does not converge is not bad input (issue 9): exit 1, one line naming
    the file, nothing written; --force writes the report, which flags it."""
    _report()
    path, words = _good_gait(tmp_path)
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, ["calibrate", str(path), "--compare", "none",
                                   "--max-nfev", "2"])
    assert code == 1, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hipcal: error: ")
    assert all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "hipcal-out").exists()
    code, out, err = _run(capsys, ["calibrate", str(path), "--compare", "none",
                                   "--max-nfev", "2", "--force"])
    assert code == 0, err
    assert "did not converge" in (tmp_path / "hipcal-out" / "report.md").read_text()


def test_calibrate_refuses_a_foreign_out_folder(capsys, tmp_path, monkeypatch):
    _report()
    monkeypatch.chdir(tmp_path)
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("precious\n")
    code, out, err = _run(capsys, ["calibrate", "--example", "paper", "--out", "thesis"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "thesis" in lines[0]
    assert _snapshot(foreign) == {"chapter1.tex": b"precious\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]


def test_simulate_and_identifiability_bad_input(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = _run(capsys, ["simulate", "--random-errors", "--poses", "gait:0", "-o",
                                   "x.csv"])
    assert code == 2 and "gait:0" in err and len(err.strip().splitlines()) == 1
    code, out, err = _run(capsys, ["simulate", "--random-errors", "--noise-deg", "-1", "-o",
                                   "x.csv"])
    assert code == 2 and "--noise-deg" in err
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "bad.json").write_text(json.dumps({"format": "nope"}))
    code, out, err = _run(capsys, ["simulate", "--errors", "bad.json", "-o", "x.csv"])
    assert code == 2 and "bad.json" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]
    code, out, err = _run(capsys, ["identifiability"])
    assert code == 2 and "--poses" in err
    (tmp_path / "empty.csv").write_text("")
    code, out, err = _run(capsys, ["identifiability", "empty.csv"])
    assert code == 2 and "empty.csv" in err


def test_pose_file_errors_name_the_file_and_row(capsys, tmp_path, monkeypatch):
    """issue 10: `simulate --poses in.csv` said "target pose 2: leg 11: ..." (no file)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in.csv").write_text("t_s,alpha_deg,beta_deg,gamma_deg\n0,0,0,0\n1,0,0,90\n")
    for argv in (["simulate", "--random-errors", "--poses", "in.csv", "-o", "d.csv"],
                 ["identifiability", "--poses", "in.csv"]):
        code, out, err = _run(capsys, argv)
        assert code == 2 and err.startswith("hipcal: error: in.csv, row 2: leg 11: "), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv"]


def test_simulate_refuses_an_output_equal_to_an_input(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    from hipcal.machine import write_machine

    write_machine(tmp_path / "m.toml", default_machine())
    before = (tmp_path / "m.toml").read_bytes()
    code, out, err = _run(capsys, ["simulate", "--random-errors", "--machine", "m.toml",
                                   "-o", "m.toml"])
    assert code == 2 and "is also the input" in err
    assert (tmp_path / "m.toml").read_bytes() == before
    code, out, err = _run(capsys, ["simulate", "--random-errors", "-o", "d.csv",
                                   "--truth", "d.csv"])
    assert code == 2 and "are the same file" in err and not (tmp_path / "d.csv").exists()


def test_calibrate_refuses_a_folder_with_user_files_and_an_input_inside(capsys, tmp_path,
                                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    cal = tmp_path / "cal"
    cal.mkdir()
    (cal / "report.md").write_text("mine\n")
    (cal / "thesis.tex").write_text("mine\n")
    code, out, err = _run(capsys, ["calibrate", "-o", "cal"])
    assert code == 2 and "holds files hipcal did not write (thesis.tex)" in err
    (cal / "thesis.tex").unlink()
    (cal / "data.csv").write_bytes(example_path("paper").read_bytes())
    code, out, err = _run(capsys, ["calibrate", "cal/data.csv", "-o", "cal"])
    assert code == 2 and "inside the output folder" in err
    assert sorted(p.name for p in cal.iterdir()) == ["data.csv", "report.md"]


def test_dataset_checks_sigma_reference_only_and_row_numbers(capsys, tmp_path):
    head = "group,L1_mm,L2_mm,L3_mm,p1_alpha_deg,p1_beta_deg,p1_gamma_deg"
    cases = {
        "sigma.csv": (head + ",sigma_deg\n1,600,600,600,0,0,0,1e-300\n",
                      "row 1, column 'sigma_deg': sigma_deg must be at least 1e-06 deg"),
        "ref.csv": (head + ",reference\n1,600,600,600,0,0,0,1\n2,620,600,600,0,0,1,1\n",
                    "every row is a reference row"),
        "blank.csv": (head + ",reference\n\n1,600,600,600,0,0,0,0\n2,620,600,600,0,0,1,2\n",
                      "row 3, column 'reference'"),
    }
    for name, (text, fragment) in cases.items():
        (tmp_path / name).write_text(text)
        code, out, err = _run(capsys, ["calibrate", str(tmp_path / name), "-o",
                                       str(tmp_path / "cal")])
        assert code == 2 and fragment in err, (name, err)
    assert not (tmp_path / "cal").exists()


def test_simulate_keeps_a_plans_reference_rows(tmp_path):
    """`hipcal plan --reference home` writes reference rows; simulating the plan keeps them
    as reference measurements (issue 11 item 7), not as poses to command."""
    from hipcal.cli import main
    from hipcal.data import read_dataset

    plan = tmp_path / "plan.csv"
    assert main(["plan", "--groups", "3", "--pool", "random:60", "--sensor", "imu",
                 "--reference", "home", "-o", str(plan)]) == 0
    data = tmp_path / "d.csv"
    assert main(["simulate", "--random-errors", "--poses", str(plan), "-o", str(data)]) == 0
    ds = read_dataset(data)
    assert int(ds.reference.sum()) == 2 and ds.n_groups == 5


def test_shim_advice_names_the_folder_it_wrote(tmp_path, capsys):
    from hipcal.cli import main

    out = tmp_path / "cal"
    assert main(["calibrate", "--compare", "none", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"hipcal adjust --model {out}/model.json" in text
    assert f"{out}/model.json" in (out / "summary.json").read_text()


def test_calibrate_hands_the_figures_to_its_workers_while_it_calibrates(tmp_path, capsys,
                                                                         monkeypatch):
    # issue 13: the workers draw while the comparison, prediction and verdict are
    # computed; the folder is the one the main process alone writes.
    import os

    import hipcal.calibrate as hc
    from hipcal.report import FIGURE_FILES
    from hipcal.report import workers as w

    monkeypatch.chdir(tmp_path)
    assert _run(capsys, ["simulate", "--random-errors", "--seed", "2", "--poses", "gait:6",
                         "-o", "d.csv"])[0] == 0
    monkeypatch.setattr(w, "_default_count", lambda: 0)
    assert _run(capsys, ["calibrate", "d.csv", "--out", "alone"])[0] == 0
    calls, inside, pool = [], [], []
    original_calibrate, original_submit = hc.calibrate, w.FigureWorkers.submit

    def calibrate(*args, **kwargs):
        inside.append(True)
        try:
            return original_calibrate(*args, **kwargs)
        finally:
            inside.pop()

    def submit(self, jobs):
        calls.append((bool(inside), sorted(j.file for j in jobs)))
        pool.append(self)
        original_submit(self, jobs)

    monkeypatch.setattr(hc, "calibrate", calibrate)
    monkeypatch.setattr(w.FigureWorkers, "submit", submit)
    monkeypatch.setattr(w, "_default_count", lambda: 2 if hasattr(os, "fork") else 0)
    assert _run(capsys, ["calibrate", "d.csv", "--out", "forked"])[0] == 0
    if hasattr(os, "fork"):
        files = sorted(FIGURE_FILES.values())
        assert calls[0] == (True, files)                      # early; then the report's
        assert calls[1:] and all(c == (False, files) for c in calls[1:])
        assert pool[0]._done                                  # every PNG from the workers
    alone, forked = _snapshot(tmp_path / "alone"), _snapshot(tmp_path / "forked")
    assert sorted(alone) == sorted(forked)
    for name in FIGURE_FILES.values():
        assert forked[name] == alone[name], name


def test_the_calibrate_command_imports_without_scipy():
    # hipcal calibrate forks its figure workers once its module is imported: scipy (and
    # numba, matplotlib) load after the fork, in the process that needs them (issue 13).
    import os
    import subprocess
    import sys

    code = ("import sys, hipcal.cli.calibrate\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & "
            "{'scipy', 'numba', 'matplotlib'}))")
    src = str(Path(__file__).resolve().parents[1] / "src")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60, env=dict(os.environ, PYTHONPATH=src))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


def test_calibrate_runs_every_blas_on_one_thread(tmp_path):
    # scipy's own OpenBLAS must be loaded before the one-thread limit is set: loaded
    # inside it (the imports are lazy), it ran on two threads. In a fresh process, where
    # nothing has loaded scipy yet.
    pytest.importorskip("threadpoolctl")
    import os
    import subprocess
    import sys

    from hipcal.blas import THREAD_VARIABLES

    code = ("import sys\n"
            "import hipcal.calibrate as c\n"
            "from threadpoolctl import threadpool_info\n"
            "from hipcal.cli import main\n"
            "real, seen = c.calibrate, []\n"
            "def spy(*a, **k):\n"
            "    out = real(*a, **k)\n"
            "    seen.extend(i['num_threads'] for i in threadpool_info()\n"
            "                if i['user_api'] == 'blas')\n"
            "    return out\n"
            "c.calibrate = spy\n"
            "assert main(sys.argv[1:]) == 0\n"
            "print(seen)\n")
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES}
    env.update(PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"), MPLBACKEND="Agg")
    p = subprocess.run([sys.executable, "-c", code, "calibrate", "--example", "paper",
                        "--force", "--compare", "none", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    seen = eval(p.stdout.strip().splitlines()[-1])       # noqa: S307 - a list of ints
    assert seen and all(n == 1 for n in seen), seen


def test_progress_line_says_the_time_left_of_a_long_stage(monkeypatch):
    """On a terminal the fold count, and after a few seconds the time left at the rate
    so far (exact refits on many groups take minutes); nothing when not a terminal."""
    import io

    from hipcal.cli.calibrate import _Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    now = [100.0]
    out = Tty()
    monkeypatch.setattr("sys.stderr", out)
    p = _Progress(clock=lambda: now[0])
    p("cross-validation (map)", 1, 1000)
    now[0] += 2.0
    p("cross-validation (map)", 3, 1000)                  # 2 s in: no estimate yet
    now[0] += 8.0
    p("cross-validation (map)", 11, 1000)                 # 1 fold/s: 989 s left
    now[0] += 1.0
    p("cross-validation (paper)", 1, 4)                   # a new stage starts afresh
    p("cross-validation (paper)", 4, 4)
    now[0] += 600.0
    p("cross-validation (paper)", 1, 4)                   # and so does a stage run again
    now[0] += 4.0
    p("cross-validation (paper)", 3, 4)
    lines = out.getvalue().split("\r")[1:]
    assert [ln.rstrip() for ln in lines[:2]] == ["cross-validation (map): 1/1000",
                                                 "cross-validation (map): 3/1000"]
    assert lines[2].rstrip() == "cross-validation (map): 11/1000, about 16 min left"
    assert lines[3].rstrip() == "cross-validation (paper): 1/4"
    assert lines[4].rstrip() == "cross-validation (paper): 4/4" and lines[4].endswith("\n")
    assert lines[6].rstrip() == "cross-validation (paper): 3/4, about 2 s left"
    quiet = io.StringIO()
    monkeypatch.setattr("sys.stderr", quiet)              # not a terminal: silent
    p("cross-validation (map)", 12, 1000)
    assert quiet.getvalue() == ""


def test_compare_names_each_method_once():
    from hipcal.cli.calibrate import _compare

    assert _compare("paper, paper,base,map", "map") == ("paper", "base")
    assert _compare("none", "map") == ()
