"""The paper side by side (issue 11): detection of the paper's Table IV and the report section."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hipcal.bundled import example_path, matches_paper, paper_tables
from hipcal.calibrate import calibrate
from hipcal.data import read_dataset
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec
from hipcal.report import write_report
from hipcal.report.sections import paper_comparison
from hipcal.simulate import random_errors, simulate


def test_the_paper_example_matches_and_the_gait_example_does_not() -> None:
    paper = read_dataset(example_path("paper"), 2)
    assert matches_paper(paper)
    assert not matches_paper(read_dataset(example_path("gait"), 2))
    moved = paper.attitudes.copy()
    moved[2, 1, 0] += np.deg2rad(0.02)               # one value off by more than print precision
    assert not matches_paper(dataclasses.replace(paper, attitudes=moved))


@pytest.fixture(scope="module")
def paper_report(tmp_path_factory):
    cal = calibrate(default_machine(), read_dataset(example_path("paper"), 2), compare=())
    out = tmp_path_factory.mktemp("paper")
    write_report(cal, out)
    return cal, (out / "report.md").read_text(encoding="utf-8")


def test_paper_report_has_the_papers_tables(paper_report) -> None:
    cal, md = paper_report
    assert cal.paper is not None
    assert cal.paper.table_iii == paper_tables()["table_iii"]["values"]
    assert "## The paper side by side" in md
    section = md.split("## The paper side by side", 1)[1].split("\n## ", 1)[0]
    for printed in ("-1.7557", "2.1747", "0.0556", "1.1700", "0.0616"):   # Tables III and V
        assert printed in section
    assert "in-sample over its 10 measured groups" in section
    assert "36 equations per attitude" in section
    assert f"determine {cal.identifiability.rank} independent combinations" in section


def test_simulated_report_has_no_paper_section(tmp_path) -> None:
    m = default_machine()
    sim = simulate(m, random_errors(m, 3), poses_from_spec("gait:6"), repeats=2)
    cal = calibrate(m, sim.dataset, compare=())
    assert cal.paper is None and paper_comparison(cal) == []
    write_report(cal, tmp_path)
    assert "paper side by side" not in (tmp_path / "report.md").read_text(encoding="utf-8")
