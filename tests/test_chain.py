"""chain: the factorised Newton step, the closed-form start and its offsets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hipcal import kinematics as kin
from hipcal.chain import (
    K_START_CS,
    K_START_OFFSET,
    atan2,
    euler_matrix,
    factor_joint_jacobian,
    ideal_start,
    ideal_start_cs,
    joint_blocks,
    leg_constants,
    leg_constants_batch,
    leg_frames,
    loop_residual,
    slider_wrench,
    solve_factored,
    solve_newton_step,
    with_start_offsets,
    wrench_factored,
)
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.params import ErrorParameters


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _errors(seed: int) -> ErrorParameters:
    z = ErrorParameters.zeros(2)
    std = np.where(z.is_angle, math.radians(0.2), 0.5)
    return z.with_values(np.random.default_rng(seed).normal(0.0, std))


def _rot(att: np.ndarray) -> tuple:
    return euler_matrix(att[:, 0], att[:, 1], att[:, 2])


def _blocks_at_random_joints(machine, n: int = 200):
    # Joint values near the IK solutions, displaced: generic (not converged) Jacobians.
    errors = _errors(3)
    att = random_attitudes(n, seed=4)
    ik = kin.inverse_kinematics(machine, errors, att, platform=1, backend="numpy")
    q = ik.q[:, 0, :].T + np.random.default_rng(5).normal(0.0, 0.05, (6, n))
    K = np.repeat(leg_constants(machine, errors, 1)[:1].T, n, axis=1)
    origins, rots, p_end, r_end = leg_frames(K, *q)
    dp, do = loop_residual(K, p_end, r_end, _rot(att))
    return joint_blocks(origins, rots, p_end), np.array(dp), np.array(do)


def _full_jacobian(blocks) -> np.ndarray:
    # (n, 6, 6) from the column 3-tuples of [[A, B], [C, D]]
    a, b, c, d = (np.array([np.broadcast_arrays(*col) for col in blk]) for blk in blocks)
    top = np.concatenate([a, b], axis=0).transpose(2, 1, 0)      # (n, 3 rows, 6 cols)
    bottom = np.concatenate([c, d], axis=0).transpose(2, 1, 0)
    return np.concatenate([top, bottom], axis=1)


def test_factorised_step_and_wrench_solve_the_full_joint_jacobian(machine) -> None:
    blocks, dp, do = _blocks_at_random_joints(machine)
    jac = _full_jacobian(blocks)
    r = np.concatenate([dp, do]).T
    dq = np.linalg.solve(jac, -r[..., None])[..., 0]
    f = factor_joint_jacobian(*blocks)
    step = np.array(solve_factored(f, blocks[1], tuple(dp), tuple(do))).T
    np.testing.assert_allclose(step, dq, rtol=0, atol=1e-11 * np.abs(dq).max())
    np.testing.assert_array_equal(step, np.array(solve_newton_step(*blocks, tuple(dp),
                                                                     tuple(do))).T)
    # The wrench is the first row of J^-1 (J^T y = e_1).
    first_row = np.linalg.inv(jac)[:, 0, :]
    yp, yo = wrench_factored(f, blocks[1])
    y = np.concatenate([np.array(yp), np.array(yo)]).T
    np.testing.assert_allclose(y, first_row, rtol=0, atol=1e-11 * np.abs(first_row).max())
    np.testing.assert_array_equal(y, np.concatenate([np.array(v) for v in
                                                     slider_wrench(*blocks)]).T)


def test_start_cosines_are_those_of_its_angles(machine) -> None:
    att = random_attitudes(500, seed=6)
    K = leg_constants_batch(leg_constants(machine, _errors(7), 2), 500)
    rp = tuple(np.repeat(x, 3) for x in _rot(att))
    q, cs, disc = ideal_start_cs(K, rp)
    assert (np.asarray(disc) > 0).all()
    for j, t in enumerate(q[1:]):
        np.testing.assert_allclose(cs[2 * j], np.cos(t), rtol=0, atol=4e-16)
        np.testing.assert_allclose(cs[2 * j + 1], np.sin(t), rtol=0, atol=4e-16)
    # the unshifted start: the offsets of leg_constants are zero (cos 1, sin 0)
    np.testing.assert_array_equal(K[K_START_OFFSET], 0.0)
    np.testing.assert_array_equal(K[K_START_CS][0::2], 1.0)
    np.testing.assert_array_equal(K[K_START_CS][1::2], 0.0)


def test_start_offsets_shift_the_start_onto_home_and_closer_everywhere(machine) -> None:
    errors = _errors(8)
    K3 = leg_constants(machine, errors, 1)
    home = kin.inverse_kinematics(machine, errors, np.zeros((1, 3)), platform=1)
    shifted = with_start_offsets(K3, home.q[0] - np.array(
        ideal_start(K3.T, euler_matrix(0.0, 0.0, 0.0))[:6]).T)
    np.testing.assert_array_equal(kin._home(K3, "numpy").constants, shifted)
    at_home = np.array(ideal_start(shifted.T, euler_matrix(0.0, 0.0, 0.0))[:6]).T
    np.testing.assert_allclose(at_home, home.q[0], rtol=0, atol=1e-12)

    n = 2000
    att = random_attitudes(n, seed=9)
    rp = tuple(np.repeat(x, 3) for x in _rot(att))

    def start_error(k3: np.ndarray) -> np.ndarray:
        K = leg_constants_batch(k3, n)
        q = np.array(ideal_start(K, rp)[:6])
        _, _, p_end, r_end = leg_frames(K, *q)
        dp, _ = loop_residual(K, p_end, r_end, rp)
        return np.sqrt(sum(c ** 2 for c in dp))

    plain, better = np.median(start_error(K3)), np.median(start_error(shifted))
    assert better < plain / 4, (plain, better)
    # the solution does not depend on the start: the same IK to within its tolerance
    # (Newton stops anywhere inside 1e-9 mm), numba and numpy
    for backend in ("numba", "numpy"):
        a, st_a = kin._solve_ik(K3, att, backend, kin.MAX_ITER)[:2]
        b, st_b = kin._solve_ik(shifted, att, backend, kin.MAX_ITER)[:2]
        assert (st_a == kin.OK).all() and (st_b == kin.OK).all()
        np.testing.assert_allclose(a[..., 0], b[..., 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(a[..., 1:], b[..., 1:], rtol=0, atol=1e-10)
    # and with two Newton steps the shifted start closes nearly every leg, the plain not
    two_plain = kin._solve_ik(K3, att, "numba", 2).leg_status
    two_shifted = kin._solve_ik(shifted, att, "numba", 2).leg_status
    # (measured: 94 % of the legs against none)
    assert (two_shifted == kin.OK).mean() > 0.9 and (two_plain == kin.OK).mean() < 0.1


def _atan2_kernels():
    # chain.atan2 in two compiled loops: with the kinematics kernels' fastmath flags
    # (contraction, reciprocals) and without any (hipcal.limits_numba's)
    from hipcal import jit

    jit._register_jitables()
    import numba

    def loop(y, x, out):
        for i in range(x.shape[0]):
            out[i] = atan2(y[i], x[i])

    return (numba.njit(fastmath={"contract", "nsz", "arcp"}, error_model="numpy")(loop),
            numba.njit(error_model="numpy")(loop))


def _atan2_cases() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(8)
    n = 200_000
    t8 = math.tan(math.pi / 8)
    xs = [rng.normal(size=n),                                          # all quadrants
          rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n),        # all scales
          np.ones(n), np.ones(n), -np.ones(n), rng.normal(size=n)]
    ys = [rng.normal(size=n), rng.normal(size=n) * 10.0 ** rng.uniform(-12, 12, n),
          t8 * (1.0 + rng.normal(size=n) * 1e-9),                      # either reduction
          1.0 + rng.normal(size=n) * 1e-9,                             # |y| ~ |x|: swap
          rng.normal(size=n) * 1e-6,                                   # near +-pi
          np.zeros(n)]                                                 # the x axis
    return np.concatenate(ys), np.concatenate(xs)


@pytest.mark.skipif(not kin.jit.available(), reason="numba not installed")
def test_compiled_atan2_is_within_2_ulp_of_numpys() -> None:
    """The compiled twin of chain.atan2 (a rational approximation, ~3x faster than
    libm's) agrees with np.arctan2 to 2 ulp wherever the kernels call it, under both
    sets of compile flags; NaN stays NaN and atan2(0, 0) is 0."""
    y, x = _atan2_cases()
    ref = np.arctan2(y, x)
    np.testing.assert_array_equal(atan2(y, x), ref)           # numpy runs numpy's
    for kernel in _atan2_kernels():
        out = np.empty_like(x)
        kernel(y, x, out)
        ulp = np.abs(out - ref) / np.spacing(np.abs(ref))
        assert ulp.max() <= 2.0, ulp.max()
        assert ulp.mean() < 0.5
        special = np.array([np.nan, 1.0, np.nan, np.nan, 0.0, 0.0, 1.0, -1.0, 0.0])
        against = np.array([1.0, np.nan, np.nan, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0])
        got = np.empty(9)
        kernel(special, against, got)
        assert np.isnan(got[:4]).all()
        np.testing.assert_array_equal(got[4:], [0.0, 0.0, math.pi / 2, -math.pi / 2, math.pi])


def test_leg_constants_are_cached_per_error_vector_and_read_only(machine) -> None:
    """A command asks for the same constants several times a block: one read-only array
    per (machine, error vector, platform), the numbers computed for that vector."""
    from hipcal.chain import _leg_constants

    a, b = _errors(11), _errors(12)
    k = leg_constants(machine, a, 1)
    assert not k.flags.writeable
    assert leg_constants(machine, ErrorParameters(a.names, a.values.copy()), 1) is k
    np.testing.assert_array_equal(k, _leg_constants(machine, a, 1))
    for other in (leg_constants(machine, b, 1), leg_constants(machine, a, 2)):
        assert other is not k and not np.array_equal(other, k)
    np.testing.assert_array_equal(leg_constants(machine, b, 1), _leg_constants(machine, b, 1))
    with pytest.raises(ValueError, match="read-only"):
        k[0, 0] = 1.0
