"""Tests of the verdict as calibrate computes it (hipcal.assess) and of summary.json
(hipcal.report.trust): the must-show cases of issue 11 and the numbers against the report."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

from hipcal.assess import heldout_rates
from hipcal.bundled import example_path
from hipcal.calibrate import calibrate
from hipcal.cli.main import main
from hipcal.data import read_dataset
from hipcal.jsonio import loads_checked
from hipcal.kinematics import inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import gait_attitudes, poses_from_spec
from hipcal.report import write_report
from hipcal.report.trust import SUMMARY_FORMAT, SUMMARY_VERSION
from hipcal.simulate import random_errors, simulate, write_simulation


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def truth(machine):
    return random_errors(machine, seed=3)


@pytest.fixture(scope="module")
def small(machine, truth, tmp_path_factory):
    """A two-platform gait calibration with its report folder."""
    sim = simulate(machine, truth, poses_from_spec("gait:6"), repeats=2)
    cal = calibrate(machine, sim.dataset, compare=())
    out = tmp_path_factory.mktemp("summary")
    write_report(cal, out)
    return cal, out


def _strict(text: str) -> object:
    def bad(c: str) -> float:
        raise ValueError(f"non-strict JSON constant {c}")
    json.loads(text, parse_constant=bad)
    return loads_checked(text, "summary.json")


def test_summary_json_is_strict_versioned_and_matches_the_report(small):
    cal, out = small
    s = _strict((out / "summary.json").read_text(encoding="utf-8"))
    assert s["format"] == SUMMARY_FORMAT and s["version"] == SUMMARY_VERSION
    assert s["verdict"]["verdict"] == cal.verdict.level
    assert s["headline"] == cal.verdict.headline()
    assert s["rank"] == cal.identifiability.rank and s["method"] == "map"
    assert s["sensor"] == "ideal" and s["noise_deg"] == pytest.approx(0.003)
    assert s["priors"]["length_mm"] == 0.5 and s["priors"]["angle_deg"] == pytest.approx(0.2)
    md = (out / "report.md").read_text(encoding="utf-8")
    html_text = (out / "report.html").read_text(encoding="utf-8")
    assert cal.verdict.headline() in md
    # The accuracy table of the report carries the same numbers as summary.json.
    for j in (1, 2):
        acc = s["accuracy"][str(j)]
        for key, label in (("held_out_rms_deg", "held-out RMS achieved"),
                           ("predicted_held_out_rms_deg", "held-out RMS predicted")):
            row = re.search(rf"^\| {j} \| {re.escape(label)}[^|]* \| (\S+) \| (\S+) \| (\S+) \|",
                            md, re.M)
            assert row, (j, label)
            got = [float(x) for x in row.groups()]
            want = [acc[key][a] for a in ("alpha", "beta", "gamma")]
            assert got == pytest.approx(want, abs=5.1e-5)
        assert acc["held_out_rms_deg"]["gamma"] == pytest.approx(
            cal.validation.out_after.rms[j - 1, 2])
    ws = s["workspace_prediction"]
    assert ws["compensated_rms_deg"]["gamma"] == pytest.approx(
        cal.prediction.evaluations[0].compensated_rms_deg[2])
    # The two-station trade-off: the other platform's miss under --platform 1 and 2.
    ts = s["two_station"]
    assert set(ts["cases"]) == {"nominal", "1", "2", "both"}
    assert ts["other_platform_max_deg"]["1"]["gamma"] == pytest.approx(
        cal.two_station.max_deg["1"][1, 2])
    assert ts["cases"]["1"]["1"]["max_deg"]["gamma"] < 1e-6     # compensated platform: exact
    row = re.search(r"^\| shared compromise \(--platform both\) \|(.*)\|$", md, re.M)
    cells = [float(x) for x in row.group(1).split("|")]
    flat = [ts["cases"]["both"][p]["max_deg"][a] for p in ("1", "2")
            for a in ("alpha", "beta", "gamma")]
    assert cells == pytest.approx(flat, abs=5.1e-5)
    # Shim advice: recommended when the compromise misses the target, with its gain.
    adv = s["shim_advice"]
    worst = max(flat)
    assert adv["recommended"] == (worst > s["target_deg"])
    if adv["recommended"]:
        after = max(v for p in adv["both_after"]["max_deg"].values() for v in p.values())
        assert after < worst
        assert "hipcal adjust --model" in adv["action"] and adv["action"] in md
        assert adv["seconds"] < 5.0
    # The verdict and the held-out accuracy come first in the HTML, before any large table.
    pos = html_text.index('id="verdict-line"')
    assert pos < html_text.index('id="accuracy"') < html_text.index("<figure")
    assert html_text.index('id="accuracy"') < html_text.index('id="table3"')
    assert "<details>" in html_text[html_text.index('id="table3"'):]


def test_verdict_ok_on_random_poses_with_ideal_sensors(machine, truth):
    sim = simulate(machine, truth, poses_from_spec("random:50", seed=1), seed=1)
    cal = calibrate(machine, sim.dataset, compare=())
    assert cal.verdict.level == "ok", cal.verdict_lines()
    assert [r.code for r in cal.verdict.reasons] == ["sensor"]      # the info finding only
    lines = cal.summary_lines()
    assert lines[1] == "verdict: ok: no criterion found a problem"


def _latency_dataset(machine, truth, tau_s, k=30):
    t = np.arange(k) / k
    ds = simulate(machine, truth, gait_attitudes(t, "iso14242-paper", 1.0), seed=5).dataset
    h = 1e-4
    v = (inverse_kinematics(machine, None, gait_attitudes(t + h, "iso14242-paper", 1.0)).modules
         - inverse_kinematics(machine, None, gait_attitudes(t - h, "iso14242-paper", 1.0))
         .modules) / (2 * h)
    ds = dataclasses.replace(ds, velocities_mm_s=v, has_velocities=True, t_s=t)
    rates = heldout_rates(machine, truth, ds)
    # A reading delayed by tau is the attitude tau earlier.
    return dataclasses.replace(ds, attitudes=ds.attitudes - tau_s * rates)


def test_verdict_names_an_unmodelled_latency(machine, truth):
    cal = calibrate(machine, _latency_dataset(machine, truth, 0.005), compare=())
    assert cal.verdict.level != "ok"
    codes = [r.code for r in cal.verdict.reasons]
    assert "latency" in codes, cal.verdict_lines()
    lat = cal.verdict.reasons[codes.index("latency")]
    assert 3.0 < lat.value < 7.0 and "imu+latency" in lat.action      # ms, truth 5 ms


def test_verdict_on_the_paper_data(machine):
    ds = read_dataset(example_path("paper"), machine.n_platforms)
    cal = calibrate(machine, ds, compare=())
    assert cal.verdict.level in ("check", "do-not-use")
    codes = {r.code for r in cal.verdict.reasons}
    assert {"heldout", "prior"} <= codes
    lines = cal.summary_lines()
    assert lines[0].startswith("data: ") and lines[1].startswith("verdict: ")


def test_cli_target_and_prior_model(machine, truth, tmp_path, capsys):
    sim = simulate(machine, truth, poses_from_spec("gait:5"), seed=2)
    data, prior = tmp_path / "d.csv", tmp_path / "prior.json"
    write_simulation(sim, str(data), str(prior))        # the truth as the prior model
    code = main(["calibrate", str(data), "--out", str(tmp_path / "o"), "--compare", "none",
                 "--target-deg", "0.5", "--prior-model", str(prior)])
    out = capsys.readouterr().out.splitlines()
    assert code == 0
    assert out[1].startswith("verdict: ")
    s = _strict((tmp_path / "o" / "summary.json").read_text(encoding="utf-8"))
    assert s["target_deg"] == 0.5 and s["priors"]["mean"] == "prior model"
    assert any("summary.json" in x for x in out)


def test_heldout_rates_against_finite_differences(machine, truth):
    from hipcal.kinematics import forward_kinematics

    ds = simulate(machine, truth, poses_from_spec("random:4", seed=7), seed=7).dataset
    v = np.array([[3.0, -2.0, 1.0], [0.5, 4.0, -1.0], [-2.0, 1.0, 2.5], [1.0, 1.0, 1.0]])
    exact = np.stack([forward_kinematics(machine, truth, ds.modules_mm, platform=j + 1)
                      .attitudes for j in range(2)], axis=1)
    ds = dataclasses.replace(ds, attitudes=exact, velocities_mm_s=v, has_velocities=True)
    got = heldout_rates(machine, truth, ds)
    h = 1e-4
    for j in range(2):
        fd = (forward_kinematics(machine, truth, ds.modules_mm + h * v, platform=j + 1).attitudes
              - forward_kinematics(machine, truth, ds.modules_mm - h * v, platform=j + 1)
              .attitudes) / (2 * h)
        assert np.allclose(got[:, j], fd, atol=1e-7)
    assert heldout_rates(machine, truth, dataclasses.replace(ds, has_velocities=False)) is None
