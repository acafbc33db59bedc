"""Tests of hipcal.limits and of `hipcal check` / `hipcal trajectory --force`."""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from hipcal.cli import main
from hipcal.csvio import read_table
from hipcal.errors import InputError
from hipcal.kinematics import OK, inverse_kinematics
from hipcal.limits import (
    LIMIT_NAMES,
    check_poses,
    check_trajectory,
    joint_usage,
    mean_gait_attitude,
    module_rates,
    socket_axes,
    u_neutral_axes,
)
from hipcal.machine import Limits, default_machine, machine_to_toml, write_machine
from hipcal.model import Model, write_model
from hipcal.motion import gait_attitudes, random_attitudes, sample_times, trajectory
from hipcal.params import ErrorParameters, prior_std
from hipcal.transforms import matrices_from_euler

MOD = ("L1_mm", "L2_mm", "L3_mm")


def _gait(law: str = "iso14242-paper", rate: float = 100.0, f: float = 1.0):
    t = sample_times(rate, 1.0, f)
    return t, gait_attitudes(t, law, f)


def _machine(**limits):
    m = default_machine()
    return m.with_changes(limits=dataclasses.replace(m.limits, **limits))


def _random_errors(seed: int = 7, scale: float = 1.0) -> ErrorParameters:
    m = default_machine()
    z = ErrorParameters.zeros(2)
    rng = np.random.default_rng(seed)
    return z.with_values(scale * rng.normal(size=len(z.names)) * prior_std(m))


# ----------------------------------------------------------------------------------------
# definitions


def test_mean_gait_attitude_is_the_law_offsets():
    np.testing.assert_allclose(np.rad2deg(mean_gait_attitude()), [1.5, -4.0, 3.5], atol=1e-12)


def test_axes_are_the_levers_at_the_mean_attitude():
    """At the mean gait attitude the S rotation and U deflection vanish by definition."""
    m = default_machine()
    sock = socket_axes(m)
    np.testing.assert_allclose(np.linalg.norm(sock, axis=1), 1.0, atol=1e-12)
    for j in (1, 2):
        np.testing.assert_allclose(u_neutral_axes(m, j), u_neutral_axes(m, 1), atol=1e-12)
        u = joint_usage(m, None, mean_gait_attitude()[None], platform=j)
        np.testing.assert_allclose(u.s_angle, 0.0, atol=1e-7)
        np.testing.assert_allclose(u.u_deflection, 0.0, atol=1e-7)
    # Levers point down from the S joint to its U joint (slider below).
    assert np.all(sock[:, 2] < -0.5)


def _ideal_levers(m, att):
    """S->U unit vectors in the platform frame, ideal vector model of SPEC §2 (oracle)."""
    n = att.shape[0]
    R = matrices_from_euler(att)
    out = np.empty((n, 3, 3))
    for i in range(3):
        p = np.array([m.ra * math.cos(m.alpha_o[i]), m.ra * math.sin(m.alpha_o[i]), 0.0])
        a = np.array([0.0, 0.0, m.h[0]]) + R @ p
        bx, by = m.rb * math.cos(m.beta_o[i]), m.rb * math.sin(m.beta_o[i])
        bz = a[:, 2] - np.sqrt(m.l**2 - (a[:, 0] - bx) ** 2 - (a[:, 1] - by) ** 2)
        b = np.column_stack([np.full(n, bx), np.full(n, by), bz])
        out[:, i] = np.einsum("nba,nb->na", R, (b - a) / m.l)
    return out


def test_s_angle_matches_the_ideal_vector_model():
    m = default_machine()
    att = np.vstack([_gait()[1], random_attitudes(50, seed=4)])
    u = joint_usage(m, None, att)
    lev = _ideal_levers(m, att)
    sock = _ideal_levers(m, mean_gait_attitude()[None])[0]
    expect = np.arccos(np.clip(np.einsum("nia,ia->ni", lev, sock), -1, 1))
    np.testing.assert_allclose(u.s_angle, expect, atol=1e-7)
    np.testing.assert_allclose(socket_axes(m), sock, atol=1e-12)


def test_joint_usage_along_the_paper_gait():
    """SPEC §2: S-joint cone half-angle <= 24 deg, cond(dL/dtheta) 1.1-3.9 along the gait."""
    m = default_machine()
    t, att = _gait()
    for j in (1, 2):
        u = joint_usage(m, None, att, platform=j)
        assert (u.status == OK).all()
        s_max = np.rad2deg(u.s_angle.max())
        assert 20.0 < s_max <= 24.0 < math.degrees(m.s_joint_limit)
        cond = 1.0 / u.inv_condition
        assert 1.05 < cond.min() < 1.2 and 3.7 < cond.max() < 3.95
        ik = inverse_kinematics(m, None, att, platform=j)
        np.testing.assert_array_equal(u.theta1, ik.q[..., 1])
        np.testing.assert_array_equal(u.theta2, ik.q[..., 2])
        np.testing.assert_allclose(u.modules, ik.modules, atol=0)
        assert np.all(u.u_deflection < np.deg2rad(15)) and np.all(u.reach_margin > 100)


def test_joint_usage_is_vectorised_and_fast():
    m = default_machine()
    errors = _random_errors()
    att = random_attitudes(2000, seed=11)
    joint_usage(m, errors, att[:3])                       # warm-up (numba cache)
    t0 = time.perf_counter()
    u = joint_usage(m, errors, att)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0, f"joint_usage of 2000 poses took {elapsed:.3f} s"
    for k in (0, 777, 1999):
        one = joint_usage(m, errors, att[k:k + 1])
        np.testing.assert_allclose(one.s_angle[0], u.s_angle[k], atol=1e-12)
        np.testing.assert_allclose(one.inv_condition[0], u.inv_condition[k], atol=1e-12)


def test_errors_change_the_usage_but_not_the_axes():
    m = default_machine()
    att = _gait()[1]
    nominal = joint_usage(m, None, att)
    model = joint_usage(m, _random_errors(), att)
    diff = np.abs(model.s_angle - nominal.s_angle).max()
    assert 1e-5 < diff < np.deg2rad(1.0)


def test_unreachable_pose_is_flagged_not_raised():
    m = default_machine()
    att = np.deg2rad([[0.0, 0.0, 0.0], [0.0, 0.0, 90.0]])
    u = joint_usage(m, None, att)
    assert (u.status[0] == OK).all() and (u.status[1] != OK).all()
    assert np.isnan(u.s_angle[1]).all() and np.isnan(u.inv_condition[1])
    assert (u.reach_margin[1] < 0).any()


def test_socket_axes_from_the_machine_file(tmp_path):
    m = _machine(socket_axes=((0.0, 0.0, -1.0),) * 3)
    np.testing.assert_array_equal(socket_axes(m), [[0, 0, -1]] * 3)
    path = tmp_path / "m.toml"
    write_machine(path, m)
    assert "socket_axes" in path.read_text()
    u = joint_usage(m, None, mean_gait_attitude()[None])
    lev = socket_axes(default_machine())
    np.testing.assert_allclose(u.s_angle[0], np.arccos(-lev[:, 2]), atol=1e-9)


def test_module_rates_against_analytic_derivatives():
    f, n = 1.3, 200
    period = 1.0 / f
    t = np.arange(n) * period / n
    w = 2 * np.pi * f
    y = np.column_stack([50 * np.sin(w * t + k) for k in range(3)])
    v, a = module_rates(t, y, period)
    dv = np.column_stack([50 * w * np.cos(w * t + k) for k in range(3)])
    da = np.column_stack([-50 * w**2 * np.sin(w * t + k) for k in range(3)])
    np.testing.assert_allclose(v, dv, atol=1e-3 * np.abs(dv).max())
    np.testing.assert_allclose(a, da, atol=2e-3 * np.abs(da).max())
    # Without wrap the ends are one-sided (second order): still close, but not exact.
    v2, _ = module_rates(t, y)
    np.testing.assert_allclose(v2, dv, atol=5e-3 * np.abs(dv).max())
    assert np.abs(v2[0] - v[0]).max() > 0
    with pytest.raises(InputError):
        module_rates(t, y, period_s=0.5 * period)


# ----------------------------------------------------------------------------------------
# check_trajectory


def test_check_paper_gait_passes_with_margins():
    m = default_machine()
    t, att = _gait()
    r = check_trajectory(m, None, t, att, period_s=1.0)
    assert r.ok and r.violations == ()
    assert [x.name for x in r.margins] == list(LIMIT_NAMES)
    s = r.margin("S-joint rotation")
    assert s.upper == 30.0 and 6.0 < s.margin < 10.0 and s.where.startswith("leg ")
    assert s.t_s == t[s.sample]
    assert r.margin("stroke").margin > 100 and r.margin("conditioning").margin > 0.2
    assert r.margin("velocity").margin is None            # no limit set: reported only
    assert set(r.usage) == {1, 2}
    np.testing.assert_allclose(r.usage[2].attitudes, att, atol=1e-9)
    text = r.table()
    for name in LIMIT_NAMES:
        assert name in text


def test_velocity_scales_with_frequency():
    m = default_machine()
    r1 = check_trajectory(m, None, *_gait(f=1.0), period_s=1.0)
    r2 = check_trajectory(m, None, *_gait(rate=200.0, f=2.0), period_s=0.5)
    np.testing.assert_allclose(r2.velocity, 2 * r1.velocity, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r2.acceleration, 4 * r1.acceleration, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("limit, value, name", [
    ("velocity_mm_s", 200.0, "velocity"),
    ("acceleration_mm_s2", 1500.0, "acceleration"),
])
def test_velocity_and_acceleration_limits_trigger(limit, value, name):
    t, att = _gait()
    r = check_trajectory(_machine(**{limit: value}), None, t, att, period_s=1.0)
    assert not r.ok
    assert {v.limit for v in r.violations} == {name}
    row = r.margin(name)
    assert row.margin < 0 and row.exceeded > 0 and row.where.startswith("module ")
    first = r.first_violations()[0]
    assert abs(first.value) > value and first.leg.startswith("module ")
    # A generous limit passes.
    assert check_trajectory(_machine(**{limit: 10 * value}), None, t, att, period_s=1.0).ok


def test_s_joint_limit_triggers_with_sample_time_and_leg():
    m = default_machine().with_changes(s_joint_limit=math.radians(10.0))
    t, att = _gait()
    r = check_trajectory(m, None, t, att, period_s=1.0)
    assert not r.ok
    v = r.first_violations()[0]
    assert v.limit == "S-joint rotation" and v.value > 10.0
    assert re.fullmatch(r"leg [12][123]", v.leg)
    assert v.t_s == t[v.sample]
    assert "t = " in v.message() and v.leg in v.message()
    u = r.usage[int(v.leg[4])]
    assert np.rad2deg(u.s_angle[v.sample, int(v.leg[5]) - 1]) == pytest.approx(v.value)


def test_conditioning_and_stroke_limits_trigger():
    t, att = _gait()
    r = check_trajectory(_machine(min_condition_inverse=0.5), None, t, att, period_s=1.0)
    assert {v.limit for v in r.violations} == {"conditioning"}
    assert r.first_violations()[0].leg in ("platform 1", "platform 2")
    r = check_trajectory(_machine(stroke_mm=(600.0, 800.0)), None, t, att, period_s=1.0)
    assert {v.limit for v in r.violations} == {"stroke"}
    assert r.margin("stroke").minimum < 600.0


def test_u_joint_limit():
    t, att = _gait()
    assert check_trajectory(_machine(u_joint_limit_deg=15.0), None, t, att).ok
    r = check_trajectory(_machine(u_joint_limit_deg=5.0), None, t, att)
    assert {v.limit for v in r.violations} == {"U-joint deflection"}


def test_unreachable_sample_is_a_reachability_violation():
    m = default_machine()
    att = np.deg2rad([[0.0, 0.0, 0.0], [0.0, 0.0, 90.0], [0.0, 0.0, 5.0]])
    r = check_trajectory(m, None, np.arange(3) * 0.1, att)
    assert not r.ok
    first = r.first_violations()[0]
    assert first.limit == "reachability" and first.sample == 1
    assert "unreachable" in first.note


def test_platform_2_is_checked_where_it_goes():
    """With errors, platform 2 does not reach platform 1's attitude: FK places it."""
    m = default_machine()
    errors = _random_errors(scale=3.0)
    t, att = _gait(rate=20.0)
    r = check_trajectory(m, errors, t, att, period_s=1.0)
    np.testing.assert_allclose(r.usage[1].attitudes, att, atol=0)
    gap = np.abs(r.usage[2].attitudes - att).max()
    assert gap > 1e-4
    # The commands that platform 2 sees are the same module displacements.
    np.testing.assert_allclose(r.usage[2].modules, r.modules, atol=1e-7)
    # Given commands: the same result.
    r2 = check_trajectory(m, errors, t, att, modules=r.modules, period_s=1.0)
    np.testing.assert_allclose(r2.usage[1].s_angle, r.usage[1].s_angle, atol=1e-9)
    np.testing.assert_allclose(r2.usage[2].s_angle, r.usage[2].s_angle, atol=1e-9)


def test_one_platform_machine():
    m = default_machine().with_changes(h=(899.0,))
    t, att = _gait(rate=20.0)
    r = check_trajectory(m, None, t, att, period_s=1.0)
    assert r.ok and set(r.usage) == {1}
    assert "leg 2" not in r.table()


def test_bad_check_input():
    m = default_machine()
    t, att = _gait(rate=10.0)
    with pytest.raises(InputError):
        check_trajectory(m, None, t[:-1], att)
    with pytest.raises(InputError):
        check_trajectory(m, None, t[::-1], att)
    with pytest.raises(InputError):
        check_trajectory(m, None, t, att, platforms=(3,))


# ----------------------------------------------------------------------------------------
# CLI: hipcal check


def test_cli_check_paper_gait_passes(capsys):
    assert main(["check"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert "within all limits" in out
    for name in LIMIT_NAMES:
        assert name in out
    row = next(line for line in out.splitlines() if line.startswith("S-joint rotation"))
    assert "<= 30" in row and " ok" in row
    assert main(["check", "--trajectory", "paper-table-iv", "--frequency-hz", "1.2"]) == 0
    assert main(["check", "paper-table-iv", "--rate-hz", "50"]) == 0


def _flipped_toml(tmp_path: Path, module: int) -> Path:
    text = machine_to_toml(default_machine())
    beta = [-60.0, 60.0, 180.0]
    old = f"beta_o_deg = {beta!r}"
    assert old in text
    beta[module - 1] += 180.0
    path = tmp_path / f"flip{module}.toml"
    path.write_text(text.replace(old, f"beta_o_deg = {beta!r}"), encoding="utf-8")
    return path


@pytest.mark.parametrize("module", [1, 2, 3])
def test_cli_check_flipped_module_azimuth_is_rejected(tmp_path, capsys, module):
    """A module azimuth flipped by 180 deg: the home pose is out of the levers' reach."""
    path = _flipped_toml(tmp_path, module)
    assert main(["check", "--machine", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1
    assert path.name in err and f"leg 1{module}" in err and "unreachable" in err


def test_cli_check_small_geometry_error_exceeds_a_limit(tmp_path, capsys):
    """A socket axis 25 deg off loads fine but exceeds the S-joint limit: exit 3."""
    sock = socket_axes(default_machine())
    c, s = math.cos(math.radians(25.0)), math.sin(math.radians(25.0))
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    axes = [list(a) for a in sock]
    axes[1] = list(tilt @ sock[1])
    m = _machine(socket_axes=tuple(tuple(a) for a in axes))
    path = tmp_path / "sock.toml"
    write_machine(path, m)
    assert main(["check", "--machine", str(path)]) == 3
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 1
    hit = re.search(r"S-joint rotation exceeded at t = ([0-9.]+) s \(sample (\d+)\), "
                    r"leg (\d\d): ([0-9.]+) deg, allowed <= 30 deg", lines[0])
    assert hit, lines[0]
    assert hit[3] in ("12", "22")
    t = float(hit[1])
    assert t == pytest.approx((int(hit[2]) - 1) / 100)
    assert "LIMITS EXCEEDED" in out and "EXCEEDED (" in out


def test_cli_check_s_limit_10_deg(tmp_path, capsys):
    path = tmp_path / "s10.toml"
    write_machine(path, default_machine().with_changes(s_joint_limit=math.radians(10.0)))
    assert main(["check", "--machine", str(path)]) == 3
    out, err = capsys.readouterr()
    assert err.startswith("hipcal: S-joint rotation exceeded at t = 0 s (sample 1), leg 11")
    assert "S-joint rotation" in out


def test_cli_check_velocity_limits_from_the_machine_file(tmp_path, capsys):
    path = tmp_path / "v.toml"
    write_machine(path, _machine(velocity_mm_s=250.0, acceleration_mm_s2=2000.0))
    assert main(["check", "--machine", str(path)]) == 3
    err = capsys.readouterr().err.splitlines()
    assert [e.split(" exceeded")[0] for e in err] == ["hipcal: velocity", "hipcal: acceleration"]
    assert all("module " in e and "t = " in e for e in err)
    # Half the frequency: a quarter of the acceleration, half the velocity: within limits.
    assert main(["check", "--machine", str(path), "--frequency-hz", "0.5"]) == 0


def test_cli_check_trajectory_file_and_model(tmp_path, capsys):
    t = np.arange(20) / 20
    deg = np.rad2deg(gait_attitudes(t))
    src = tmp_path / "t.csv"
    src.write_text("t_s,alpha_deg,beta_deg,gamma_deg\n" + "".join(
        f"{tk},{a},{b},{g}\n" for tk, (a, b, g) in zip(t, deg, strict=True)))
    model = tmp_path / "model.json"
    write_model(model, Model(default_machine(), _random_errors()))
    assert main(["check", str(src), "--model", str(model)]) == 0
    assert "t.csv: 20 samples" in capsys.readouterr().out


@pytest.mark.parametrize("argv, text", [
    (["check", "paper-table-iv", "--trajectory", "iso14242-paper"], "not both"),
    (["check", "nope.csv"], "nope.csv"),
    (["check", "--frequency-hz", "0"], "--frequency-hz"),
])
def test_cli_check_bad_input_exit_2(argv, text, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and text in err


# ----------------------------------------------------------------------------------------
# CLI: hipcal trajectory refuses commands that exceed a limit


def test_cli_trajectory_refuses_without_force(tmp_path, capsys):
    path = tmp_path / "s10.toml"
    write_machine(path, default_machine().with_changes(s_joint_limit=math.radians(10.0)))
    out = tmp_path / "cmd.csv"
    out.write_text("keep me\n")
    assert main(["trajectory", "--machine", str(path), "-o", str(out)]) == 3
    stdout, err = capsys.readouterr()
    assert stdout == ""
    assert "S-joint rotation exceeded at t = " in err and "--force" in err
    assert out.read_text() == "keep me\n"
    # --force writes them, with a warning.
    assert main(["trajectory", "--machine", str(path), "-o", str(out), "--force"]) == 0
    stdout, err = capsys.readouterr()
    assert "warning: S-joint rotation exceeded" in err
    table = read_table(out)
    assert len(table) == 100 and table.header[:4] == ("t_s", *MOD)


def test_cli_trajectory_stroke_is_checked_by_the_limits(tmp_path, capsys):
    path = tmp_path / "narrow.toml"
    write_machine(path, _machine(stroke_mm=(600.0, 800.0)))
    assert main(["trajectory", "--machine", str(path), "-o", str(tmp_path / "x.csv")]) == 3
    assert "stroke exceeded" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_cli_trajectory_checks_compensated_commands(tmp_path, capsys):
    """--platform both: the written commands are what the check saw (both platforms)."""
    assert main(["trajectory", "--platform", "both", "--rate-hz", "10"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    table = read_table("t", text=out)
    modules = np.column_stack([table.column(c) for c in MOD])
    tr = trajectory("iso14242-paper", rate_hz=10)
    r = check_trajectory(default_machine(), None, tr.t_s, tr.attitudes, modules=modules,
                         period_s=1.0)
    assert r.ok


# ----------------------------------------------------------------------------------------
# check_poses (issue 9: the one limit check of `hipcal ik`)


def test_check_poses_is_check_trajectory_without_times():
    m = default_machine().with_changes(limits=Limits(stroke_mm=(620.0, 800.0),
                                                     velocity_mm_s=1e-6))
    att = np.deg2rad([[0.0, 0.0, 0.0], [5.0, -3.0, 20.0]])
    r = check_poses(m, None, att)
    # home needs 611.39 mm on every module: below the stroke; pose k is sample k, t = k
    assert [v.limit for v in r.first_violations()] == ["stroke"]
    v = r.first_violations()[0]
    assert (v.sample, v.t_s, v.leg) == (0, 0.0, "module 1")
    np.testing.assert_array_equal(r.t_s, [0.0, 1.0])
    assert not r.margin("velocity").limited           # velocity needs a timed trajectory
    ref = check_trajectory(r.machine, None, [0.0, 1.0], att)
    assert [x.margin for x in r.margins] == [x.margin for x in ref.margins]
    given = check_poses(m, None, att, modules=r.modules, platforms=(2,))
    assert list(given.usage) == [2]


# ----------------------------------------------------------------------------------------
# large inputs (issue 13): the compiled twin, blocks, joints reused


def _force_backend(monkeypatch, backend: str) -> None:
    import hipcal.limits as limits

    monkeypatch.setattr(limits, "_geometry_backend", lambda n: backend)


def test_numba_usage_twin_agrees_with_the_numpy_pass(monkeypatch):
    pytest.importorskip("numba")
    m, err = default_machine(), _random_errors(3)
    att = random_attitudes(3000, seed=11)
    att[5] = np.deg2rad([0.0, 0.0, 80.0])              # unreachable: NaN rows, same flags
    out = {}
    for backend in ("numpy", "numba"):
        _force_backend(monkeypatch, backend)
        out[backend] = joint_usage(m, err, att, platform=2)
    a, b = out["numpy"], out["numba"]
    assert np.isnan(a.s_angle[5]).all() and np.isnan(a.inv_condition[5])
    for f in ("s_angle", "u_deflection", "theta1", "theta2", "reach_margin", "inv_condition"):
        x, y = getattr(a, f), getattr(b, f)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-13, err_msg=f)
    np.testing.assert_array_equal(a.status, b.status)
    # read-only or strided inputs do not compile the kernel again (one signature)
    from hipcal.limits_numba import leg_usage

    frozen = np.array(att[::2])
    frozen.flags.writeable = False
    joint_usage(m, err, frozen, platform=1)
    check_trajectory(m, err, np.arange(len(frozen)) * 0.01, frozen)
    assert len(leg_usage.signatures) == 1


def test_closed_form_inverse_condition_matches_the_svd():
    pytest.importorskip("numba")
    from hipcal.limits_numba import inverse_condition_3x3

    rng = np.random.default_rng(2)
    for k in range(400):
        u, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        v, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        s = np.sort(10.0 ** rng.uniform(-4, 3, 3))[::-1] if k % 4 else np.array([2.0, 2, 2])
        j = (u * s) @ v.T * 10.0 ** rng.uniform(-3, 3)
        sv = np.linalg.svd(j, compute_uv=False)
        # rounding grows with the condition number (1e-12 x cond seen); machines stay
        # far below cond 1e3 (min_condition_inverse)
        ref = sv[-1] / sv[0]
        assert inverse_condition_3x3(j) == pytest.approx(ref, rel=2e-11 / ref, abs=1e-15)
        if ref > 1e-2:
            assert inverse_condition_3x3(j) == pytest.approx(ref, rel=1e-12)
    assert inverse_condition_3x3(np.zeros((3, 3))) == 0.0
    assert inverse_condition_3x3(np.diag([1.0, 1.0, 0.0])) == 0.0


def test_singular_joint_jacobian_is_conditioning_zero_not_a_crash(monkeypatch):
    # A non-finite dL/dtheta (a singular joint Jacobian) is a singular pose: 0, not a
    # LinAlgError from the SVD, in both passes.
    import hipcal.limits as limits

    m = default_machine()
    att = random_attitudes(4, seed=1)
    ik = inverse_kinematics(m, None, att)
    q = ik.q.copy()
    q[2, 1, 4] = np.inf
    axes = (socket_axes(m), u_neutral_axes(m))
    for backend in ("numpy", "numba"):
        if backend == "numba":
            pytest.importorskip("numba")
        _force_backend(monkeypatch, backend)
        u = limits._usage(m, ErrorParameters.zeros(2), att, q, ik.leg_status, ik.modules, 1,
                          axes)
        assert u.inv_condition[2] == 0.0 and np.all(u.inv_condition[[0, 1, 3]] > 0)


@pytest.mark.parametrize("block", [1, 7, 64])
def test_check_poses_in_blocks_combines_to_the_whole(block):
    from hipcal.limits import combine_checks

    m = _machine(u_joint_limit_deg=8.0)
    err = _random_errors(5)
    att = random_attitudes(150, seed=4) * 1.4
    att[[3, 90]] = np.deg2rad([0.0, 0.0, 80.0])        # unreachable rows
    whole = check_poses(m, err, att)
    parts = [check_poses(m, err, att[k:k + block], sample_offset=k)
             for k in range(0, len(att), block)]
    got = combine_checks([p.summary() for p in parts])
    assert not whole.ok and {v.limit for v in whole.violations} >= {"reachability",
                                                                    "U-joint deflection"}
    static = ("S-joint rotation", "U-joint deflection", "U-joint theta1", "U-joint theta2",
              "stroke", "conditioning", "reachability")
    for a, b in zip(whole.margins, got.margins, strict=True):
        if a.name in static:
            assert a == b or (a.name, math.isnan(a.margin)) == (b.name, math.isnan(b.margin))
    assert got.violations == whole.violations
    assert got.first_violations() == whole.first_violations()
    full = combine_checks(parts)
    np.testing.assert_array_equal(full.t_s, whole.t_s)
    for j in whole.usage:
        np.testing.assert_array_equal(full.usage[j].s_angle, whole.usage[j].s_angle)


def test_check_reuses_the_fk_joints_of_platform_2():
    # Platform 2 is evaluated with the joints its FK found, not a second IK: the same
    # usage to the solver tolerance.
    m, err = default_machine(), _random_errors(8)
    t, att = _gait()
    r = check_trajectory(m, err, t, att, period_s=1.0)
    ik1 = inverse_kinematics(m, err, att)
    from hipcal.kinematics import forward_kinematics

    fk = forward_kinematics(m, err, ik1.modules, platform=2, guess=att)
    u2 = joint_usage(m, err, fk.attitudes, platform=2)
    np.testing.assert_allclose(r.usage[2].s_angle, u2.s_angle, atol=1e-9)
    np.testing.assert_allclose(r.usage[2].inv_condition, u2.inv_condition, atol=1e-9)


# ----------------------------------------------------------------------------------------
# issue 10: NaN/inf never printed in check's table


def _traj_csv(path: Path, t, deg) -> Path:
    rows = [",".join(repr(float(x)) for x in (a, *b)) for a, b in zip(t, deg, strict=True)]
    path.write_text("t_s,alpha_deg,beta_deg,gamma_deg\n" + "\n".join(rows) + "\n")
    return path


def test_check_table_never_prints_nan_for_degenerate_time_steps(tmp_path, capsys):
    nan = re.compile(r"\b(nan|inf)\b", re.IGNORECASE)
    # a trajectory that stops (speeds 0), a single sample, every sample unreachable
    stop = _traj_csv(tmp_path / "stop.csv", np.arange(10) * 0.1, [[1.0, 2.0, 3.0]] * 10)
    one = _traj_csv(tmp_path / "one.csv", [0.0], [[1.0, 2.0, 3.0]])
    gone = _traj_csv(tmp_path / "gone.csv", np.arange(5) * 0.1, [[0.0, 0.0, 80.0]] * 5)
    for path, code in ((stop, 0), (one, 0), (gone, 3)):
        assert main(["check", str(path)]) == code
        out = capsys.readouterr().out
        assert not nan.search(out), out
    assert "unchecked" in out and "n/a: no sample has a value" in out
    # times so close that the rates overflow: refused with the reason, not a NaN table
    tiny = _traj_csv(tmp_path / "tiny.csv", np.arange(5) * 1e-300,
                     [[float(k), 0.0, 0.0] for k in range(5)])
    assert main(["check", str(tiny)]) == 2
    err = capsys.readouterr().err
    assert "tiny.csv, row 1" in err and "too close together" in err


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_check_writes_both_platforms_side_by_side_as_joint_usage_gives_them(backend,
                                                                         monkeypatch):
    """check_poses with the commands' joints fills the table's (N, 6) arrays in place
    (issue 13: no per-platform copies); each platform's usage is a view of them and equals
    joint_usage of that platform at the same attitudes and joints, NaN rows included."""
    if backend == "numba":
        pytest.importorskip("numba")
    from hipcal.compensate import command_modules

    _force_backend(monkeypatch, backend)
    m, err = default_machine(), _random_errors(9)
    att = random_attitudes(400, seed=12) * 1.3
    cmd = command_modules(m, err, att, platform=1)
    q = cmd.q.copy()
    q[17, 1] = np.nan                                  # platform 2 without joints: its IK
    r = check_poses(m, err, att, modules=cmd.modules, reached=cmd.reached, joints=q)
    s_angle = r.usage[1].s_angle
    assert s_angle.base is not None and s_angle.base is r.usage[2].s_angle.base
    for j in (1, 2):
        at_j = att if j == 1 else cmd.reached[:, 1]
        ref = joint_usage(m, err, at_j, platform=j, q=cmd.q[:, j - 1], modules=cmd.modules)
        for f in ("s_angle", "u_deflection", "theta1", "theta2", "reach_margin",
                  "inv_condition"):
            np.testing.assert_allclose(getattr(r.usage[j], f), getattr(ref, f), rtol=0,
                                       atol=1e-9 if j == 2 else 0, err_msg=f)
    worst = r.margin("S-joint rotation")
    k = np.unravel_index(np.nanargmin(30.0 - np.rad2deg(np.concatenate(
        [r.usage[1].s_angle, r.usage[2].s_angle], axis=1))), (len(att), 6))
    assert (worst.sample, worst.where) == (k[0], f"leg {1 + k[1] // 3}{1 + k[1] % 3}")


def test_rows_finite_is_isfinite_all():
    from hipcal.limits import _rows_finite

    rng = np.random.default_rng(3)
    a = rng.normal(0, 100, (500, 3, 6))
    for v in (np.nan, np.inf, -np.inf):
        a[rng.integers(0, 500, 20), rng.integers(0, 3, 20), rng.integers(0, 6, 20)] = v
    np.testing.assert_array_equal(_rows_finite(a), np.isfinite(a).all(axis=(1, 2)))
    np.testing.assert_array_equal(_rows_finite(a[:, 0]), np.isfinite(a[:, 0]).all(axis=1))


def test_inverse_condition_is_accurate_where_singular_values_nearly_coincide():
    """Smith's closed form loses digits where two eigenvalues of J^T J (or of the cofactor
    matrix's) nearly coincide (3e-9 relative, before): there the one-sided Jacobi SVD
    answers, to 1e-12 of LAPACK's, and the Jacobi SVD alone agrees everywhere."""
    pytest.importorskip("numba")
    from hipcal.limits_numba import inverse_condition_3x3, jacobi_inverse_condition

    rng = np.random.default_rng(5)
    spectra = [[2.0, 2.0, 1.0], [2.0, 1.0, 1.0], [1.0, 1.0, 1e-3], [3.0, 3.0, 3.0],
               [2.0, 2.0 * (1 - 1e-9), 1.0], [3.0, 1.0, 1.0 - 1e-7], [2.0, 2.0 * (1 - 1e-4), 1.0],
               [5.0, 1.0 + 1e-6, 1.0]]
    for s in spectra * 25 + [np.sort(10.0 ** rng.uniform(-2, 1, 3))[::-1] for _ in range(100)]:
        u, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        v, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        j = (u * np.asarray(s)) @ v.T * 10.0 ** rng.uniform(-2, 2)
        sv = np.linalg.svd(j, compute_uv=False)
        ref = sv[-1] / sv[0]
        assert inverse_condition_3x3(j) == pytest.approx(ref, rel=1e-12), s
        assert jacobi_inverse_condition(j) == pytest.approx(ref, rel=1e-12), s
    assert jacobi_inverse_condition(np.zeros((3, 3))) == 0.0
    assert jacobi_inverse_condition(np.diag([1.0, 1.0, 0.0])) == 0.0


def test_inverse_condition_of_rank_deficient_and_nan_matrices():
    """Rank 1 and 2 are singular (0 to rounding), NaN is 0 (not finite: not > 0), in the
    closed form and the Jacobi SVD alike."""
    pytest.importorskip("numba")
    from hipcal.limits_numba import inverse_condition_3x3, jacobi_inverse_condition

    rng = np.random.default_rng(9)
    for rank in (1, 2):
        for _ in range(50):
            u, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            v, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            s = np.r_[10.0 ** rng.uniform(-1, 1, rank), np.zeros(3 - rank)]
            j = (u * s) @ v.T
            assert inverse_condition_3x3(j) <= 1e-15 and jacobi_inverse_condition(j) <= 1e-15
    j = np.eye(3)
    j[1, 2] = np.nan
    assert inverse_condition_3x3(j) == 0.0
