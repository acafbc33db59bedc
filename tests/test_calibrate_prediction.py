"""calibrate reports the accuracy its dataset should give beside what it achieved (issue 4)."""

import numpy as np
import pytest

from hipcal.bundled import example_path
from hipcal.calibrate import calibrate
from hipcal.data import read_dataset
from hipcal.machine import default_machine
from hipcal.report import write_report


@pytest.fixture(scope="module")
def cal():
    return calibrate(default_machine(), read_dataset(example_path("gait")), compare=())


def test_prediction_is_computed_and_matches_the_achieved_heldout(cal):
    pred = cal.prediction
    assert pred is not None and pred.heldout is not None
    achieved = cal.validation.out_after.rms          # (P, 3) deg, leave-one-group-out
    predicted = pred.heldout.rms_deg
    assert predicted.shape == achieved.shape
    # RMS over 10 groups scatters (chi with 10 dof): agreement within a factor 2.5 per
    # platform, on the mean over the three axes.
    ratio = achieved.mean(axis=1) / predicted.mean(axis=1)
    assert np.all((ratio > 0.4) & (ratio < 2.5)), ratio
    # The design is the paper's 10 gait samples: far worse over the workspace than on them.
    workspace = pred.evaluations[0]
    assert workspace.name.startswith("workspace")
    assert workspace.compensated_rms_deg.max() > 3 * predicted.max()


def test_summary_and_report_carry_the_prediction(cal, tmp_path):
    text = "\n".join(cal.summary_lines())
    assert "predicted held-out RMS" in text and "achieved" in text
    write_report(cal, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "## Predicted accuracy of this design" in md
    assert "held-out RMS (leave-one-group-out), predicted" in md
