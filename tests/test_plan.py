"""Calibration experiment design and predicted accuracy (issue 4; issue 6 item 5).

Everything is seeded. Simulated calibrations use random true machines from the
default priors (0.5 mm / 0.2 deg), attitude noise 0.003 deg and the ``map``
method. Expensive plans and simulations are module-scoped fixtures.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hipcal.backend import compiled_kernels
from hipcal.cli import COMMANDS, main
from hipcal.compensate import command_modules
from hipcal.csvio import read_table
from hipcal.estimators import estimate, frame_uncertainty
from hipcal.identify import identifiability
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.limits import check_trajectory
from hipcal.machine import Limits, default_machine
from hipcal.motion import poses_from_spec
from hipcal.params import ErrorParameters
from hipcal.plan import (
    CRITERIA,
    REJECTION_REASONS,
    candidate_pool,
    design_scores,
    monte_carlo_accuracy,
    plan_poses,
    pose_information,
    select_poses,
)
from hipcal.predict import predict_accuracy
from hipcal.simulate import random_errors, simulate

NOISE_DEG = 0.003


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def dplan(machine):
    """The default plan: 10 groups, D-optimal, from random:2000 (seed 0)."""
    return plan_poses(machine, 10)


@pytest.fixture(scope="module")
def gait10():
    return poses_from_spec("gait:10")


@pytest.fixture(scope="module")
def small_info(machine):
    pool = candidate_pool(machine, "random:300", seed=3)
    return pool, pose_information(machine, pool)


def _full_jacobian(info, indices):
    """Stacked whitened prior-scaled rows of a design, (rows, 123), plus the fixed rows."""
    return np.vstack([info.blocks[list(indices)].reshape(-1, info.blocks.shape[2]), info.fixed])


# ----------------------------------------------------------------------------------------
# candidate pool


def _violating_samples(machine, attitudes):
    """Samples that check_trajectory (the limits module's own checker) flags."""
    res = check_trajectory(machine, None, np.arange(len(attitudes), dtype=float), attitudes)
    return {v.sample for v in res.violations}


def test_default_pool_and_gait_are_feasible(machine):
    pool = candidate_pool(machine, "random:400", seed=1)
    assert pool.n_candidates == 400
    assert len(pool) + pool.n_rejected == 400
    assert set(pool.rejected) == set(REJECTION_REASONS)
    # With the defaults the paper's gait must be feasible.
    gait = candidate_pool(machine, "gait:100")
    assert len(gait) == 100 and gait.n_rejected == 0
    assert np.all(np.rad2deg(gait.s_angle_max) <= 30.0)


def test_pool_rejects_exactly_the_infeasible_poses(machine):
    tight = machine.with_changes(
        s_joint_limit=math.radians(21.0),
        limits=Limits(stroke_mm=(575.0, 680.0), min_condition_inverse=0.3,
                      u_joint_limit_deg=9.0))
    pool = candidate_pool(tight, "random:600", seed=2)
    for reason in ("S-joint rotation", "stroke", "conditioning", "U-joint deflection"):
        assert pool.rejected[reason] > 0, reason
    assert 0 < len(pool) < 600
    cand = poses_from_spec("random:600", seed=2)
    bad = _violating_samples(tight, cand)
    kept = set(pool.index.tolist())
    assert kept.isdisjoint(bad)
    assert kept | bad == set(range(600))
    # The kept poses, platform by platform, are within every limit.
    assert np.all(pool.s_angle_max <= tight.s_joint_limit)
    assert np.all(pool.inv_condition >= 0.3)
    assert np.all((pool.modules >= 575.0) & (pool.modules <= 680.0))
    # Overrides of the machine's stroke and conditioning limits.
    loose = candidate_pool(tight, "random:600", seed=2, stroke=(0.0, 2000.0),
                           min_inv_condition=0.0)
    assert loose.rejected["stroke"] == 0 and loose.rejected["conditioning"] == 0
    assert len(loose) > len(pool)


def test_pool_reports_unreachable_poses(machine, tmp_path):
    path = tmp_path / "poses.csv"
    path.write_text("t_s,alpha_deg,beta_deg,gamma_deg\n0,0,0,0\n1,0,0,85\n2,3,-4,10\n")
    pool = candidate_pool(machine, str(path))
    assert pool.rejected["unreachable"] == 1
    assert pool.index.tolist() == [0, 2]
    assert "rejected 1 (1 unreachable)" in pool.summary()


# ----------------------------------------------------------------------------------------
# information and selection


def test_information_is_the_identify_jacobian(machine, small_info):
    pool, info = small_info
    assert info.blocks.shape == (len(pool), 6, 123)
    assert info.rank == 54                     # SPEC §4: rank 54 of 123 on a rich set
    idx = [0, 5, 17, 40, 99, 120, 150, 210, 260, 290]
    sim = simulate(machine, ErrorParameters.zeros(), pool.attitudes[idx], noise_deg=0,
                   noise_mm=0)
    idn = identifiability(machine, sim.dataset)
    s = np.linalg.svd(_full_jacobian(info, idx), compute_uv=False)
    assert np.allclose(s[:idn.rank], idn.singular_values[:idn.rank], rtol=1e-6)
    sc = design_scores(info, idx)
    assert sc.rank == idn.rank
    assert sc.condition == pytest.approx(idn.condition, rel=1e-5)


def test_scores_are_the_criteria_computed_directly(small_info):
    _, info = small_info
    idx = [3, 30, 60, 90, 120, 150, 180, 210, 240, 270, 299]
    sc = design_scores(info, idx)
    j = _full_jacobian(info, idx)
    post = np.eye(123) + j.T @ j
    assert sc.log_det == pytest.approx(np.linalg.slogdet(post)[1], rel=1e-9)
    assert sc.a_trace == pytest.approx(np.trace(np.linalg.inv(post)), rel=1e-9)
    v = info.basis
    assert sc.e_min == pytest.approx(np.linalg.eigvalsh(v.T @ post @ v)[0], rel=1e-9)
    s = np.linalg.svd(j, compute_uv=False)
    s = s[s > 1e-7 * s[0]]
    assert sc.o1 == pytest.approx(math.exp(np.log(s).mean()) / math.sqrt(j.shape[0]), rel=1e-9)
    assert sc.o3 == pytest.approx(s[-1] / s[0], rel=1e-9)


def test_d_plan_is_a_local_optimum_no_swap_improves(small_info):
    _, info = small_info
    sel = select_poses(info, 8, "d", seed=0)
    assert sel.converged and sel.value >= sel.greedy_value
    best = sel.scores.log_det
    rows = info.blocks.reshape(len(info), -1, 123)
    chosen = list(sel.indices)
    for p in range(len(chosen)):
        rest = chosen[:p] + chosen[p + 1:]
        j = np.vstack([rows[rest].reshape(-1, 123)])
        base = np.eye(123) + j.T @ j
        sig = np.linalg.inv(base)
        ld0 = np.linalg.slogdet(base)[1]
        others = np.setdiff1d(np.arange(len(info)), chosen)
        b = rows[others]
        m = np.eye(6) + b @ sig @ np.swapaxes(b, 1, 2)
        gains = ld0 + np.linalg.slogdet(m)[1]
        assert gains.max() <= best + 1e-6


def test_selection_is_deterministic_with_a_seed(machine):
    a = plan_poses(machine, 6, pool="random:300", seed=5)
    b = plan_poses(machine, 6, pool="random:300", seed=5)
    c = plan_poses(machine, 6, pool="random:300", seed=6)
    assert np.array_equal(a.attitudes, b.attitudes)
    assert not np.array_equal(a.attitudes, c.attitudes)


@pytest.mark.slow
def test_criteria_differ_and_d_has_the_largest_log_det(machine):
    # A pool of 150 (small_info's 300 costs 2.4x as much: e, o1 and o3 evaluate every
    # pool pose at every step of the exchange); rank 54 is still reached by every design.
    info = pose_information(machine, candidate_pool(machine, "random:150", seed=3))
    sels = {c: select_poses(info, 10, c, seed=1) for c in CRITERIA}
    sets = {c: frozenset(s.indices.tolist()) for c, s in sels.items()}
    assert len(set(sets.values())) == len(CRITERIA)
    d = sels["d"].scores.log_det
    for c, s in sels.items():
        assert s.scores.rank == 54, c
        assert d >= s.scores.log_det - 1e-9, c
        assert len(sets[c]) == 10
    # Each worst-direction criterion improves its own index over the D-optimal design.
    assert sels["o3"].scores.o3 > sels["d"].scores.o3
    assert sels["e"].scores.e_min > sels["d"].scores.e_min


def test_every_pose_of_a_plan_is_feasible(machine, dplan):
    assert dplan.groups == 10
    idx = dplan.pool.index[dplan.selection.indices]
    cand = poses_from_spec("random:2000", seed=0)
    assert np.array_equal(cand[idx], dplan.attitudes)
    assert not _violating_samples(machine, dplan.attitudes)
    ik = inverse_kinematics(machine, None, dplan.attitudes, platform=1)
    assert np.allclose(ik.modules, dplan.modules, atol=1e-9)
    # The D-optimal plan is far better conditioned than the paper's gait samples.
    assert dplan.selection.scores.rank == 54
    assert dplan.selection.scores.condition < 2e5


def test_bad_requests_raise(machine, small_info):
    _, info = small_info
    from hipcal.errors import InputError

    with pytest.raises(InputError, match="^groups must be"):
        select_poses(info, 0)
    with pytest.raises(InputError, match="exceeds"):
        select_poses(info, len(info) + 1)
    with pytest.raises(InputError, match="^criterion must be one of"):
        select_poses(info, 3, "x")
    with pytest.raises(InputError, match="bad pose set"):
        candidate_pool(machine, "random:abc")
    with pytest.raises(InputError, match="cannot be planned"):
        plan_poses(machine, 3, pool="random:50", sensor="imu+drift")


# ----------------------------------------------------------------------------------------
# predicted accuracy against simulated calibrations


def _heldout_compensated(machine, design, seeds, targets):
    """Per machine: RMS per axis (deg) of the compensated platform-1 error of the TRUE
    machine on held-out targets after a map calibration on ``design`` (own loop)."""
    out = []
    for s in seeds:
        truth = random_errors(machine, seed=s)
        sim = simulate(machine, truth, design, noise_deg=NOISE_DEG, seed=10_000 + s)
        est = estimate(machine, sim.dataset, "map", noise_deg=NOISE_DEG, covariance=False)
        with compiled_kernels():    # 300 targets: numba 40x cheaper, the same to 1e-13
            cmd = command_modules(machine, est.errors, targets, platform=1).modules
            fk = forward_kinematics(machine, truth, cmd, platform=1, guess=targets)
        assert fk.success
        err = np.rad2deg(fk.attitudes - targets)
        out.append(np.sqrt((err**2).mean(axis=0)))
    return np.array(out)


@pytest.fixture(scope="module")
def heldout_targets(machine):
    # Held-out workspace targets, independent of the pool and of the prediction's set.
    return candidate_pool(machine, "random:300", seed=424242).attitudes


@pytest.mark.slow
def test_d_optimal_plan_beats_the_gait_samples_on_simulated_machines(machine, dplan, gait10,
                                                                     heldout_targets):
    seeds = range(8)
    d = _heldout_compensated(machine, dplan.attitudes, seeds, heldout_targets)
    g = _heldout_compensated(machine, gait10, seeds, heldout_targets)
    d_rms = np.sqrt((d**2).mean(axis=0))        # over machines and held-out poses
    g_rms = np.sqrt((g**2).mean(axis=0))
    assert np.all(d_rms <= 0.005), d_rms
    assert np.all(g_rms >= 3.0 * d_rms), (g_rms, d_rms)
    # The prediction says the same without any data.
    pd = predict_accuracy(machine, dplan)["random:500"].compensated_rms_deg
    pg = predict_accuracy(machine, gait10)["random:500"].compensated_rms_deg
    assert np.all(pd <= 0.005) and np.all(pg >= 3.0 * pd)


@pytest.fixture(scope="module")
def dplan_mc(machine, dplan):
    return monte_carlo_accuracy(machine, dplan, n_machines=24, seed=11)


@pytest.mark.slow
def test_prediction_agrees_with_monte_carlo(machine, dplan, dplan_mc):
    pred = predict_accuracy(machine, dplan)
    mc = dplan_mc
    assert mc.n_machines >= 20 and mc.time_s > 0
    for e in pred.evaluations:
        m = mc[e.name]
        assert e.n == m.n
        for got, want in ((m.compensated_rms_deg, e.compensated_rms_deg),
                          (m.rms_deg, e.rms_deg),
                          (m.compensated_p95_deg, e.compensated_p95_deg)):
            ratio = got / want
            assert np.all((ratio > 0.7) & (ratio < 1.3)), (e.name, ratio)
    # The paper's gait samples over the workspace: the prediction holds there too.
    g = poses_from_spec("gait:10")
    pg = predict_accuracy(machine, g, evaluation="random:500")
    mg = monte_carlo_accuracy(machine, g, n_machines=24, seed=12, evaluation="random:500")
    ratio = mg.evaluations[0].compensated_rms_deg / pg.evaluations[0].compensated_rms_deg
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


def test_monte_carlo_reports_progress_and_is_seeded(machine, gait10):
    calls = []
    a = monte_carlo_accuracy(machine, gait10[:6], n_machines=3, seed=4,
                             evaluation="gait:20", progress=lambda *x: calls.append(x))
    b = monte_carlo_accuracy(machine, gait10[:6], n_machines=3, seed=4, evaluation="gait:20")
    assert [c[1:] for c in calls] == [(1, 3), (2, 3), (3, 3)]
    assert np.array_equal(a.evaluations[0].compensated_rms_deg,
                          b.evaluations[0].compensated_rms_deg)


# ----------------------------------------------------------------------------------------
# sensor model and reference rows (issue 6 item 5)


@pytest.fixture(scope="module")
def imu_plans(machine):
    return (plan_poses(machine, 10, pool="random:600", sensor="imu"),
            plan_poses(machine, 10, pool="random:600", sensor="imu", reference="home"))


def test_plan_with_sensor_model_and_reference_rows(machine, imu_plans):
    no_ref, ref = imu_plans
    p_no = predict_accuracy(machine, no_ref, evaluation="random:300")
    p_ref = predict_accuracy(machine, ref, evaluation="random:300")
    # Without a reference the absolute platform frame stays uncertain by about the prior
    # on the S-triangle rotation (issue 6: about 0.16-0.21 deg), whatever the poses.
    assert np.all((p_no.home_std_deg > 0.12) & (p_no.home_std_deg < 0.25))
    # One reference row per platform at home (0.01 deg) pins it.
    assert np.all(p_ref.home_std_deg < 0.0125)
    assert np.all(p_ref.evaluations[0].compensated_rms_deg
                  < 0.2 * p_no.evaluations[0].compensated_rms_deg)
    assert p_no.rank == 46 and p_ref.rank == 52
    # The prediction's frame uncertainty is what the estimate's own posterior says.
    truth = random_errors(machine, seed=21)
    sim = simulate(machine, truth, no_ref.attitudes, seed=22, imu_mount_deg=1.0, runs=1)
    est = estimate(machine, sim.dataset, "map", sensor="imu")
    fu = np.rad2deg(frame_uncertainty(machine, est))
    assert np.allclose(fu, p_no.home_std_deg, rtol=0.1)
    # The CSV carries the reference rows.
    header, cols = ref.table(machine)
    assert header[-2:] == ["reference", "reference_platform"]
    assert cols[-2][-2:] == [1, 1] and cols[-1][-2:] == [1, 2]


def test_sensor_prediction_agrees_with_monte_carlo(machine, imu_plans):
    _, ref = imu_plans
    pred = predict_accuracy(machine, ref, evaluation="random:300")
    mc = monte_carlo_accuracy(machine, ref, n_machines=20, seed=0, evaluation="random:300")
    assert mc.n_machines >= 16, mc.failed
    ratio = mc.evaluations[0].compensated_rms_deg / pred.evaluations[0].compensated_rms_deg
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


# ----------------------------------------------------------------------------------------
# command line


PLAN_COLUMNS = ["group", "alpha_deg", "beta_deg", "gamma_deg", "L1_mm", "L2_mm", "L3_mm"]


def test_cli_plan_writes_the_csv_and_prints_both_predictions(tmp_path: Path, capsys, machine):
    assert "plan" in COMMANDS
    out = tmp_path / "plan.csv"
    code = main(["plan", "--groups", "6", "--pool", "random:300", "--seed", "2", "-o", str(out)])
    text = capsys.readouterr()
    assert code == 0, text.err
    table = read_table(out)
    assert list(table.header) == PLAN_COLUMNS
    assert len(table) == 6
    assert table.column("group").tolist() == [1, 2, 3, 4, 5, 6]
    att = np.deg2rad(np.column_stack([table.column(c) for c in PLAN_COLUMNS[1:4]]))
    mod = np.column_stack([table.column(c) for c in PLAN_COLUMNS[4:]])
    ik = inverse_kinematics(machine, None, att, platform=1)
    assert np.allclose(ik.modules, mod, atol=1e-4)
    assert "this plan" in text.out and "paper gait:10" in text.out
    assert "workspace random:500" in text.out and "gait gait:100" in text.out
    assert "rank / condition number" in text.out
    lib = plan_poses(machine, 6, pool="random:300", seed=2)
    assert np.allclose(np.rad2deg(lib.attitudes), np.rad2deg(att), atol=1e-5)


def test_cli_plan_to_stdout_keeps_the_report_on_stderr(capsys):
    code = main(["plan", "--groups", "3", "--pool", "gait:40", "--criterion", "A"])
    text = capsys.readouterr()
    assert code == 0, text.err
    lines = text.out.strip().splitlines()
    assert lines[0] == ",".join(PLAN_COLUMNS) and len(lines) == 4
    assert "paper gait:10" in text.err


@pytest.mark.parametrize("argv, message", [
    (["--groups", "0"], "--groups"),
    (["--groups", "31", "--pool", "random:30"], "exceeds"),
    (["--pool", "random:abc"], "bad pose set"),
    (["--pool", "nosuchfile.csv"], "no such file"),
    (["--criterion", "x"], "--criterion"),
    (["--noise-deg", "-1"], "--noise-deg"),
])
def test_cli_plan_bad_input_exits_2_with_one_line(argv, message, capsys, tmp_path):
    out = tmp_path / "p.csv"
    code = main(["plan", *argv, "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not out.exists()


# ----------------------------------------------------------------------------------------
# large pools (issue 13): feasibility in chunks, memory bound refused before any work


def test_candidate_pool_in_chunks_equals_one_piece(machine, monkeypatch):
    import hipcal.plan.pool as pool_mod

    one = candidate_pool(machine, "random:300", seed=3)
    monkeypatch.setattr(pool_mod, "POOL_CHUNK", 37)
    chunked = candidate_pool(machine, "random:300", seed=3)
    assert chunked.rejected == one.rejected and chunked.n_candidates == one.n_candidates
    np.testing.assert_array_equal(chunked.index, one.index)
    for name in ("attitudes", "modules", "platform_attitudes", "s_angle_max", "inv_condition"):
        np.testing.assert_array_equal(getattr(chunked, name), getattr(one, name))


def test_plan_refuses_a_pool_beyond_its_memory_bound_at_once(machine, capsys, tmp_path):
    """random:1000000 would need ~27 GiB of pose information: refused before the pool is
    built (well under a second of work), naming the limit; the CLI exits 2, one line."""
    import time

    from hipcal.errors import InputError
    from hipcal.plan.selection import check_pool_size

    t0 = time.perf_counter()
    with pytest.raises(InputError, match=r"limit of 2 GiB; use at most \d+ candidates") as e:
        plan_poses(machine, 10, pool="random:1000000")
    assert e.value.option == "pool" and time.perf_counter() - t0 < 5.0
    assert check_pool_size(machine, 2000, "random:2000") < 2 * 2**30
    out = tmp_path / "never-written.csv"
    code = main(["plan", "--pool", "random:1000000", "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "--pool" in err and "GiB" in err
    assert not out.exists() and not list(tmp_path.iterdir())
