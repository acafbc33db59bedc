"""Tests of hipcal.report: the files, their content, self-containment and a browser render."""

from __future__ import annotations

import ast
import dataclasses
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from hipcal.calibrate import calibrate
from hipcal.errors import InputError
from hipcal.identify import COMBINED, IDENTIFIABLE, NOT_OBSERVABLE
from hipcal.limits import CheckResult
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.mpl import DPI
from hipcal.names import parameter_names
from hipcal.report import FIGURE_FILES, compact_names, write_report
from hipcal.report.figures import (
    REPORT_DPI,
    plot_attitude_errors,
    plot_errors,
    plot_spectrum,
)
from hipcal.simulate import random_errors, simulate

#: Expected (height, width) in pixels of each figure for the two-platform machine.
_R = REPORT_DPI
_SIZES = {"fig4_trajectory.png": (4 * _R, 15 * _R), "fig6_errors.png": (8 * _R, 14 * _R),
          "fig7_attitude_errors.png": (round(2 * 3.6 * _R), 15 * _R),
          "spectrum.png": (4 * _R, 8 * _R), "joint_usage.png": (7 * _R, 13 * _R)}


@pytest.fixture(scope="module")
def cal():
    m = default_machine()
    sim = simulate(m, random_errors(m, 3), poses_from_spec("gait:6"), repeats=2)
    return calibrate(m, sim.dataset, compare=())


@pytest.fixture(scope="module")
def report_dir(cal, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    files = write_report(cal, out)
    return out, files


def test_all_files_written(report_dir):
    out, files = report_dir
    names = ["report.md", "report.html", *FIGURE_FILES.values(), "summary.json"]
    assert [p.name for p in files] == names
    assert sorted(p.name for p in out.iterdir()) == sorted(names)   # no temporary leftovers
    for p in files:
        assert p.stat().st_size > 0


@pytest.mark.parametrize("name", list(_SIZES))
def test_figure_sizes(report_dir, name):
    out, _ = report_dir
    img = imread(out / name)
    assert img.shape[:2] == _SIZES[name]
    assert img[..., :3].std() > 0.01


def test_markdown_content(cal, report_dir):
    out, _ = report_dir
    md = (out / "report.md").read_text(encoding="utf-8")
    idn = cal.identifiability
    n = len(idn.names)
    assert f"rank {idn.rank} of {n}" in md
    assert f"The data determine {idn.rank} independent combinations of the {n}" in md
    assert f"{idn.count(NOT_OBSERVABLE)} not at all" in md
    assert f"{idn.count(IDENTIFIABLE)} are determined individually" in md
    assert f"{idn.count(COMBINED)} only in combination" in md
    assert "da2–da4, dal1–dal5 of every leg" in md         # not observable, compactly
    assert "cannot hold" in md and "123" in md and "60 scalar measurements" in md
    for head in ("## Table III", "## Table IV", "## Table V", "## Identifiability",
                 "## Timings"):
        assert head in md
    # the statement comes first after the header table
    assert md.index("What the data determine") < md.index("Table III")
    for note in cal.notes:
        assert f"> **Note:** {note}" in md or f"> **WARNING:** {note}" in md
    # every parameter has a Table III row, with its unit
    for name in cal.estimate.names:
        assert re.search(rf"^\| {name} \| -?\d+\.\d{{4}} \| .* \| (mm|deg) \|", md, re.M), name
    # Table IV: 4 decimals in degrees, held-out column for LOGO
    assert "held-out α (deg)" in md and "nominal γ (deg)" in md
    g = np.rad2deg(cal.dataset.attitudes[0, 0, 2])
    assert f"{g:.4f}" in md
    # Table V carries in-sample and held-out rows and the geodesic
    assert "p1 geodesic (deg)" in md and "p2 δγ (deg)" in md
    assert md.count("| held-out (LOGO) | after (map) |") == 3
    rms = cal.validation.out_after.rms[1, 2]
    assert f"{rms:.4f}" in md
    for f in FIGURE_FILES.values():
        assert f"]({f})" in md


def test_html_self_contained(report_dir):
    out, _ = report_dir
    text = (out / "report.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    refs = re.findall(r"""(?:src|href)\s*=\s*["']?([^"' >]+)""", text, re.I)
    assert refs
    for ref in refs:
        assert not re.match(r"(https?:)?//", ref, re.I), ref
        assert ref.startswith(("data:image/png;base64,", "#")), ref[:40]
    assert not re.search(r"url\(\s*['\"]?(https?:)?//", text)
    assert "<script" not in text.lower() and "@import" not in text
    assert text.count('src="data:image/png;base64,') == len(FIGURE_FILES)
    assert "Table III" in text and "Table IV" in text and "Table V" in text
    assert 'class="warning' in text


def test_html_statement_matches_markdown(cal, report_dir):
    out, _ = report_dir
    html_text = (out / "report.html").read_text(encoding="utf-8")
    idn = cal.identifiability
    assert f"rank {idn.rank} of {len(idn.names)}" in html_text


def test_base_method_condition_warning_is_prominent(cal, tmp_path):
    # A `base` run on badly conditioned data, as identify.estimate reports it.
    warning = ("the base parameter set is badly conditioned on this data (condition number "
               "3e+06): measurement noise is amplified by up to that factor in the estimate")
    idn = cal.identifiability
    est = dataclasses.replace(cal.estimate, method="base", warnings=(warning,),
                              estimated=np.isin(cal.estimate.names, idn.base))
    c = dataclasses.replace(cal, estimate=est, notes=(warning, *cal.notes),
                            identifiability=dataclasses.replace(idn, condition=3e6))
    write_report(c, tmp_path)
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    html_text = (tmp_path / "report.html").read_text(encoding="utf-8")
    assert f"> **WARNING:** {warning}" in md
    assert md.index("What the data determine") < md.index(warning) < md.index("Not observable (")
    assert md.count(warning) == 1                      # notes and warnings not duplicated
    assert 'class="warning severe"' in html_text
    assert html_text.index("warning severe") < html_text.index('<h2 id="table3"')
    assert "fixed at 0" in md                           # parameters outside the base set


def test_missing_folder_and_bad_law(cal, tmp_path):
    with pytest.raises(InputError, match="folder does not exist"):
        write_report(cal, tmp_path / "nope")
    with pytest.raises(InputError, match="unknown gait law"):
        write_report(cal, tmp_path, trajectory_law="moonwalk")
    assert list(tmp_path.iterdir()) == []


def test_compact_names():
    names = parameter_names(2)
    sel = [n for n in names if n.split("_")[0] in {"da2", "da3", "da4", "dal1", "dal2", "dal3",
                                                  "dal4", "dal5"}]
    assert compact_names(sel, names) == "da2–da4, dal1–dal5 of every leg"
    assert compact_names([], names) == "none"
    assert compact_names(["dL_11", "dl_11", "dd_2"], names) == "leg 11: dL, dl; dd_2"
    one = parameter_names(1)
    assert compact_names([n for n in one if n.startswith("db_")], one) == "db of every leg"


def test_plot_helpers_standalone(tmp_path):
    names = parameter_names(1)
    v = np.linspace(-1e-3, 1e-3, len(names))
    classes = [IDENTIFIABLE, COMBINED, NOT_OBSERVABLE] * (len(names) // 3)
    plot_errors(tmp_path / "e.png", names, v, np.abs(v), classes)
    assert imread(tmp_path / "e.png").shape[:2] == (8 * DPI, 14 * DPI)
    err = np.deg2rad(np.random.default_rng(0).normal(0, 0.1, (5, 1, 3)))
    plot_attitude_errors(tmp_path / "a.png", np.arange(1, 6), err, err / 10, err / 5)
    assert imread(tmp_path / "a.png").shape[:2] == (round(3.6 * DPI), 15 * DPI)
    plot_spectrum(tmp_path / "s.png", np.r_[np.logspace(3, -2, 10), 1e-12, 0.0], 10, 1e-7)
    assert imread(tmp_path / "s.png").shape[:2] == (4 * DPI, 8 * DPI)
    with pytest.raises(ValueError, match="classes"):
        plot_errors(tmp_path / "x.png", names, v, v, classes[:-1])
    assert not (tmp_path / "x.png").exists()


def test_fig7_labels_the_groups_once_per_panel():
    # Up to 30 integer group ids: marks, grid and labels as single artists and texts on
    # every panel (x_marks), the ids and "group" under the bottom row only; more groups,
    # or ids that need an offset, keep matplotlib's ticks.
    from hipcal.report.figures import DRAW

    rng = np.random.default_rng(0)
    err = np.deg2rad(rng.normal(0, 0.1, (20, 2, 3)))
    groups = np.arange(1, 21)
    fig = DRAW["attitude_errors"](groups, err, err / 10, err / 5)
    axes = fig.axes
    assert len(axes) == 6 and not any(ax.xaxis.get_visible() for ax in axes)
    want = [str(k) for k in groups] + ["group"]
    bottom = [[t.get_text() for t in ax.texts] for ax in axes[3:]]
    assert all(b[-len(want):] == want for b in bottom)
    assert all("group" not in [t.get_text() for t in ax.texts] for ax in axes[:3])
    assert all(len(ax.collections) == 2 for ax in axes)          # the x and the y grid
    for ids in (np.arange(1, 41), 100_000 + np.arange(1, 21)):
        many = np.deg2rad(rng.normal(0, 0.1, (ids.size, 2, 3)))
        fig = DRAW["attitude_errors"](ids, many, many / 10)
        assert fig.axes[-1].xaxis.get_visible() and fig.axes[-1].get_xlabel() == "group"


# ------------------------------------------------------------------------------ issue 9

#: Modules that evaluate the model: the report formats what the Calibration holds instead.
_COMPUTING = ("hipcal.kinematics", "hipcal.compensate", "hipcal.limits", "hipcal.chain",
              "hipcal.transforms", "hipcal.simulate", "hipcal.plan")
#: The one exception: plot_joint_usage, given joint usages and times instead of a
#: CheckResult (standalone use, not the report), derives the module rates.
_ALLOWED = {("figures.py", "hipcal.limits", "module_rates")}


def _runtime_imports(path: Path) -> list[tuple[str, str]]:
    """(module, name) of every import in a file, outside ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    type_only = {id(n) for node in ast.walk(tree)
                 if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING"
                 for n in ast.walk(node)}
    out = []
    for node in ast.walk(tree):
        if id(node) in type_only:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, "") for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.name}: relative import"
            out += [(node.module, a.name) for a in node.names]
    return out


def test_report_package_computes_nothing():
    import hipcal.report

    files = sorted(Path(hipcal.report.__file__).parent.glob("*.py"))
    assert {p.name for p in files} >= {"__init__.py", "blocks.py", "render.py", "sections.py",
                                       "tables.py", "figures.py", "document.py"}
    found = [(p.name, mod, name) for p in files for mod, name in _runtime_imports(p)
             if mod.startswith(_COMPUTING) and (p.name, mod, name) not in _ALLOWED]
    assert found == []
    for p in files:
        assert len(p.read_text(encoding="utf-8").splitlines()) < 700, p.name


def test_calibration_carries_the_gait_check(cal, report_dir):
    g = cal.gait
    assert g.law == "iso14242-paper" and g.checked == "compensated"
    assert isinstance(g.check, CheckResult) and g.compensated.shape == (100, 3)
    assert g.nominal_failure is g.compensation_failure is g.check_failure is None
    err = cal.attitude_errors
    assert err.before.shape == err.after.shape == cal.dataset.attitudes.shape
    assert np.nanmax(np.abs(err.before)) < np.pi
    out, _ = report_dir
    md = (out / "report.md").read_text(encoding="utf-8")
    assert f"The largest correction is {g.max_correction_mm:.4f} mm." in md
    assert f"miss the gait by up to {g.platform2_miss_deg:.4f} deg" in md
    assert "Ranges along the cycle: " + "; ".join(
        f"{mg.name} {mg.minimum:.3f}..{mg.maximum:.3f} {mg.unit}" for mg in g.check.margins
    ).replace("nan", "—") in md


def test_report_states_what_the_gait_check_could_not_compute(cal, tmp_path):
    # The check failed: said in the report, its figure left out (no silent fallback).
    no_check = dataclasses.replace(cal.gait, check=None,
                                   check_failure="cannot define the joint axes")
    (tmp_path / "a").mkdir()
    files = write_report(dataclasses.replace(cal, gait=no_check), tmp_path / "a")
    md = (tmp_path / "a" / "report.md").read_text(encoding="utf-8")
    assert ("> **WARNING:** the joint usage of the compensated iso14242-paper commands could "
            "not be evaluated with the identified model: cannot define the joint axes; the "
            "joint-usage figure is not shown") in md
    assert FIGURE_FILES["joints"] not in md and FIGURE_FILES["fig4"] in md
    assert [p.name for p in files] == ["report.md", "report.html",
                                       *(f for k, f in FIGURE_FILES.items() if k != "joints"),
                                       "summary.json"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == sorted(p.name for p in files)
    # Not even the nominal commands: Fig. 4 and the joint usage are left out, and said so.
    no_gait = dataclasses.replace(cal.gait, nominal=None, compensated=None, check=None,
                                  checked="", nominal_failure="pose 1: leg 11: unreachable")
    (tmp_path / "b").mkdir()
    files = write_report(dataclasses.replace(cal, gait=no_gait), tmp_path / "b")
    md = (tmp_path / "b" / "report.md").read_text(encoding="utf-8")
    html_text = (tmp_path / "b" / "report.html").read_text(encoding="utf-8")
    assert ("> **WARNING:** the nominal iso14242-paper commands could not be computed: pose 1: "
            "leg 11: unreachable; Fig. 4 and the joint usage are not shown") in md
    assert FIGURE_FILES["fig4"] not in md and FIGURE_FILES["joints"] not in md
    assert len(files) == 2 + 3 + 1 and html_text.count('src="data:image/png;base64,') == 3


def test_report_of_another_gait_law(cal, tmp_path):
    other = cal.with_gait_law("paper-table-iv")
    assert other.gait.law == "paper-table-iv" and cal.gait.law == "iso14242-paper"
    assert other.estimate is cal.estimate
    write_report(cal, tmp_path, trajectory_law="paper-table-iv")
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "gait law `paper-table-iv`" in md and "iso14242-paper" not in md


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


def _headless(exe: str, profile: Path, *args: str) -> list[str]:
    """A headless chromium command line with its own profile."""
    return [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
            "--no-first-run", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--hide-scrollbars", f"--user-data-dir={profile}", *args]


def test_html_renders_in_chromium(report_dir, tmp_path):
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not installed: the HTML render test needs a headless browser "
                    "(apt-get install chromium; .ci/run installs it)")
    out, _ = report_dir
    shot = tmp_path / "shot.png"
    cmd = _headless(exe, tmp_path / "profile", f"--screenshot={shot}", "--window-size=1200,2000",
                    (out / "report.html").resolve().as_uri())
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("chromium did not finish rendering report.html within 120 s")
    assert shot.exists(), f"no screenshot; chromium exit {proc.returncode}: {proc.stderr[-2000:]}"
    img = imread(shot)
    assert img.shape[:2] == (2000, 1200)
    assert img[..., :3].var() > 0


def test_first_screen_shows_the_verdict_and_the_heldout_accuracy(cal, report_dir, tmp_path):
    # In document order the verdict and the accuracy table come right after the title,
    # before the provenance, every figure and Table III (collapsed, last).
    out, _ = report_dir
    html_text = (out / "report.html").read_text(encoding="utf-8")
    body = html_text[html_text.index("<main>"):]
    verdict, accuracy = body.index('id="verdict-line"'), body.index('id="accuracy"')
    assert verdict < accuracy < body.index('id="provenance"') < body.index("<figure")
    assert accuracy < body.index('id="table3"') and "<details>" in body[body.index('id="table3"'):]
    # nothing large before them: no image, no table but the accuracy table itself
    assert "<img" not in body[:accuracy] and body[:accuracy].count("<table") == 1   # its own
    assert accuracy < body.index('class="warning')      # the reasons come below it
    assert cal.verdict.headline().split(":")[1].strip() in body[verdict:accuracy]
    exe = _chromium()
    if exe is None:
        pytest.skip("chromium not installed: the first-screen screenshot needs a headless "
                    "browser (apt-get install chromium)")
    shot = tmp_path / "first_screen.png"
    cmd = _headless(exe, tmp_path / "profile", f"--screenshot={shot}", "--window-size=1280,800",
                    (out / "report.html").resolve().as_uri())
    subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert shot.exists() and imread(shot).shape[:2] == (800, 1280)
    # The DOM positions: the verdict line and the whole accuracy table within 800 px.
    probe = tmp_path / "probe.html"
    probe.write_text(html_text.replace("</body>", (
        "<script>document.title = [document.getElementById('verdict-line'),"
        "document.getElementById('accuracy')].map(e => Math.round("
        "e.getBoundingClientRect().bottom)).join(',');</script></body>")), encoding="utf-8")
    dom = subprocess.run(_headless(exe, tmp_path / "profile2", "--window-size=1280,800",
                                   "--dump-dom", probe.resolve().as_uri()),
                         capture_output=True, text=True, timeout=120)
    m = re.search(r"<title>(\d+),(\d+)</title>", dom.stdout)
    assert m, dom.stdout[:500]
    assert int(m.group(1)) < 800 and int(m.group(2)) < 800


def test_alerts_by_level():
    from hipcal.report.blocks import Alert
    from hipcal.report.render import render_html, render_markdown

    blocks = [Alert("a", severe=True), Alert("b", level="caution"), Alert("c")]
    md = render_markdown(blocks)
    assert "> **WARNING:** a" in md and "> **Caution:** b" in md and "> **Note:** c" in md
    page = render_html(blocks, {}, "t")
    assert 'class="warning severe"' in page and 'class="warning caution"' in page
    assert 'class="warning info"' in page
    with pytest.raises(ValueError):
        _ = Alert("d", level="loud").kind
