"""The legs the kinematics hand to the limit check (issue 13): each leg's row of dL/dtheta
and its lever direction at the solution, from the IK and FK kernels, against the leg
geometry evaluated anew at the same joints, and the check with and without them."""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.compensate import command_modules
from hipcal.geometry import leg_geometry
from hipcal.kinematics import OK, forward_kinematics, inverse_kinematics
from hipcal.limits import check_poses, joint_usage
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.simulate import random_errors

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not __import__("hipcal.jit", fromlist=["available"]).available(), reason="no numba"))]
FIELDS = ("s_angle", "u_deflection", "theta1", "theta2", "reach_margin", "inv_condition")


@pytest.fixture(scope="module")
def model():
    m = default_machine()
    return m, random_errors(m, seed=4)


def _poses() -> np.ndarray:
    att = random_attitudes(500, seed=21) * 1.2
    att[7] = np.deg2rad([0.0, 0.0, 80.0])             # unreachable
    return att


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", (1, 2))
def test_ik_legs_are_the_leg_geometry_at_its_joints(model, backend, platform):
    m, e = model
    att = _poses()
    ik = inverse_kinematics(m, e, att, platform=platform, backend=backend, jacobian=True)
    plain = inverse_kinematics(m, e, att, platform=platform, backend=backend)
    assert plain.legs is None and plain.dl_dtheta is None
    # asking for the legs changes nothing else
    for f in ("modules", "sliders", "q", "leg_status", "status"):
        np.testing.assert_array_equal(getattr(ik, f), getattr(plain, f), err_msg=f)
    ok = ik.status == OK
    assert not ok[7] and ok.mean() > 0.9
    assert np.isnan(ik.legs[~ok]).all() and np.isfinite(ik.legs[ok]).all()
    geo = leg_geometry(m, e, att[ok], ik.q[ok], platform=platform)
    # mm/rad, entries up to ~200: a few ulp of the chain evaluated another way
    np.testing.assert_allclose(ik.dl_dtheta[ok], geo.dl_dtheta, rtol=0, atol=1e-11)
    np.testing.assert_allclose(ik.levers[ok], geo.levers, rtol=0, atol=1e-14)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_legs_are_the_leg_geometry_at_its_joints(model, backend):
    m, e = model
    att = _poses()
    ik = inverse_kinematics(m, e, att, platform=1, backend="numpy")
    ok = ik.status == OK
    modules = ik.modules[ok]
    modules[3] = (-400.0, -400.0, -400.0)             # no attitude gives these
    fk = forward_kinematics(m, e, modules, platform=2, guess=att[ok], backend=backend)
    good = fk.status == OK
    assert not good[3] and good.mean() > 0.9
    assert np.isnan(fk.legs[~good]).all() and np.isfinite(fk.legs[good]).all()
    geo = leg_geometry(m, e, fk.attitudes[good], fk.q[good], platform=2)
    np.testing.assert_allclose(fk.dl_dtheta[good], geo.dl_dtheta, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fk.levers[good], geo.levers, rtol=0, atol=1e-14)
    # from home (no guess): the retries and the nested scheme give them too
    far = forward_kinematics(m, e, modules[:40], platform=2, backend=backend)
    g = far.status == OK
    geo = leg_geometry(m, e, far.attitudes[g], far.q[g], platform=2)
    np.testing.assert_allclose(far.dl_dtheta[g], geo.dl_dtheta, rtol=0, atol=1e-11)


@pytest.mark.parametrize("backend", BACKENDS)
def test_check_with_the_commands_legs_is_the_check_without_them(model, backend, monkeypatch):
    """check_poses given the commands' legs skips the leg chain and reports the same
    margins and joint usage as when it evaluates the chain itself."""
    import hipcal.limits as limits

    monkeypatch.setattr(limits, "_geometry_backend", lambda n: backend)
    m, e = model
    att = random_attitudes(600, seed=22) * 1.3
    cmd = command_modules(m, e, att, platform=1)
    assert cmd.legs is not None and cmd.legs.shape == (600, 2, 3, 6)
    legs = cmd.legs.copy()
    legs[11, 1] = np.nan                               # a pose without them: chain here
    fast = check_poses(m, e, att, modules=cmd.modules, reached=cmd.reached, joints=cmd.q,
                       legs=legs)
    slow = check_poses(m, e, att, modules=cmd.modules, reached=cmd.reached, joints=cmd.q)
    for j in (1, 2):
        for f in FIELDS:
            np.testing.assert_allclose(getattr(fast.usage[j], f), getattr(slow.usage[j], f),
                                       rtol=1e-12, atol=1e-13, err_msg=f"{f} platform {j}")
    for a, b in zip(fast.margins, slow.margins, strict=True):
        assert (a.name, a.exceeded, a.sample, a.where) == (b.name, b.exceeded, b.sample, b.where)
        for v in ("minimum", "maximum", "margin"):
            x, y = getattr(a, v), getattr(b, v)
            assert (x is None) == (y is None), (a.name, v)
            if x is not None:
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=a.name)
    # joint_usage with the IK's own legs, against the chain at the same joints
    one = joint_usage(m, e, att, platform=1)
    again = joint_usage(m, e, att, platform=1, q=cmd.q[:, 0], modules=cmd.modules)
    for f in FIELDS:
        np.testing.assert_allclose(getattr(one, f), getattr(again, f), rtol=1e-12,
                                   atol=1e-13, err_msg=f)


# ----------------------------------------------------------------------------------------
# FK's start: home's second-order slider model


def test_home_quadratic_model_is_second_order_accurate(model):
    """L(theta) = L_home + J theta + P(theta) Q + O(theta^3): halving theta divides the
    model's error by ~8 (the first-order model's by ~4), against the IK itself."""
    from hipcal.chain import leg_constants
    from hipcal.kinematics import _home, _home_quadratic

    m, e = model
    home = _home(leg_constants(m, e, 1), "numpy")
    quadratic = _home_quadratic(home, "numpy")
    direction = np.array([0.6, -0.5, 0.62])
    errs = {}
    for scale in (0.04, 0.02):
        th = scale * direction
        L = inverse_kinematics(m, e, th[None], platform=1).sliders[0]
        a, b, g = th
        p = np.array([a * a, b * b, g * g, a * b, a * g, b * g])
        first = home.sliders + home.jac @ th
        errs[scale] = (np.abs(L - first).max(), np.abs(L - first - p @ quadratic).max())
    (f1, s1), (f2, s2) = errs[0.04], errs[0.02]
    assert 3.5 < f1 / f2 < 4.5 and 7.0 < s1 / s2 < 9.0, errs
    assert s1 < f1 / 10


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_from_the_second_order_start_needs_fewer_iterations(model, backend):
    """The default start (the root of home's second-order model) is nearer the answer
    than Newton's first step from home and saves attitude iterations; the answer is the
    same (to FK's tolerance) as from the first step."""
    from hipcal.chain import leg_constants
    from hipcal.kinematics import _home, _predicted_start

    m, e = model
    att = random_attitudes(2000, seed=23)
    modules = inverse_kinematics(m, e, att, platform=1).modules
    sliders = modules - m.slider_offset(1)
    home = _home(leg_constants(m, e, 1), backend)
    start = _predicted_start(home, sliders, backend)
    np.testing.assert_allclose(start, _predicted_start(home, sliders, "numpy"), rtol=0,
                               atol=1e-12)                  # the twins
    first = np.linalg.solve(home.jac, (sliders - home.sliders).T).T
    assert np.median(np.abs(start - att).max(axis=1)) < \
        0.1 * np.median(np.abs(first - att).max(axis=1))
    by_default = forward_kinematics(m, e, modules, platform=1, backend=backend)
    from_first = forward_kinematics(m, e, modules, platform=1, guess=first, backend=backend)
    assert by_default.success and from_first.success
    assert by_default.iterations.mean() < from_first.iterations.mean() - 0.5
    np.testing.assert_allclose(by_default.attitudes, from_first.attitudes, rtol=0, atol=1e-10)
    np.testing.assert_allclose(by_default.attitudes, att, rtol=0, atol=1e-10)


@pytest.mark.parametrize("backend", BACKENDS)
def test_predicted_start_is_the_model_root_or_home(monkeypatch, backend):
    """On a model with a known root, the start is that root; where the model has no
    root near the first step (Newton does not settle), or the root is beyond 0.5 rad,
    the start is home (the numpy steps and the compiled kernel alike)."""
    from hipcal import kinematics

    # L = theta + (alpha^2, 0, 0): alpha + alpha^2 = d has the root (-1 + sqrt(1 + 4 d)) / 2
    # for d > -1/4 and none below; beta and gamma are linear
    quadratic = np.zeros((6, 3))
    quadratic[0, 0] = 1.0
    monkeypatch.setattr(kinematics, "_home_quadratic", lambda home, backend: quadratic)
    home = kinematics._Home(1.0, np.zeros(3), np.eye(3), np.zeros((3, 1)))
    d = np.array([[0.1, 0.2, -0.1], [-0.2, 0.0, 0.3], [-1.0, 0.1, 0.1], [0.1, 0.6, 0.0]])
    start = kinematics._predicted_start(home, d, backend)
    np.testing.assert_allclose(start[:2, 0], (-1 + np.sqrt(1 + 4 * d[:2, 0])) / 2,
                               rtol=0, atol=1e-6)
    np.testing.assert_allclose(start[:2, 1:], d[:2, 1:], rtol=0, atol=1e-15)
    assert (start[2:] == 0).all()                 # no root / beyond 0.5 rad: home


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_on_the_edge_of_the_45deg_workspace(backend):
    """CI, seed 3473622: the 45 deg machine at gamma ~40 deg. Fixed-point steps on home's
    model had oscillated between gamma ~ -9 and ~ +66 deg, and Newton from there
    converged to (110, -40, -116) deg, another solution of the same sliders, answered as
    OK. FK answers the attitude IK was given."""
    from hipcal.chain import leg_constants
    from hipcal.kinematics import _home, _predicted_start

    m = default_machine().with_changes(s_joint_limit=np.radians(45.0))
    e = random_errors(m, seed=3473622, scale=1.0)
    att = np.radians([[20.25645979, 2.34063553, 39.87505708], [3.0, -2.0, 5.0]])
    modules = inverse_kinematics(m, e, att, platform=1).modules
    home = _home(leg_constants(m, e, 1), backend)
    start = _predicted_start(home, modules - m.slider_offset(1), backend)
    assert (start[0] == 0).all()                           # beyond 0.5 rad: home
    assert np.abs(start[1] - att[1]).max() < 1e-3          # near home: near the answer
    fk = forward_kinematics(m, e, modules, platform=1, backend=backend)
    assert fk.success
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_answers_alpha_and_gamma_in_minus_pi_to_pi(model, backend):
    """A start a turn away (alpha or gamma + 2 pi: the same rotation) converges to the same
    rotation; FK answers its angles in [-pi, pi], equal to the attitude IK was given."""
    m, e = model
    att = random_attitudes(200, seed=24)
    modules = inverse_kinematics(m, e, att, platform=2).modules
    for turn in ([2 * np.pi, 0.0, 0.0], [0.0, 0.0, -2 * np.pi], [4 * np.pi, 0.0, 2 * np.pi]):
        fk = forward_kinematics(m, e, modules, platform=2, guess=att + turn, backend=backend)
        assert fk.success
        assert (np.abs(fk.attitudes[:, [0, 2]]) <= np.pi).all()
        np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------------------
# the other platform's FK start (platform 2 at the commands of platform 1, and back)


TWINS = ("numpy", "numba")


@pytest.mark.parametrize("source,platform", [(1, 2), (2, 1)])
def test_other_platform_guess_is_one_newton_step_from_the_answer(model, source, platform):
    """The start is ~100x nearer the other platform's attitude than the source's own
    attitude, the twins agree, FK from it answers the same attitude with fewer
    iterations; a failed pose's (NaN) legs leave its attitude as the start."""
    pytest.importorskip("numba")
    from hipcal.kinematics import other_platform_guess

    m, e = model
    att = random_attitudes(3000, seed=31)
    ik = inverse_kinematics(m, e, att, platform=source, jacobian=True)
    assert ik.success
    ref = forward_kinematics(m, e, ik.modules, platform=platform, guess=att)
    assert ref.success
    starts = {b: other_platform_guess(m, e, att, ik.legs, source=source, platform=platform,
                                      backend=b) for b in TWINS}
    np.testing.assert_allclose(starts["numba"], starts["numpy"], rtol=0, atol=1e-12)
    near = np.median(np.abs(starts["numpy"] - ref.attitudes).max(axis=1))
    far = np.median(np.abs(att - ref.attitudes).max(axis=1))
    assert far > 3e-3 and near < far / 30, (near, far)          # errors: not vacuous
    fk = forward_kinematics(m, e, ik.modules, platform=platform, guess=starts["numba"])
    assert fk.success
    np.testing.assert_allclose(fk.attitudes, ref.attitudes, rtol=0, atol=1e-10)
    assert fk.iterations.mean() < ref.iterations.mean() - 0.5
    legs = ik.legs.copy()
    legs[5] = np.nan
    for b in TWINS:
        s = other_platform_guess(m, e, att, legs, source=source, platform=platform, backend=b)
        np.testing.assert_array_equal(s[5], att[5])
