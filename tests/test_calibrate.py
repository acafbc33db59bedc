"""The calibration pipeline end to end (SPEC §7, issue 3): accuracy of the identified
model on held-out poses, compensation on the TRUE machine, warnings and comparison.

Accuracy protocol (issue 3): true errors drawn from the priors (0.5 mm / 0.2 deg),
attitude noise 0.003 deg and displacement noise 0.001 mm on every row (one row
per pose, the simulator's default), ``map`` estimation, then 200 other random
workspace poses, noise-free, of the same true machine.
"""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.calibrate import Calibration, calibrate
from hipcal.compensate import command_modules
from hipcal.estimators import estimate
from hipcal.kinematics import forward_kinematics
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.params import prior_std
from hipcal.simulate import random_errors, simulate
from hipcal.validate import predict_attitudes

#: pose set -> held-out RMS bound per axis, deg (issue 3).
BOUNDS = {"gait:10": 0.04, "random:50": 0.005}
SEEDS = (1, 2, 3)
TEST_POSES = random_attitudes(200, seed=424242)


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _rms_deg(a, b):
    """RMS over poses per (platform,) axis, deg."""
    return np.sqrt(np.mean(np.rad2deg(a - b) ** 2, axis=0))


@pytest.fixture(scope="module", params=[(spec, seed) for spec in BOUNDS for seed in SEEDS],
                ids=lambda p: f"{p[0]}-seed{p[1]}")
def accuracy(request, machine):
    spec, seed = request.param
    truth = random_errors(machine, seed=seed)
    # random:K training poses use their own seed, never the test poses' seed.
    train = simulate(machine, truth, poses_from_spec(spec, seed=100 + seed), noise_deg=0.003,
                     noise_mm=0.001, seed=seed).dataset
    test = simulate(machine, truth, TEST_POSES, noise_deg=0, noise_mm=0).dataset
    est = estimate(machine, train, "map")
    pred = predict_attitudes(machine, est.errors, test)
    nominal = predict_attitudes(machine, None, test)
    cmd = command_modules(machine, est.errors, TEST_POSES, platform=1)
    reached = forward_kinematics(machine, truth, cmd.modules, platform=1, guess=TEST_POSES)
    assert reached.success
    cmd0 = command_modules(machine, None, TEST_POSES, platform=1)
    reached0 = forward_kinematics(machine, truth, cmd0.modules, platform=1, guess=TEST_POSES)
    return {
        "spec": spec, "bound": BOUNDS[spec], "est": est,
        "pred": _rms_deg(pred, test.attitudes),                    # (2, 3)
        "nominal": _rms_deg(nominal, test.attitudes),              # (2, 3)
        "comp": _rms_deg(reached.attitudes, TEST_POSES),           # (3,)
        "comp_nominal": _rms_deg(reached0.attitudes, TEST_POSES),  # (3,)
    }


def test_map_heldout_prediction_accuracy(accuracy):
    a = accuracy
    assert a["pred"].shape == (2, 3)
    assert np.all(a["pred"] < a["bound"]), f"{a['spec']}: held-out RMS {a['pred']} deg"
    # the nominal machine is far off, so the bound means something
    assert a["nominal"].max() > 0.2


def test_compensated_commands_drive_the_true_machine(accuracy):
    a = accuracy
    assert np.all(a["comp"] < a["bound"]), f"{a['spec']}: compensated RMS {a['comp']} deg"
    assert a["comp_nominal"].max() > 0.2


# ----------------------------------------------------------------------------------------
# the pipeline object


@pytest.fixture(scope="module")
def gait10(machine):
    """A simulated machine (seed 1) on gait:10, 5 repeats, the default noise."""
    truth = random_errors(machine, seed=1)
    return simulate(machine, truth, poses_from_spec("gait:10"), repeats=5, seed=1).dataset


@pytest.fixture(scope="module")
def cal_map(machine, gait10) -> Calibration:
    return calibrate(machine, gait10, compare=("paper",))


def test_calibrate_map_with_paper_comparison(cal_map, gait10):
    cal = cal_map
    assert cal.method == "map"
    assert cal.identifiability.rank == 54
    assert cal.validation.heldout == "leave-one-group-out"
    assert set(cal.comparison) == {"paper"}
    p_est, p_val = cal.comparison["paper"]
    assert p_est.method == "paper"
    assert p_est.estimated.all() and "7 iterations" in p_est.message
    assert p_val.heldout == "leave-one-group-out"
    assert p_val.out_after.rms.shape == (2, 3)
    assert np.all(np.isfinite(p_val.out_after.rms))
    # its own numbers, not map's
    assert np.abs(p_val.out_after.rms - cal.validation.out_after.rms).max() > 1e-6
    # both calibrate far better than the nominal machine held out
    assert cal.validation.out_after.rms.max() < 0.05 < cal.validation.out_before.rms.max()
    lines = cal.summary_lines()
    text = "\n".join(lines)
    assert "rank 54" in text and "method: map" in text
    line = [x for x in lines if "method paper" in x]
    assert len(line) == 1
    for j in range(2):
        for x in p_val.out_after.rms[j]:
            assert f"{x:.4f}" in line[0]
    # provenance in the model
    c = cal.model.calibration
    assert c["method"] == "map" and c["rank"] == 54
    assert c["scalar_measurements"] == 60 and c["groups"] == 10
    assert set(c["metrics"]) == {"heldout", "in_sample", "held_out"}
    assert set(cal.timings) >= {"identifiability", "estimate_map", "validate_map",
                                "estimate_paper", "validate_paper"}
    # Honest about the data: the note says how many combinations are determined.
    assert any("54 independent combinations" in n for n in cal.notes)
    assert any("60 scalar measurements" in n for n in cal.notes)
    assert not any("condition number" in n for n in cal.notes)


def test_calibrate_base_carries_the_conditioning_warning(machine, gait10):
    cal = calibrate(machine, gait10, method="base", compare=())
    assert cal.estimate.warnings
    assert any("condition number" in w for w in cal.estimate.warnings)
    assert any("condition number" in n for n in cal.notes)
    assert any("condition number" in x for x in cal.summary_lines())
    assert cal.comparison == {}


def test_calibrate_with_validation_set(machine, gait10):
    truth = random_errors(machine, seed=1)
    val = simulate(machine, truth, random_attitudes(20, seed=77), repeats=5, seed=78).dataset
    cal = calibrate(machine, gait10, validation=val, compare=())
    assert cal.validation.heldout.startswith("validation set")
    assert cal.validation_dataset is val
    assert cal.validation.out_after.n.tolist() == [20, 20]
    assert "validate_map" in cal.timings


def test_calibrate_refuses_bad_requests(machine, gait10):
    from hipcal.errors import InputError

    with pytest.raises(InputError, match="^method must be one of"):
        calibrate(machine, gait10, method="best")
    with pytest.raises(InputError, match="leave-one-group-out"):
        calibrate(machine, gait10.subset([0]))


def test_prior_model_makes_a_short_verification_run_suffice(machine):
    # After hipcal adjust: the machine is known well; a 3-group verification run started
    # from the accurate model (the prior mean) holds out far better than from zero.
    truth = random_errors(machine, seed=11)
    sim = simulate(machine, truth, poses_from_spec("random:3", seed=4), seed=4)
    rng = np.random.default_rng(0)
    known = type(truth)(truth.names, truth.values + 0.05 * rng.standard_normal(
        truth.values.size) * prior_std(machine, truth.names))     # 5 % of the prior
    zero = calibrate(machine, sim.dataset, compare=())
    near = calibrate(machine, sim.dataset, compare=(), prior_model=known)
    assert near.prior_mean is known
    assert near.validation.out_after.rms.max() < 0.5 * zero.validation.out_after.rms.max()
    # the prior check measures the distance from the prior mean, not from zero
    assert "prior" not in {r.code for r in near.verdict.reasons}


def test_summary_has_no_nan_lines_for_an_unmeasured_platform(machine):
    # One IMU (platform 1 only): platform 2 has no statistics and says so once.
    truth = random_errors(machine, seed=3)
    sim = simulate(machine, truth, poses_from_spec("random:8", seed=3), seed=3, platforms=(1,))
    cal = calibrate(machine, sim.dataset, compare=())
    text = "\n".join(cal.summary_lines())
    assert "nan" not in text.replace("nan / nan", "") and "nan / nan" not in text
    assert "platform 2: not measured in this dataset" in text
    assert "termination condition" not in text      # scipy's words translated


def test_calibrate_refuses_data_beyond_the_memory_bound_before_any_work(machine, gait10,
                                                                        monkeypatch):
    """Issue 10: a dataset whose Jacobians would not fit is refused at once, naming the
    limit, never a MemoryError after minutes of work."""
    import hipcal.identify as idmod
    from hipcal.errors import InputError

    monkeypatch.setattr(idmod, "MEMORY_LIMIT_BYTES", 2**16)
    with pytest.raises(InputError, match="more than hipcal's limit of 0 GiB") as e:
        calibrate(machine, gait10, compare=())
    assert e.value.file == gait10.source


def test_calibrate_shares_the_nominal_jacobian(machine, gait10, monkeypatch):
    """The nominal residuals are built once: identifiability and both fits (map, paper)
    start from them (one nominal evaluation instead of three)."""
    import hipcal.calibrate as calmod
    import hipcal.estimators as estmod

    calls = []
    real = estmod.attitude_residuals

    def counting(machine_, errors, *a, **k):
        calls.append(bool(np.any(errors.values)))
        return real(machine_, errors, *a, **k)

    monkeypatch.setattr(estmod, "attitude_residuals", counting)
    monkeypatch.setattr(calmod, "attitude_residuals", counting)
    cal = calibrate(machine, gait10, compare=("paper",))
    assert calls.count(False) == 1
    # the result keeps no Jacobian (memory of large datasets)
    assert cal.estimate.residuals is None and cal.comparison["paper"][0].residuals is None
