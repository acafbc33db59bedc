"""Kinematics with errors (SPEC §2, §3, §5): oracle, round trips, loop closure, backends,
exact derivatives against finite differences, failure reporting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.backend import compiled_kernels
from hipcal.chain import (
    joint_blocks,
    leg_constants,
    leg_frames,
    loop_residual,
    solve_newton_step,
)
from hipcal.errors import InputError
from hipcal.kinematics import (
    OK,
    UNREACHABLE,
    fk_jacobian,
    forward_kinematics,
    ik_jacobians,
    inverse_kinematics,
)
from hipcal.machine import default_machine
from hipcal.motion import GAIT_LAWS, gait_attitudes, random_attitudes, sample_times
from hipcal.names import LEG_PARAMETERS, parameter_names
from hipcal.params import ErrorParameters

BACKENDS = ("numba", "numpy")
PLATFORMS = (1, 2)


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def random_errors(seed: int, length_mm: float = 0.5, angle_deg: float = 0.2,
                  n_platforms: int = 2) -> ErrorParameters:
    """All parameters N(0, 0.5 mm) / N(0, 0.2 deg), seeded."""
    z = ErrorParameters.zeros(n_platforms)
    std = np.where(z.is_angle, math.radians(angle_deg), length_mm)
    return z.with_values(np.random.default_rng(seed).normal(0.0, std))


# ----------------------------------------------------------------------------------------
# Independent oracle: the ideal vector model of SPEC §2, written from the formulas.


def rot(att: np.ndarray) -> np.ndarray:
    """R = Rz(gamma) Ry(beta) Rx(alpha), shape (N, 3, 3)."""
    att = np.atleast_2d(att)
    out = np.empty((att.shape[0], 3, 3))
    for n, (a, b, g) in enumerate(att):
        rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
        ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
        rz = np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])
        out[n] = rz @ ry @ rx
    return out


def rot9(att: np.ndarray) -> tuple:
    """Row-major 9-tuple of (N,) arrays, the chain kernels' rotation layout."""
    r = rot(att)
    return tuple(r[:, k // 3, k % 3] for k in range(9))


def oracle_sliders(machine, att: np.ndarray, platform: int) -> np.ndarray:
    """This platform's slider positions L_ji (N, 3) from the ideal vector model."""
    R = rot(att)
    o = np.array([0.0, 0.0, machine.h[platform - 1]])
    out = np.empty((R.shape[0], 3))
    for i in range(3):
        bx = machine.rb * math.cos(machine.beta_o[i])
        by = machine.rb * math.sin(machine.beta_o[i])
        local = np.array([machine.ra * math.cos(machine.alpha_o[i]),
                          machine.ra * math.sin(machine.alpha_o[i]), 0.0])
        a = o + R @ local
        dx, dy = a[:, 0] - bx, a[:, 1] - by
        out[:, i] = a[:, 2] - np.sqrt(machine.l ** 2 - dx ** 2 - dy ** 2)
    return out


def workspace_and_gait() -> np.ndarray:
    t = sample_times(100.0)
    assert t.size == 100
    return np.concatenate([random_attitudes(500, seed=11)]
                          + [gait_attitudes(t, law) for law in GAIT_LAWS])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_ik_zero_error_matches_ideal_model(machine, backend, platform):
    att = workspace_and_gait()
    want = oracle_sliders(machine, att, platform)
    assert np.isfinite(want).all()
    for err in (None, ErrorParameters.zeros()):
        r = inverse_kinematics(machine, err, att, platform=platform, backend=backend)
        assert (r.status == OK).all()
        np.testing.assert_allclose(r.sliders, want, rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.modules, want + machine.slider_offset(platform),
                                   rtol=0, atol=1e-9)
        np.testing.assert_array_equal(r.q[..., 0], r.sliders)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_fk_zero_error_inverts_ideal_model(machine, backend, platform):
    att = workspace_and_gait()
    modules = oracle_sliders(machine, att, platform) + machine.slider_offset(platform)
    r = forward_kinematics(machine, None, modules, platform=platform, backend=backend)
    assert (r.status == OK).all()
    np.testing.assert_allclose(r.attitudes, att, rtol=0, atol=1e-10)


def test_slider_offset_is_the_spacing(machine):
    att = random_attitudes(20, seed=5)
    r1 = inverse_kinematics(machine, None, att, platform=1)
    r2 = inverse_kinematics(machine, None, att, platform=2)
    np.testing.assert_array_equal(r1.modules, r1.sliders)
    np.testing.assert_allclose(r2.modules - r2.sliders, 409.0, rtol=0, atol=1e-12)
    # Platform 2 sits h1 - h2 = 409 mm = s lower: same module displacements (ideal model).
    np.testing.assert_allclose(r2.modules, r1.modules, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------------------
# With errors: round trip, loop closure, SPEC §3 consequences


def _closure(machine, errors, platform, att, q):
    """Position and orientation loop residual norms (N, 3) at joint values q (N, 3, 6)."""
    K3 = leg_constants(machine, errors, platform)
    rp = rot9(att)
    ep = np.empty(q.shape[:2])
    eo = np.empty(q.shape[:2])
    for i in range(3):
        _, _, p_end, r_end = leg_frames(K3[i], *q[:, i, :].T)
        dp, do = loop_residual(K3[i], p_end, r_end, rp)
        ep[:, i] = np.sqrt(sum(np.asarray(c) ** 2 for c in dp))
        eo[:, i] = np.sqrt(sum(np.asarray(c) ** 2 for c in do))
    return ep, eo


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_fk_of_ik_with_errors(machine, backend, platform):
    errors = random_errors(21)
    att = random_attitudes(300, seed=22)
    ik = inverse_kinematics(machine, errors, att, platform=platform, backend=backend)
    assert (ik.status == OK).all()
    # Errors of this size move the sliders by up to a few mm: the test is not vacuous.
    nominal = inverse_kinematics(machine, None, att, platform=platform, backend=backend)
    assert np.abs(ik.modules - nominal.modules).max() > 0.5
    ep, eo = _closure(machine, errors, platform, att, ik.q)
    assert ep.max() < 1e-9 and eo.max() < 1e-12
    fk = forward_kinematics(machine, errors, ik.modules, platform=platform, backend=backend)
    assert (fk.status == OK).all()
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-10)
    ep, eo = _closure(machine, errors, platform, fk.attitudes, fk.q)
    assert ep.max() < 1e-9 and eo.max() < 1e-12
    np.testing.assert_allclose(fk.q[..., 0], ik.sliders, rtol=0, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ik_and_fk_write_their_joints_into_out(machine, backend):
    """With ``out`` the result's q and legs are the caller's arrays (one platform's part
    of a platform-by-platform array), holding what the solve without ``out`` gives; a
    failed pose's rows NaN there too. Wrong arrays are refused."""
    errors = random_errors(23)
    att = random_attitudes(40, seed=24)
    att[7] = [0.0, 0.0, 1.6]                                  # unreachable
    store = np.full((2, 40, 3, 6), 7.0)                       # platform by platform
    q, legs = np.moveaxis(store, 0, 1), np.moveaxis(store.copy(), 0, 1)
    ik = inverse_kinematics(machine, errors, att, platform=1, backend=backend, jacobian=True,
                            out=(q[:, 0], legs[:, 0]))
    ref = inverse_kinematics(machine, errors, att, platform=1, backend=backend, jacobian=True)
    assert np.shares_memory(ik.q, store) and np.shares_memory(ik.legs, legs)
    np.testing.assert_array_equal(q[:, 0], ref.q)
    np.testing.assert_array_equal(legs[:, 0], ref.legs)
    assert np.isnan(ref.legs[7]).all()
    modules = ik.modules[ik.status == OK]
    n = modules.shape[0]
    fq, fl = np.full((n, 3, 6), 7.0), np.full((n, 3, 6), 7.0)
    fk = forward_kinematics(machine, errors, modules, platform=2, backend=backend,
                            out=(fq, fl))
    fref = forward_kinematics(machine, errors, modules, platform=2, backend=backend)
    assert fk.q is fq and fk.legs is fl
    np.testing.assert_array_equal(fq, fref.q)
    np.testing.assert_array_equal(fl, fref.legs)
    np.testing.assert_array_equal(fk.attitudes, fref.attitudes)
    with pytest.raises(ValueError, match="out"):
        forward_kinematics(machine, errors, modules, platform=2, backend=backend,
                           out=(fq[:-1], fl[:-1]))
    with pytest.raises(ValueError, match="out"):
        forward_kinematics(machine, errors, modules, platform=2, backend=backend,
                           out=(fq.transpose(0, 2, 1).copy().transpose(0, 2, 1), fl))
    with pytest.raises(ValueError, match="jacobian"):
        inverse_kinematics(machine, errors, att, out=(q[:, 0], legs[:, 0]))


def _centre(machine, errors, platform):
    """o_j with the platform-centre errors of SPEC §3 (Eq. 14)."""
    c = np.array([0.0, 0.0, machine.h[platform - 1]])
    for jj in ([1, 2] if platform == 1 else [2]):
        c += [errors[f"dX_o{jj}"], errors[f"dY_o{jj}"], errors[f"dZ_o{jj}"]]
    return c


def _joint_centres(machine, errors, platform, att, q):
    """U centre b and S centre a of every leg (N, 3, 3) from the SPEC §3 formulas."""
    R = rot(att)
    o = _centre(machine, errors, platform)
    b = np.empty(q.shape[:2] + (3,))
    a = np.empty_like(b)
    for i in range(3):
        e = errors.leg(platform, i + 1)
        beta = machine.beta_o[i] + errors[f"dd_{i + 1}"]
        alpha = machine.alpha_o[i] + e["db"]
        b[:, i, 0] = machine.rb * math.cos(beta) + e["drb_x"]
        b[:, i, 1] = machine.rb * math.sin(beta) + e["drb_y"]
        b[:, i, 2] = q[:, i, 0] + e["dL"] + e["drb_z"]
        local = np.array([machine.ra * math.cos(alpha) + e["dra_x"],
                          machine.ra * math.sin(alpha) + e["dra_y"], e["dra_z"]])
        a[:, i] = o + R @ local
    return b, a


@pytest.mark.parametrize("platform", PLATFORMS)
def test_frame_origins_are_the_joint_centres(machine, platform):
    # SPEC §3: frame 0 origin = U centre b, frame 6 origin = S centre a. Both follow from
    # T_Om T_mh T_h0 and T_6o alone, so they hold with every error, D-H offsets included.
    att = random_attitudes(50, seed=31)
    for errors in (random_errors(32), random_errors(33).with_values(
            _zero_dh(random_errors(33)))):
        ik = inverse_kinematics(machine, errors, att, platform=platform)
        assert (ik.status == OK).all()
        b, a = _joint_centres(machine, errors, platform, att, ik.q)
        K3 = leg_constants(machine, errors, platform)
        for i in range(3):
            origins, _, _, _ = leg_frames(K3[i], *ik.q[:, i, :].T)
            np.testing.assert_allclose(_vec(origins[0], len(att)), b[:, i], rtol=0, atol=1e-12)
            np.testing.assert_allclose(_vec(origins[6], len(att)), a[:, i], rtol=0, atol=1e-9)


def _vec(v: tuple, n: int) -> np.ndarray:
    """A kernel 3-tuple (scalars or (n,) arrays) as an (n, 3) array."""
    return np.stack([np.broadcast_to(np.asarray(c, dtype=float), (n,)) for c in v], -1)


def _zero_dh(errors: ErrorParameters) -> np.ndarray:
    """Values with every D-H offset da1..da5 and twist error dal1..dal5 set to zero."""
    v = errors.values.copy()
    for k, n in enumerate(errors.names):
        if n.rsplit("_", 1)[0] in {f"da{m}" for m in range(1, 6)} | {
                f"dal{m}" for m in range(1, 6)}:
            v[k] = 0.0
    return v


@pytest.mark.parametrize("platform", PLATFORMS)
def test_lever_length_without_dh_errors(machine, platform):
    att = random_attitudes(100, seed=41)
    full = random_errors(42)
    errors = full.with_values(_zero_dh(full))
    assert np.count_nonzero(errors.values) == 123 - 6 * 10
    ik = inverse_kinematics(machine, errors, att, platform=platform)
    assert (ik.status == OK).all()
    b, a = _joint_centres(machine, errors, platform, att, ik.q)
    dl = np.array([errors[f"dl_{platform}{i}"] for i in (1, 2, 3)])
    np.testing.assert_allclose(np.linalg.norm(a - b, axis=-1),
                               np.broadcast_to(machine.l + dl, b.shape[:2]), rtol=0, atol=1e-9)
    # With the D-H offsets the lever is no longer the straight U-S segment.
    ik = inverse_kinematics(machine, full, att, platform=platform)
    b, a = _joint_centres(machine, full, platform, att, ik.q)
    dl = np.array([full[f"dl_{platform}{i}"] for i in (1, 2, 3)])
    assert np.abs(np.linalg.norm(a - b, axis=-1) - (machine.l + dl)).max() > 1e-4


@pytest.mark.parametrize("platform", PLATFORMS)
def test_backends_agree(machine, platform):
    errors = random_errors(51)
    att = random_attitudes(200, seed=52)
    a = inverse_kinematics(machine, errors, att, platform=platform, backend="numba")
    b = inverse_kinematics(machine, errors, att, platform=platform, backend="numpy")
    np.testing.assert_array_equal(a.leg_status, b.leg_status)
    assert (a.status == OK).all()
    np.testing.assert_allclose(a.modules, b.modules, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.q[..., 0], b.q[..., 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.q[..., 1:], b.q[..., 1:], rtol=0, atol=1e-10)
    fa = forward_kinematics(machine, errors, a.modules, platform=platform, backend="numba")
    fb = forward_kinematics(machine, errors, a.modules, platform=platform, backend="numpy")
    np.testing.assert_array_equal(fa.status, fb.status)
    assert (fa.status == OK).all()
    np.testing.assert_allclose(fa.attitudes, fb.attitudes, rtol=0, atol=1e-10)


def test_platform_two_centre_error_carries_into_platform_one(machine):
    # Eq. 14: platform 2's centre error is carried into platform 1 (ball spline shaft).
    att = random_attitudes(5, seed=61)
    z = ErrorParameters.zeros()
    e = z.replace(dX_o2=0.3, dY_o2=-0.2, dZ_o2=0.4)
    both = z.replace(dX_o1=0.3, dY_o1=-0.2, dZ_o1=0.4)
    for platform in PLATFORMS:
        r = inverse_kinematics(machine, e, att, platform=platform)
        nominal = inverse_kinematics(machine, None, att, platform=platform)
        assert np.abs(r.modules - nominal.modules).min() > 1e-3
    np.testing.assert_allclose(inverse_kinematics(machine, e, att, platform=1).modules,
                               inverse_kinematics(machine, both, att, platform=1).modules,
                               rtol=0, atol=1e-9)
    np.testing.assert_array_equal(inverse_kinematics(machine, both, att, platform=2).modules,
                                  inverse_kinematics(machine, None, att, platform=2).modules)


# ----------------------------------------------------------------------------------------
# Exact derivatives against finite differences (SPEC §5)
#
# Step choice. The IK stops once the loop residual is < 1e-9 mm, so one IK output may be
# off by up to ~1e-9 mm (measured: on some legs >10 % of solves stop with a residual of
# 1e-10..1e-9 mm). Divided by a 1e-4 mm step that is 1e-5, far above the tolerance on the
# weak columns (da2-da4 and dal1-dal5 have |dL/deps| ~ 1e-4..1e-2). So the test first
# polishes every IK (and FK) solution to rounding level with two more Newton steps of
# hipcal's own chain kernels (the fixed point, loop residual = 0, does not depend on the
# Jacobian used for the steps); the remaining noise is ~3e-13 mm in L (~600 mm).
# With the five-point stencil f' = [8(f(h) - f(-h)) - (f(2h) - f(-2h))] / 12h, truncation
# is h^4 f^(5) / 30 and noise ~1.5 * 3e-13 / h:
#   lengths, h = 1e-2 mm: f^(5) <~ 1e-6 mm^-4 (lever 328 mm)  -> truncation < 1e-14,
#                         noise ~5e-11 mm/mm;
#   angles,  h = 1e-3 rad: f^(5) <~ 1e3 mm (radii 144-265 mm) -> truncation < 1e-10,
#                         noise ~5e-10 mm/rad.
# Both are well below the check |analytic - fd| <= 1e-6 max(|fd|, column scale) + floor,
# floor 1e-9 (mm/mm, mm/rad) for IK. FK attitudes carry the same noise divided by
# |dL/dtheta| ~ 100-600 mm/rad, so the FK floor is 1e-11 (rad/mm, rad/rad).

H_LENGTH = 1e-2
H_ANGLE = 1e-3
RTOL_FD = 1e-6
FLOOR_IK = 1e-9
FLOOR_FK = 1e-11
N_FD_POSES = 4


def _stencil(f, x0: np.ndarray, k: int, h: float) -> np.ndarray:
    """Five-point central difference of f along x0[..., k]."""
    def at(s):
        x = x0.copy()
        x[..., k] += s * h
        return f(x)

    return (8.0 * (at(1) - at(-1)) - (at(2) - at(-2))) / (12.0 * h)


def _fd(f, values: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(..., P): the five-point difference of ``f`` along every parameter of ``values``.

    The IK/FK calls inside the references are only the start of their Newton polish
    (:func:`_ik_sliders`, :func:`_fk_attitudes`): on the compiled kernels (2x cheaper for
    these 4-pose batches) the references move by ~1e-11 of their size, 1e-5 of the
    tolerance.
    """
    with compiled_kernels():
        return np.stack([_stencil(f, values.copy(), k, steps[k])
                         for k in range(len(values))], axis=-1)


def _polish(machine, errors, platform, att, q, steps: int = 2) -> np.ndarray:
    """Newton steps of the chain kernels on every leg from q (N, 3, 6); returns q."""
    K3 = leg_constants(machine, errors, platform)
    rp = rot9(att)
    q = q.copy()
    for i in range(3):
        qi = q[:, i, :].T.copy()
        for _ in range(steps):
            origins, rots, p_end, r_end = leg_frames(K3[i], *qi)
            dp, do = loop_residual(K3[i], p_end, r_end, rp)
            qi = qi + np.array(solve_newton_step(*joint_blocks(origins, rots, p_end), dp, do))
        q[:, i, :] = qi.T
    return q


def _ik_sliders(machine, errors, platform, att) -> np.ndarray:
    r = inverse_kinematics(machine, errors, att, platform=platform)
    assert (r.status == OK).all()
    q = _polish(machine, errors, platform, att, r.q)
    assert np.abs(q[..., 0] - r.sliders).max() < 1e-8
    return q[..., 0]


def _fk_attitudes(machine, errors, platform, modules, jac0) -> np.ndarray:
    """FK polished by two Newton steps on theta with polished IK (fixed Jacobian jac0)."""
    r = forward_kinematics(machine, errors, modules, platform=platform)
    assert (r.status == OK).all()
    target = modules - machine.slider_offset(platform)
    th = r.attitudes.copy()
    for _ in range(2):
        res = _ik_sliders(machine, errors, platform, th) - target
        th = th - np.linalg.solve(jac0, res[..., None])[..., 0]
    assert np.abs(th - r.attitudes).max() < 1e-10
    return th


def _structural_mask(names, platform: int, n_platforms: int = 2) -> np.ndarray:
    """(3, P) True where slider i of ``platform`` may depend on the parameter."""
    mask = np.zeros((3, len(names)), dtype=bool)
    idx = {n: k for k, n in enumerate(names)}
    carriers = [1, 2] if (platform == 1 and n_platforms == 2) else [platform]
    for i in range(3):
        for p in LEG_PARAMETERS:
            mask[i, idx[f"{p}_{platform}{i + 1}"]] = True
        mask[i, idx[f"dd_{i + 1}"]] = True
        for jj in carriers:
            for ax in "XYZ":
                mask[i, idx[f"d{ax}_o{jj}"]] = True
    return mask


def _check_columns(analytic: np.ndarray, fd: np.ndarray, floor: float, label: str) -> None:
    """analytic, fd: (N, 3, P). Scale-aware comparison column by column."""
    scale = np.abs(analytic).max(axis=(0, 1))  # per column, over poses and rows
    tol = RTOL_FD * np.maximum(np.abs(fd), scale[None, None, :]) + floor
    err = np.abs(analytic - fd)
    bad = np.argwhere(err > tol)
    assert bad.size == 0, (
        f"{label}: {len(bad)} entries off, first (pose, row, column) = {tuple(bad[0])}: "
        f"analytic {analytic[tuple(bad[0])]!r}, fd {fd[tuple(bad[0])]!r}")


@pytest.fixture(scope="module")
def fd_setup(machine):
    errors = random_errors(71)
    att = random_attitudes(N_FD_POSES, seed=72)
    return errors, att


def _steps(names) -> np.ndarray:
    z = ErrorParameters(tuple(names), np.zeros(len(names)))
    return np.where(z.is_angle, H_ANGLE, H_LENGTH)


@pytest.mark.parametrize("platform", PLATFORMS)
def test_ik_jacobians_match_finite_differences(machine, fd_setup, platform):
    errors, att = fd_setup
    ik, dl_dtheta, dl_deps = ik_jacobians(machine, errors, att, platform=platform)
    assert dl_dtheta.shape == (N_FD_POSES, 3, 3) and dl_deps.shape == (N_FD_POSES, 3, 123)
    np.testing.assert_array_equal(ik.sliders,
                                  inverse_kinematics(machine, errors, att,
                                                     platform=platform).sliders)
    # dL/dtheta
    # (the poses are independent, so one angle is stepped in all poses at once)
    with compiled_kernels():    # the references' IK starts (polished by _polish): see _fd
        fd_theta = np.stack([
            _stencil(lambda x: _ik_sliders(machine, errors, platform, x), att, a, H_ANGLE)
            for a in range(3)], axis=-1)  # (pose, slider, angle)
    _check_columns(dl_dtheta, fd_theta, FLOOR_IK, "dL/dtheta")
    assert np.abs(dl_dtheta).max() > 50.0  # mm/rad: a real, non-degenerate Jacobian
    # dL/deps, every column
    steps = _steps(errors.names)
    fd = _fd(lambda v: _ik_sliders(machine, errors.with_values(v), platform, att),
             errors.values, steps)
    _check_columns(dl_deps, fd, FLOOR_IK, f"dL/deps platform {platform}")
    mask = _structural_mask(errors.names, platform)
    for arr in (dl_deps, fd):
        assert (arr[:, ~mask] == 0.0).all()
    # The slider error is a pure offset: dL_ji moves slider (j, i) by -1 exactly.
    for i in range(3):
        np.testing.assert_allclose(dl_deps[:, i, errors.index(f"dL_{platform}{i + 1}")], -1.0,
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("platform", PLATFORMS)
def test_fk_jacobian_matches_finite_differences(machine, fd_setup, platform):
    errors, att = fd_setup
    modules = inverse_kinematics(machine, errors, att, platform=platform).modules
    fk, dth = fk_jacobian(machine, errors, modules, platform=platform)
    assert dth.shape == (N_FD_POSES, 3, 123)
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-10)
    _, jac0, _ = ik_jacobians(machine, errors, att, platform=platform)
    steps = _steps(errors.names)
    fd = _fd(lambda v: _fk_attitudes(machine, errors.with_values(v), platform, modules, jac0),
             errors.values, steps)
    _check_columns(dth, fd, FLOOR_FK, f"dtheta/deps platform {platform}")
    # Exactly zero: the other platform's legs, and for platform 2 the platform-1 centre.
    other = 2 if platform == 1 else 1
    zero = np.array([n.endswith(tuple(f"_{other}{i}" for i in (1, 2, 3)))
                     or (platform == 2 and n in ("dX_o1", "dY_o1", "dZ_o1"))
                     for n in errors.names])
    assert zero.sum() == 57 + (3 if platform == 2 else 0)
    for arr in (dth, fd):
        assert (arr[:, :, zero] == 0.0).all()
    assert (np.abs(dth[:, :, ~zero]).max(axis=(0, 1)) > 0).all()


# ----------------------------------------------------------------------------------------
# Failure reporting and input checks


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
def test_unreachable_pose_is_reported_not_returned(machine, backend, platform):
    good = random_attitudes(2, seed=81)
    # gamma = 150 deg turns every S joint to the far side of its module:
    # horizontal U-S distance ~409 mm > l = 328 mm.
    far = np.deg2rad([0.0, 0.0, 150.0])
    att = np.array([good[0], far, good[1]])
    errors = random_errors(82)
    r = inverse_kinematics(machine, errors, att, platform=platform, backend=backend)
    assert r.status.tolist() == [OK, UNREACHABLE, OK]
    assert r.leg_status[1].tolist() == [UNREACHABLE] * 3
    assert not r.success
    assert np.isnan(r.modules[1]).all() and np.isnan(r.sliders[1]).all()
    assert np.isnan(r.q[1]).all()
    alone = inverse_kinematics(machine, errors, good, platform=platform, backend=backend)
    np.testing.assert_array_equal(r.modules[[0, 2]], alone.modules)
    np.testing.assert_array_equal(r.q[[0, 2]], alone.q)
    assert [f[0] for f in r.failures()] == [1, 1, 1]
    with pytest.raises(InputError, match=r"pose 2: leg .*unreachable"):
        r.raise_on_failure()
    alone.raise_on_failure()  # no failure, no exception
    with pytest.raises(InputError, match=r"pose 2"):
        ik_jacobians(machine, errors, att, platform=platform, backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_impossible_slider_readings_fail_per_pose(machine, backend):
    good = inverse_kinematics(machine, None, random_attitudes(2, seed=91)).modules
    mods = np.array([good[0], [100.0, 100.0, 100.0], good[1]])
    r = forward_kinematics(machine, None, mods, backend=backend)
    assert r.status[0] == OK and r.status[2] == OK and r.status[1] != OK
    assert np.isnan(r.attitudes[1]).all() and np.isnan(r.q[1]).all()
    assert np.isfinite(r.attitudes[[0, 2]]).all()
    with pytest.raises(InputError, match=r"pose 2: platform 1"):
        r.raise_on_failure()
    with pytest.raises(InputError, match=r"pose 2"):
        fk_jacobian(machine, None, mods, backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_bad_inputs_raise_input_error(machine, backend):
    att = random_attitudes(3, seed=95)
    nan_att = att.copy()
    nan_att[1, 2] = np.nan
    with pytest.raises(InputError, match=r"pose 2 is not finite"):
        inverse_kinematics(machine, None, nan_att, backend=backend)
    with pytest.raises(InputError, match=r"pose 3 is not finite"):
        forward_kinematics(machine, None, [[611.0] * 3, [611.0] * 3, [np.inf, 611.0, 611.0]],
                           backend=backend)
    for shape in ((3, 2), (3, 4), (2, 3, 3), (1,)):
        with pytest.raises(InputError, match=r"shape \(N, 3\)"):
            inverse_kinematics(machine, None, np.zeros(shape), backend=backend)
        with pytest.raises(InputError, match=r"shape \(N, 3\)"):
            forward_kinematics(machine, None, np.full(shape, 611.0), backend=backend)
    with pytest.raises(InputError, match=r"beta"):
        inverse_kinematics(machine, None, [0.0, math.pi / 2, 0.0], backend=backend)
    with pytest.raises(InputError, match=r"platform"):
        inverse_kinematics(machine, None, att, platform=3, backend=backend)
    with pytest.raises(InputError, match=r"platform"):
        forward_kinematics(machine, None, [611.0] * 3, platform=0, backend=backend)
    with pytest.raises(InputError, match=r"error vector"):
        inverse_kinematics(machine, ErrorParameters.zeros(1), att, backend=backend)


def test_single_pose_input_is_a_batch_of_one(machine):
    att = np.deg2rad([3.0, -10.0, 25.0])
    r = inverse_kinematics(machine, None, att)
    assert r.modules.shape == (1, 3) and r.q.shape == (1, 3, 6)
    f = forward_kinematics(machine, None, r.modules[0])
    assert f.attitudes.shape == (1, 3)
    np.testing.assert_allclose(f.attitudes[0], att, rtol=0, atol=1e-10)


def test_one_platform_machine(machine):
    one = machine.with_changes(h=(899.0,))
    errors = random_errors(99, n_platforms=1)
    assert errors.names == parameter_names(1)
    att = random_attitudes(20, seed=98)
    r = inverse_kinematics(one, errors, att)
    assert (r.status == OK).all()
    # Same geometry and the same leg-1x errors as a two-platform machine with platform 2
    # errors zero (T_1 = Trans(dX_o1, dY_o1, h_1 + dZ_o1) R).
    two = ErrorParameters.zeros(2)
    for n in errors.names:
        two = two.replace(**{n: errors[n]})
    np.testing.assert_allclose(r.modules, inverse_kinematics(machine, two, att).modules,
                               rtol=0, atol=1e-9)
    fk = forward_kinematics(one, errors, r.modules)
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-10)
    with pytest.raises(InputError, match=r"platform"):
        inverse_kinematics(one, errors, att, platform=2)
    _, _, jac = ik_jacobians(one, errors, att[:3])
    assert jac.shape == (3, 3, 63)


def test_fk_joint_newton_agrees_with_the_nested_scheme():
    """The default numba FK (one Newton step per leg per attitude step) and its fallback,
    the nested scheme (every leg closed at every attitude step), find the same attitudes."""
    from hipcal.chain import leg_constants
    from hipcal.kinematics import OK
    from hipcal.kinematics_numba import _fk_numba

    m = default_machine()
    rng = np.random.default_rng(41)
    errors = ErrorParameters.from_array(
        np.where(ErrorParameters.zeros().is_angle, np.deg2rad(0.2), 0.5)
        * rng.standard_normal(123))
    att = random_attitudes(300, seed=42)
    for platform in (1, 2):
        modules = inverse_kinematics(m, errors, att, platform=platform).modules
        fk = forward_kinematics(m, errors, modules, platform=platform)
        assert fk.success
        sliders = modules - m.slider_offset(platform)
        theta = np.zeros((300, 3))
        status = np.zeros(300, dtype=np.int64)
        iters = np.zeros(300, dtype=np.int64)
        q = np.full((300, 3, 6), np.nan)
        det = np.zeros(300)
        legs = np.empty((300, 3, 6))
        K3 = leg_constants(m, errors, platform)
        K3.setflags(write=False)    # as the library passes it: the signature jit.warm() caches
        _fk_numba(K3, sliders, theta, status, iters, q, det, 40, legs)
        assert np.all(status == OK)
        assert np.all(det > 0) or np.all(det < 0)       # one assembly: det keeps its sign
        np.testing.assert_allclose(fk.attitudes, theta, rtol=0, atol=1e-10)
        np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-10)
        # and the same dL/dtheta rows (mm/rad) and lever directions at the solution
        np.testing.assert_allclose(legs[..., :3], fk.dl_dtheta, rtol=0, atol=1e-7)
        np.testing.assert_allclose(legs[..., 3:], fk.levers, rtol=0, atol=1e-10)


def test_fk_closed_form_3x3_solve_matches_lapack() -> None:
    # The FK kernels' attitude step (Gaussian elimination with partial pivoting, inline
    # in numba) against LAPACK, on random, pivot-requiring and ill-conditioned systems.
    from hipcal import kinematics_numba

    kinematics_numba._njit.load()
    solve3 = kinematics_numba._solve3
    rng = np.random.default_rng(0)
    mats = list(rng.standard_normal((200, 3, 3)))
    mats.append(np.array([[0.0, 1.0, 2.0], [3.0, 0.0, 1.0], [1.0, 4.0, 0.0]]))  # pivots
    mats.append(np.array([[1e-14, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]))
    u, _, vt = np.linalg.svd(rng.standard_normal((3, 3)))
    mats.append(u @ np.diag([1.0, 1e-4, 1e-8]) @ vt)                          # cond 1e8
    for a in mats:
        b = rng.standard_normal(3)
        x = np.array(solve3(tuple(a[0]), tuple(a[1]), tuple(a[2]), tuple(b)))
        ref = np.linalg.solve(a, b)
        scale = np.linalg.cond(a) * np.abs(ref).max()
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-14 * scale)
    sing = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    x = np.array(solve3(tuple(sing[0]), tuple(sing[1]), tuple(sing[2]), (1.0, 2.0, 3.0)))
    assert not np.isfinite(x).all()           # no answer, no exception: FK fails the pose
