"""Leg geometry at IK solutions (SPEC §3, §5): joint centres, levers, wrench, reach, dL/deps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal.chain import (
    K_DH_OFFSETS,
    K_END_TRANSLATION,
    K_FRAME0_ORIGIN,
    K_LEVER,
    K_PLATFORM_CENTRE,
    K_S_JOINT,
    K_SIGN,
    N_CONST,
    leg_constants,
    leg_constants_batch,
)
from hipcal.errors import InputError
from hipcal.geometry import LegGeometry, dl_deps, leg_geometry
from hipcal.kinematics import OK, ik_jacobians, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.params import ErrorParameters, prior_std
from hipcal.transforms import euler_rate_matrices, matrices_from_euler


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def errors(machine):
    z = ErrorParameters.zeros(2)
    return z.with_values(np.random.default_rng(11).normal(size=len(z.names)) * prior_std(machine))


def _solved(machine, errors, platform, n=40, seed=4):
    att = random_attitudes(n, seed=seed)
    ik = inverse_kinematics(machine, errors, att, platform=platform)
    assert (ik.status == OK).all()
    return att, ik


def test_leg_constant_blocks(machine, errors):
    K3 = leg_constants(machine, errors, 1)
    assert K3.shape == (3, N_CONST)
    blocks = (K_FRAME0_ORIGIN, K_DH_OFFSETS, K_END_TRANSLATION, K_PLATFORM_CENTRE, K_S_JOINT)
    assert [K3[:, b].shape[1] for b in blocks] == [3, 5, 3, 3, 3]
    np.testing.assert_array_equal(K3[:, K_S_JOINT], -K3[:, K_END_TRANSLATION])
    np.testing.assert_allclose(K3[:, K_LEVER], machine.l + np.array(
        [errors[f"dl_1{i}"] for i in (1, 2, 3)]), rtol=0, atol=1e-12)
    assert set(K3[:, K_SIGN]) == {-1.0 if machine.slider_below else 1.0}
    for i in range(3):
        np.testing.assert_array_equal(K3[i, K_DH_OFFSETS],
                                      [errors[f"da{k}_1{i + 1}"] for k in range(1, 6)])


def test_leg_constants_batch_layout(machine):
    K3 = leg_constants(machine, ErrorParameters.zeros(2), 2)
    K = leg_constants_batch(K3, 4)
    assert K.shape == (N_CONST, 12)
    for col in range(12):
        np.testing.assert_array_equal(K[:, col], K3[col % 3])
    assert leg_constants_batch(K3, 0).shape == (N_CONST, 0)


@pytest.mark.parametrize("platform", [1, 2])
def test_leg_geometry_centres_levers_reach(machine, errors, platform):
    att, ik = _solved(machine, errors, platform)
    geo = leg_geometry(machine, errors, att, ik.q, platform=platform)
    assert isinstance(geo, LegGeometry) and len(geo) == len(att) and geo.platform == platform
    K3 = leg_constants(machine, errors, platform)
    R = matrices_from_euler(att)
    np.testing.assert_array_equal(geo.rotations, R)
    # U centre: on its column, at the slider reading (frame-0 origin at zero reading + L).
    u0 = K3[:, K_FRAME0_ORIGIN]
    np.testing.assert_allclose(geo.u_centres[..., :2], np.broadcast_to(u0[:, :2], (len(att), 3, 2)),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(geo.u_centres[..., 2], u0[:, 2] + ik.q[..., 0], rtol=0, atol=1e-12)
    # S centre: where the platform pose puts it; the lever keeps its length.
    s = K3[:, K_PLATFORM_CENTRE] + np.einsum("nab,ib->nia", R, K3[:, K_S_JOINT])
    np.testing.assert_allclose(geo.s_centres, s, rtol=0, atol=1e-9)
    d = geo.s_centres - geo.u_centres
    np.testing.assert_allclose(geo.levers, d / np.linalg.norm(d, axis=-1, keepdims=True),
                               rtol=0, atol=1e-15)
    # Reach: lever length minus the horizontal distance from the U column to the S centre.
    np.testing.assert_allclose(geo.reach, K3[:, K_LEVER] - np.hypot(s[..., 0] - u0[:, 0],
                                                                    s[..., 1] - u0[:, 1]),
                               rtol=0, atol=1e-9)
    assert (geo.reach > 0).all()


@pytest.mark.parametrize("platform", [1, 2])
def test_nominal_levers_have_the_lever_length(machine, platform):
    # Without D-H offsets the lever runs straight from the U to the S centre.
    att, ik = _solved(machine, None, platform)
    geo = leg_geometry(machine, None, att, ik.q, platform=platform)
    d = geo.s_centres - geo.u_centres
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), machine.l, rtol=0, atol=1e-9)
    np.testing.assert_allclose(geo.levers, d / machine.l, rtol=0, atol=1e-12)
    np.testing.assert_allclose(geo.reach, machine.l - np.hypot(d[..., 0], d[..., 1]),
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("platform", [1, 2])
def test_leg_geometry_derivatives_are_the_ik_jacobians(machine, errors, platform):
    att, ik = _solved(machine, errors, platform)
    geo = leg_geometry(machine, errors, att, ik.q, platform=platform)
    _, dl_dth, dl_de = ik_jacobians(machine, errors, att, platform=platform)
    np.testing.assert_array_equal(geo.dl_dtheta, dl_dth)
    np.testing.assert_array_equal(dl_deps(machine, errors, geo), dl_de)
    assert dl_de.shape == (len(att), 3, len(errors.names))
    # dL/dtheta = y_o . E (SPEC §5)
    np.testing.assert_allclose(
        geo.dl_dtheta, np.einsum("nic,nca->nia", geo.wrench_orientation,
                                 euler_rate_matrices(att)), rtol=0, atol=1e-12)
    # dL/d(dL) = 1: the slider error moves the U joint along Z one for one.
    k = errors.names.index(f"dL_{platform}1")
    np.testing.assert_allclose(dl_de[:, 0, k], -1.0, atol=1e-9)


def test_leg_geometry_failed_legs_are_nan(machine):
    att = np.deg2rad([[0.0, 0.0, 0.0], [0.0, 0.0, 80.0]])
    ik = inverse_kinematics(machine, None, att)
    assert ik.status[0] == OK and ik.status[1] != OK
    geo = leg_geometry(machine, None, att, ik.q)
    assert np.isfinite(geo.u_centres[0]).all() and np.isfinite(geo.dl_dtheta[0]).all()
    bad = ik.leg_status[1] != OK
    assert np.isnan(geo.s_centres[1][bad]).all() and np.isnan(geo.levers[1][bad]).all()
    assert np.isfinite(geo.reach).all() and (geo.reach[1][bad] < 0).any()


def test_leg_geometry_checks(machine):
    att = np.zeros((2, 3))
    q = np.zeros((2, 3, 6))
    with pytest.raises(InputError, match="platform must be 1..2"):
        leg_geometry(machine, None, att, q, platform=3)
    with pytest.raises(ValueError, match=r"q \(N, 3, 6\)"):
        leg_geometry(machine, None, att, q[:1])


def test_euler_rate_matrices_against_finite_differences():
    att = random_attitudes(20, seed=2)
    e = euler_rate_matrices(att)
    h = 1e-6
    R = matrices_from_euler(att)
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        dR = (matrices_from_euler(att + d) - matrices_from_euler(att - d)) / (2 * h)
        w = np.einsum("nab,ncb->nac", dR, R)              # [omega]x = dR R^T
        omega = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], axis=-1)
        np.testing.assert_allclose(e[:, :, k], omega, rtol=0, atol=1e-8)
    assert math.isclose(float(np.linalg.det(e[0])), math.cos(att[0, 1]), abs_tol=1e-12)
