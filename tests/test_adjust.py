"""Platform-2 slider shims (hipcal.adjust, hipcal.compromise, hipcal.adjust_report; issue 14)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from hipcal.adjust import CASES, SHIM_NAMES, adjust_sliders, shim_jacobian, shimmed_errors
from hipcal.adjust_report import FILES, write_adjustment
from hipcal.bundled import example_path
from hipcal.compensate import command_modules, solve_both
from hipcal.compromise import (
    rotation_cost_derivatives,
    slider_hessians,
)
from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, ik_jacobians
from hipcal.machine import Machine, default_machine, machine_from_dict, machine_to_toml
from hipcal.model import Model, read_model
from hipcal.motion import gait_attitudes, trajectory
from hipcal.names import leg_slice, platform_offset_slice
from hipcal.params import ErrorParameters
from hipcal.simulate import random_errors
from hipcal.transforms import rotation_log


@pytest.fixture(scope="module")
def truth() -> Model:
    return read_model(example_path("gait").with_name("example_gait_truth.json"))


@pytest.fixture(scope="module")
def gait8() -> np.ndarray:
    return gait_attitudes(np.arange(8) / 8)


def _both_residual(machine, errors, att, shim):
    """Euler errors (N, 2, 3) rad under command_modules' both-commands: the reference."""
    cmd = command_modules(machine, shimmed_errors(errors, shim), att, platform="both")
    return cmd.reached - cmd.desired


# ------------------------------------------------------------------ (a) exact derivatives


def test_slider_hessians_match_finite_differences(truth, gait8):
    for j in (1, 2):
        dl, d2l = slider_hessians(truth.machine, truth.errors, gait8, j)
        _, dl_ref, _ = ik_jacobians(truth.machine, truth.errors, gait8, platform=j)
        assert np.allclose(dl, dl_ref, rtol=0, atol=1e-10)
        h = 1e-5
        fd = np.zeros_like(d2l)
        for c in range(3):
            d = np.zeros(3)
            d[c] = h
            up = ik_jacobians(truth.machine, truth.errors, gait8 + d, platform=j)[1]
            down = ik_jacobians(truth.machine, truth.errors, gait8 - d, platform=j)[1]
            fd[..., c] = (up - down) / (2 * h)
        assert np.abs(d2l - fd).max() < 1e-6 * np.abs(d2l).max()
        assert np.allclose(d2l, np.swapaxes(d2l, -1, -2), rtol=0, atol=1e-9)


def test_rotation_cost_derivatives_match_finite_differences():
    rng = np.random.default_rng(3)
    desired = rng.uniform(-0.4, 0.4, (6, 3))
    reached = desired + rng.normal(0.0, 0.05, (6, 3))

    def cost(x):
        return 0.5 * (rotation_log(desired, x) ** 2).sum(axis=-1)

    grad, hess = rotation_cost_derivatives(desired, reached)
    h = 1e-6
    for c in range(3):
        d = np.zeros(3)
        d[c] = h
        assert np.allclose(grad[:, c], (cost(reached + d) - cost(reached - d)) / (2 * h),
                           rtol=0, atol=1e-9)
        g_up = rotation_cost_derivatives(desired, reached + d)[0]
        g_down = rotation_cost_derivatives(desired, reached - d)[0]
        assert np.allclose(hess[:, :, c], (g_up - g_down) / (2 * h), rtol=0, atol=1e-8)


def test_shim_is_a_shift_of_the_platform_2_slider_input(truth, gait8):
    cmd = command_modules(truth.machine, truth.errors, gait8, platform="both").modules
    u = np.array([0.3, -0.2, 0.5])
    a = forward_kinematics(truth.machine, shimmed_errors(truth.errors, u), cmd, platform=2)
    b = forward_kinematics(truth.machine, truth.errors, cmd + u, platform=2)
    assert np.allclose(a.attitudes, b.attitudes, rtol=0, atol=1e-12)
    # ... and platform 1 does not see it
    c = forward_kinematics(truth.machine, shimmed_errors(truth.errors, u), cmd, platform=1)
    d = forward_kinematics(truth.machine, truth.errors, cmd, platform=1)
    assert np.array_equal(c.attitudes, d.attitudes)


@pytest.mark.parametrize("shim", [(0.0, 0.0, 0.0), (4.0, -1.2, 3.3)])
def test_shim_jacobian_matches_finite_differences_of_command_modules(truth, gait8, shim):
    """The IFT Jacobian through the both-compromise against central differences of the
    reference both-commands (hipcal.compensate.command_modules)."""
    shim = np.array(shim)
    residual, jac = shim_jacobian(truth.machine, truth.errors, gait8, shim)
    assert np.allclose(residual, _both_residual(truth.machine, truth.errors, gait8, shim),
                       rtol=0, atol=1e-11)
    h = 1e-3
    fd = np.zeros_like(jac)
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        fd[..., i] = (_both_residual(truth.machine, truth.errors, gait8, shim + d)
                      - _both_residual(truth.machine, truth.errors, gait8, shim - d)) / (2 * h)
    assert np.abs(jac - fd).max() < 1e-5 * np.abs(jac).max()


def test_command_modules_both_is_the_solve_both_of_adjust(truth):
    """One solver: `ik --platform both` (command_modules) and adjust (solve_both) give the
    same commands, at a stationary point of the compromise (g_1 + g_2 = 0)."""
    att = trajectory("iso14242-paper").attitudes
    a, terms = solve_both(truth.machine, truth.errors, att)
    b = command_modules(truth.machine, truth.errors, att, platform="both")
    assert np.array_equal(a.modules, b.modules)
    assert np.abs(a.reached - b.reached).max() < 1e-11
    grad = terms[0].grad + terms[1].grad
    assert np.abs(grad).max() < 1e-9 * np.abs(terms[0].grad).max()


def test_both_commands_converge_where_gauss_newton_stalls():
    """Regression: a pure 0.5 mm slider error on the nominal machine. The former
    Gauss-Newton of command_modules stalled at FK's 1e-9 mm noise floor (its test was
    1e-10 mm); Newton with the exact Hessian converges, and its commands are a stationary
    point of the compromise."""
    m = default_machine()
    e = ErrorParameters.zeros(2).replace(dL_21=-0.5)
    att = trajectory("iso14242-paper").attitudes
    cmd = command_modules(m, e, att, platform="both")
    r = np.rad2deg(cmd.reached - cmd.desired)
    assert np.abs(r).max() < 1.0
    # a small common change of the commands only increases the compromise cost
    def cost(modules):
        out = 0.0
        for j in (1, 2):
            fk = forward_kinematics(m, e, modules, platform=j, guess=cmd.reached[:, j - 1])
            out += (rotation_log(att, fk.attitudes) ** 2).sum()
        return out

    base = cost(cmd.modules)
    for d in np.eye(3) * 1e-3:
        assert cost(cmd.modules + d) > base and cost(cmd.modules - d) > base


# ------------------------------------------------------------------ (b) identical platforms


def _identical_platforms(machine: Machine, seed: int) -> ErrorParameters:
    """Errors whose platform 2 is an exact copy of platform 1 (shifted down by s)."""
    v = random_errors(machine, seed).values.copy()
    for i in (1, 2, 3):
        v[leg_slice(2, i)] = v[leg_slice(1, i)]
    v[platform_offset_slice(1)] = 0.0      # platform 1's centre error is relative to 2's
    return ErrorParameters.from_array(v)


@pytest.mark.parametrize("start", [None, (0.5, -0.3, 0.2)])
def test_identical_platforms_get_zero_shims(start):
    m = default_machine()
    e = _identical_platforms(m, 5)
    a = adjust_sliders(m, e, start_mm=start)
    assert a.success
    assert np.abs(a.shim_mm).max() < 1e-9
    assert a.stats["both_with_shims"].max_all_deg < 1e-8


# ------------------------------------------------------------------ (c) the must-show


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shims_on_simulated_machines_cut_both_platform_error(seed):
    """Truth given as the model; shims applied to the true machine, which is then driven by
    `ik --platform both` commands (command_modules) of the adjusted model."""
    m = default_machine()
    true = random_errors(m, seed)
    a = adjust_sliders(m, true)
    assert a.success and not a.bounded.any() and a.limits_ok
    att = trajectory("iso14242-paper").attitudes
    before = command_modules(m, true, att, platform="both").residual_deg()
    shimmed = shimmed_errors(true, a.shim_mm)           # the true machine after the shims
    cmd = command_modules(m, shimmed, att, platform="both")  # from the adjusted model
    reached = np.stack([forward_kinematics(m, shimmed, cmd.modules, platform=j,
                                           guess=cmd.reached[:, j - 1]).attitudes
                        for j in (1, 2)], axis=1)
    after = np.rad2deg(reached - att[:, None])

    def rms(x):
        return float(np.sqrt((x ** 2).mean()))

    assert rms(after) <= 0.35 * rms(before)
    assert np.abs(after).max() <= 0.2
    # the result predicts exactly this
    assert a.stats["both_with_shims"].rms_all_deg == pytest.approx(rms(after), rel=1e-6)
    assert a.stats["both_no_shims"].rms_all_deg == pytest.approx(rms(before), rel=1e-6)


def test_bundled_example(truth):
    a = adjust_sliders(truth.machine, truth.errors)
    assert a.success
    assert a.shim_mm == pytest.approx([4.4011, -1.3707, 3.6077], abs=1e-3)
    assert a.stats["both_no_shims"].max_all_deg == pytest.approx(2.709, abs=1e-3)
    assert a.stats["platform_1_only"].max_deg[1, 2] == pytest.approx(6.556, abs=1e-3)
    assert a.stats["both_with_shims"].max_all_deg < 0.07
    s = a.sensitivity
    assert s.shim_error_mm == 0.05
    assert a.stats["both_with_shims"].max_all_deg < s.max_all_deg < 0.3
    assert a.jac.shape == (100, 2, 3, 3)
    assert set(a.commands) == set(CASES) and a.limits_ok


def test_weights_shift_the_compromise(truth):
    att = trajectory("iso14242-paper", rate_hz=20).attitudes
    even = adjust_sliders(truth.machine, truth.errors, att)
    gamma = adjust_sliders(truth.machine, truth.errors, att, weights=(0.01, 0.01, 1.0))
    assert (gamma.stats["both_with_shims"].rms_deg[:, 2].sum()
            < even.stats["both_with_shims"].rms_deg[:, 2].sum())
    assert not np.allclose(gamma.shim_mm, even.shim_mm, atol=1e-4)


# ------------------------------------------------------------------ (d) bounds


def test_stroke_bounds_the_shim_and_says_so():
    m = default_machine()
    e = ErrorParameters.zeros(2).replace(dL_21=-1.0)     # wants u_1 = +1 mm exactly
    free = adjust_sliders(m, e)
    assert free.shim_mm == pytest.approx([1.0, 0.0, 0.0], abs=1e-8)
    top = float(free.commands["both_no_shims"].modules[:, 0].max()) + 0.4
    tight = m.with_changes(limits=replace(m.limits, stroke_mm=(450.0, top)))
    a = adjust_sliders(tight, e)
    assert list(a.bounded) == [True, False, False]
    assert a.bound_reasons[0] == "stroke"
    assert "module 1" in a.message and "stroke" in a.message
    assert 0.4 <= a.shim_mm[0] < 1.0
    # the platform-2 slider ends exactly at its stroke, not beyond
    p2 = a.commands["both_with_shims"].modules[:, 0] + a.shim_mm[0]
    assert p2.max() == pytest.approx(top, abs=1e-6) and p2.max() <= top + 1e-6
    assert a.slider2_ok
    assert a.slider2_mm[0, 1] == pytest.approx(top - m.slider_spacing, abs=1e-6)


def test_max_shim_bounds_the_shim():
    m = default_machine()
    e = ErrorParameters.zeros(2).replace(dL_21=-1.0)
    a = adjust_sliders(m, e, max_shim_mm=0.3)
    assert a.shim_mm[0] == pytest.approx(0.3)
    assert list(a.bounded) == [True, False, False] and a.bound_reasons[0] == "max_shim_mm"
    assert "max_shim_mm" in a.message


# ------------------------------------------------------------------ (e) refusals


def test_one_platform_machine_is_refused():
    m = default_machine().with_changes(h=(899.0,))
    with pytest.raises(InputError, match="two-platform machine"):
        adjust_sliders(m, None)


def test_fixed_sliders_are_refused():
    m = default_machine().with_changes(adjustable_sliders=False)
    with pytest.raises(InputError, match="adjustable_sliders = false"):
        adjust_sliders(m, None)


@pytest.mark.parametrize("kw, match", [
    ({"weights": (1, 1)}, "weights"), ({"weights": (0, 0, 0)}, "weights"),
    ({"weights": (1, -1, 1)}, "weights"), ({"max_shim_mm": 0.0}, "max_shim_mm"),
    ({"max_nfev": 0}, "max_nfev")])
def test_bad_options_are_refused(kw, match):
    with pytest.raises(InputError, match=match):
        adjust_sliders(default_machine(), None, **kw)


def test_adjustable_sliders_in_the_machine_file():
    m = default_machine()
    assert m.adjustable_sliders is True
    assert "adjustable_sliders" not in m.to_dict()["geometry"]   # files unchanged by default
    fixed = machine_from_dict({"geometry": {"adjustable_sliders": False}})
    assert fixed.adjustable_sliders is False
    import tomllib

    assert machine_from_dict(tomllib.loads(machine_to_toml(fixed))).adjustable_sliders is False
    with pytest.raises(InputError, match="adjustable_sliders.*true or false"):
        machine_from_dict({"geometry": {"adjustable_sliders": 0}})


# ------------------------------------------------------------------ (f) files


def _strict(text: str) -> dict:
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_write_adjustment(truth, tmp_path):
    att = trajectory("iso14242-paper", rate_hz=25)
    a = adjust_sliders(truth.machine, truth.errors, att, period_s=1.0)
    out = tmp_path / "adj"
    files = write_adjustment(out, truth, a, source="truth.json")
    assert [f.name for f in files] == list(FILES) and all(f.is_file() for f in files)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adj"]     # no temp folders left
    d = _strict((out / "adjust.json").read_text())
    assert d["format"] == "hipcal-adjust" and d["version"] == 1
    assert list(d["shim_mm"]) == ["1", "2", "3"]
    assert [d["shim_mm"][k] for k in "123"] == list(a.shim_mm)
    assert set(d["predicted"]) == set(CASES)
    both = d["predicted"]["both_with_shims"]
    assert both["2"]["gamma"]["max_deg"] == pytest.approx(
        a.stats["both_with_shims"].max_deg[1, 2], abs=1e-6)
    assert d["trajectory"]["samples"] == 25 and d["trajectory"]["source"] == "iso14242-paper"
    assert d["sensitivity"]["shim_error_mm"] == 0.05 and d["limits"]["ok"] is True
    m2 = read_model(out / "model.json")
    assert m2.machine == truth.machine
    for i, name in enumerate(SHIM_NAMES):
        assert m2.errors[name] == pytest.approx(truth.errors[name] + a.shim_mm[i], abs=1e-12)
    others = [n for n in truth.errors.names if n not in SHIM_NAMES]
    assert all(m2.errors[n] == pytest.approx(truth.errors[n], abs=1e-12) for n in others)
    assert m2.calibration["slider_adjustment"]["shim_mm"]["1"] == a.shim_mm[0]
    page = (out / "adjust.html").read_text()
    assert "data:image/png;base64," in page and "http" not in page.replace(
        "https://", "").split("<body>")[1]
    md = (out / "adjust.md").read_text()
    assert "adjust_errors.png" in md and "Sensitivity" in md
    # writing again replaces the folder as a whole
    write_adjustment(out, truth, a)
    assert _strict((out / "adjust.json").read_text())["model"]["source"] is None


def test_write_adjustment_needs_an_existing_parent(truth, tmp_path):
    a = adjust_sliders(truth.machine, truth.errors, gait_attitudes(np.arange(10) / 10))
    with pytest.raises(InputError, match="does not exist"):
        write_adjustment(tmp_path / "no" / "adj", truth, a)
    # untimed poses: written too, the figure's x axis is the pose number
    write_adjustment(tmp_path / "poses", truth, a)
    assert _strict((tmp_path / "poses" / "adjust.json").read_text())["trajectory"][
        "timed"] is False


def test_unreached_samples_are_counted_not_nan():
    """Large errors: with --platform 1 commands platform 2 cannot assemble near
    gamma = -18 deg; the statistics leave those samples out and count them."""
    m = default_machine()
    a = adjust_sliders(m, random_errors(m, 6), trajectory("iso14242-paper", rate_hz=20))
    p1 = a.stats["platform_1_only"]
    assert p1.unreached[0] == 0 and p1.unreached[1] > 0
    assert np.isfinite(p1.max_deg).all() and np.isfinite(p1.max_all_deg)
    assert not a.stats["both_with_shims"].unreached.any()
