"""The compiled (numba) kernels of :mod:`hipcal.kinematics`: IK, both FK schemes and
FK's starts, in per-pose loops over the scalar kernels of :mod:`hipcal.chain`.

Their numpy twins are in :mod:`hipcal.kinematics_numpy`; the tests check that the two
agree. :mod:`hipcal.kinematics` chooses the backend and calls these through this
module's attributes (rebound to numba's dispatchers at the first call, :mod:`hipcal.jit`);
importing this module does not import numba.
"""

from __future__ import annotations

import math

import numpy as np

from hipcal import jit
from hipcal.chain import (
    add_angle,
    dl_row,
    euler_matrix,
    euler_matrix_cs,
    euler_rates,
    euler_rates_cs,
    factor_joint_jacobian,
    ideal_start_cs,
    joint_blocks,
    leg_frames,
    leg_frames_cs,
    lever_direction,
    loop_residual,
    solve_factored,
    wrench_factored,
)
from hipcal.kinresult import (
    MAX_ITER,
    NOT_CONVERGED,
    OK,
    OTHER_ASSEMBLY,
    TOL_ORIENTATION_RAD,
    TOL_POSITION_MM,
    TOL_SLIDER_MM,
    UNREACHABLE,
    WRONG_BRANCH,
)

# Compiled at the first call, not at import (hipcal.jit). cache=True: compiled
# once, then loaded from __pycache__ at every later run (a user's first large
# command after install still compiles, ~20 s, unless `python -m hipcal.jit`
# ran). numba keys its cache on this file; the chain.py kernels and the kinresult
# constants compiled in join the key (depends).
# Floating-point contraction (FMA), no signed zeros, reciprocals: ~1.2x, results
# within a few ulp. Not nnan/ninf: NaN must stay NaN so that a diverging Newton
# iteration fails its convergence test instead of passing it. error_model="numpy":
# a division by zero (a singular step) gives inf/NaN, which fails that test, instead
# of raising out of the kernel, and divisions need no zero test.
_njit = jit.Kernels(globals(), depends=("hipcal.chain", "hipcal.kinresult"), cache=True,
                    nogil=True, error_model="numpy",
                    fastmath={"contract", "nsz", "arcp"})
# Helpers inlined into the kernels at numba-IR level: called through LLVM, their
# nested-tuple results (frames: ~80 floats) go through memory and cost more than
# the arithmetic.
_inline = _njit.with_options(inline="always")


@_inline
def _turn(c, s, t, d):
    """cos and sin of t + d from those (c, s) of t.

    A large step is evaluated directly; a small one (|d| < 1e-2 rad: the series
    below is exact to 3e-21) by angle addition, so Newton's last iterations, whose
    steps are tiny, make no transcendental call. Agrees with cos, sin of t + d to
    a few ulp.
    """
    if abs(d) >= 1e-2:
        return np.cos(t + d), np.sin(t + d)
    d2 = d * d
    sd = d * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
    cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0))
    return add_angle(c, s, cd, sd)


@_inline
def _cos_sin3(a, b, g):
    return np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)


@_inline
def _leg_cs(q):
    # (cos, sin) of the passive angles t1, t2, t4, t5, t6 of joint values q
    return (np.cos(q[1]), np.sin(q[1]), np.cos(q[2]), np.sin(q[2]), np.cos(q[3]),
            np.sin(q[3]), np.cos(q[4]), np.sin(q[4]), np.cos(q[5]), np.sin(q[5]))


@_inline
def _step_leg(q, cs, s):
    # q + s and its (cos, sin) by _turn
    c1, s1 = _turn(cs[0], cs[1], q[1], s[1])
    c2, s2 = _turn(cs[2], cs[3], q[2], s[2])
    c4, s4 = _turn(cs[4], cs[5], q[3], s[3])
    c5, s5 = _turn(cs[6], cs[7], q[4], s[4])
    c6, s6 = _turn(cs[8], cs[9], q[5], s[5])
    return ((q[0] + s[0], q[1] + s[1], q[2] + s[2], q[3] + s[3], q[4] + s[4], q[5] + s[5]),
            (c1, s1, c2, s2, c4, s4, c5, s5, c6, s6))


@_inline
def _frames_cs(k, q, cs):
    return leg_frames_cs(k, q[0], cs[0], cs[1], cs[2], cs[3], cs[4], cs[5], cs[6], cs[7],
                         cs[8], cs[9])


@_inline
def _closed(dp, do):
    # the loop-closure test of a leg's residual (SPEC §3, Eq. 15)
    return (dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2] < TOL_POSITION_MM**2
            and do[0] * do[0] + do[1] * do[1] + do[2] * do[2] < TOL_ORIENTATION_RAD**2)


@_inline
def _newton_leg(k, rp, q, cs, max_iter):
    # From q and its (cos, sin) cs: q, status and the orientation part y_o of the
    # slider wrench (zeros unless OK): dL/dtheta's row of this leg is y_o . E (SPEC §5).
    # y_o is that of the Jacobian factorised for the last step, one step before the
    # solution (equal to O(last step), ~1e-5 relative): the test that accepts q needs
    # no Jacobian, and the callers use y_o only for the sign of det(dL/dtheta) and
    # for the attitude step of the nested FK, which the slider residual verifies.
    # Also returned: the frames at q and whether y_o is q's own (no step taken), for
    # a caller that wants the exact row and the lever (_put_leg)
    zero3 = (0.0, 0.0, 0.0)
    origins, rots, p_end, r_end = _frames_cs(k, q, cs)
    dp, do = loop_residual(k, p_end, r_end, rp)
    a, b, c, d = joint_blocks(origins, rots, p_end)
    f = factor_joint_jacobian(a, b, c, d)
    for it in range(max_iter + 1):
        if _closed(dp, do):
            if cs[3] >= 0.0 or cs[7] <= 0.0:          # sin t2 < 0, sin t5 > 0
                return q, WRONG_BRANCH, zero3, (origins, rots, p_end), False
            return q, OK, wrench_factored(f, b)[1], (origins, rots, p_end), it == 0
        if it == max_iter:
            break
        q, cs = _step_leg(q, cs, solve_factored(f, b, dp, do))
        origins, rots, p_end, r_end = _frames_cs(k, q, cs)
        dp, do = loop_residual(k, p_end, r_end, rp)
        if not _closed(dp, do):                       # else accepted at the top
            a, b, c, d = joint_blocks(origins, rots, p_end)
            f = factor_joint_jacobian(a, b, c, d)
    return q, NOT_CONVERGED, zero3, (origins, rots, p_end), False


@_inline
def _wrench_yo(frames):
    # y_o of the Jacobian at the joints of these frames (origins, rots, p_end)
    a, b, c, d = joint_blocks(frames[0], frames[1], frames[2])
    return wrench_factored(factor_joint_jacobian(a, b, c, d), b)[1]


@_inline
def _put_leg(legs, n, i, row, origins):
    # legs[n, i] = (row i of dL/dtheta, the lever direction U centre -> S centre, as
    # geometry.LegGeometry.levers)
    lever = lever_direction(origins[0], origins[6])
    for m in range(3):
        legs[n, i, m] = row[m]
        legs[n, i, 3 + m] = lever[m]


@_inline
def _nan_row(a, n):
    # a[n] = NaN for an (N, 3, 6) array: all three legs of pose n
    for i in range(3):
        for m in range(6):
            a[n, i, m] = np.nan


@_inline
def _nan_pose(q_out, legs, n):
    # a pose without a solution: NaN joint values and legs (the arrays come unfilled)
    _nan_row(q_out, n)
    _nan_row(legs, n)


@_inline
def _det3(y0, y1, y2):
    # det of the matrix with rows y0, y1, y2: y0 . (y1 x y2)
    return (y0[0] * (y1[1] * y2[2] - y1[2] * y2[1]) + y0[1] * (y1[2] * y2[0] - y1[0] * y2[2])
            + y0[2] * (y1[0] * y2[1] - y1[1] * y2[0]))


@_inline
def _solve3(r0, r1, r2, b):
    """x with [r0; r1; r2] x = b: Gaussian elimination with partial pivoting.

    Replaces np.linalg.solve in the FK loops (a LAPACK call and three array
    allocations per attitude step); agrees with it to rounding. A singular matrix
    gives inf/NaN, which fails the next convergence test (LAPACK would raise).
    """
    a00, a01, a02, b0 = r0[0], r0[1], r0[2], b[0]
    a10, a11, a12, b1 = r1[0], r1[1], r1[2], b[1]
    a20, a21, a22, b2 = r2[0], r2[1], r2[2], b[2]
    if abs(a10) > abs(a00) and abs(a10) >= abs(a20):
        a00, a01, a02, b0, a10, a11, a12, b1 = a10, a11, a12, b1, a00, a01, a02, b0
    elif abs(a20) > abs(a00) and abs(a20) > abs(a10):
        a00, a01, a02, b0, a20, a21, a22, b2 = a20, a21, a22, b2, a00, a01, a02, b0
    l1 = a10 / a00
    l2 = a20 / a00
    a11, a12, b1 = a11 - l1 * a01, a12 - l1 * a02, b1 - l1 * b0
    a21, a22, b2 = a21 - l2 * a01, a22 - l2 * a02, b2 - l2 * b0
    if abs(a21) > abs(a11):
        a11, a12, b1, a21, a22, b2 = a21, a22, b2, a11, a12, b1
    l3 = a21 / a11
    a22, b2 = a22 - l3 * a12, b2 - l3 * b1
    x2 = b2 / a22
    x1 = (b1 - a12 * x2) / a11
    return (b0 - a01 * x1 - a02 * x2) / a00, x1, x2


@_njit
def _ik_numba(K3, att, q_out, leg_status, det, status, sliders, modules, home_sign,
              offset, max_iter, legs):
    # det[n]: det of the rows y_o of the three legs, whose sign is that of
    # det(dL/dtheta) (det E = cos beta > 0): the assembly test against home_sign
    # (0: none). What _ik_finish does for the numpy twin, per pose here: a pose whose
    # sign differs from home's is OTHER_ASSEMBLY on its three legs, failed legs hold
    # NaN joint values, failed poses NaN sliders and modules (offset: mm per leg).
    # legs (N, 3, 6), or (0, 3, 6) for none: dL/dtheta at the solution, exact (the
    # assembly test keeps the y_o of _newton_leg either way), and the levers
    # (_put_leg); NaN on failed poses.
    want_legs = legs.shape[0] > 0
    for n in range(att.shape[0]):
        ca, sa, cb, sb, cg, sg = _cos_sin3(att[n, 0], att[n, 1], att[n, 2])
        rp = euler_matrix_cs(ca, sa, cb, sb, cg, sg)
        if want_legs:
            e = euler_rates_cs(cb, sb, cg, sg)
        y = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        worst = OK
        for i in range(3):
            k = K3[i]
            q, cs, disc = ideal_start_cs(k, rp)
            if disc <= 0.0:
                leg_status[n, i] = UNREACHABLE
                worst = max(worst, UNREACHABLE)
                for c in range(6):
                    q_out[n, i, c] = np.nan
                continue
            q, st, yo, frames, fresh = _newton_leg(k, rp, q, cs, max_iter)
            leg_status[n, i] = st
            worst = max(worst, st)
            if want_legs and st == OK:
                # the row at the solution itself: y_o is one step old unless fresh
                _put_leg(legs, n, i, dl_row(yo if fresh else _wrench_yo(frames), e),
                         frames[0])
            if i == 0:
                y = (yo, y[1], y[2])
            elif i == 1:
                y = (y[0], yo, y[2])
            else:
                y = (y[0], y[1], yo)
            for c in range(6):
                q_out[n, i, c] = q[c] if st == OK else np.nan
        d = _det3(y[0], y[1], y[2])
        det[n] = d
        # sign(d) != home_sign, NaN or zero det included
        if worst == OK and home_sign != 0.0 and not d * home_sign > 0.0:
            worst = OTHER_ASSEMBLY
            for i in range(3):
                leg_status[n, i] = OTHER_ASSEMBLY
            _nan_row(q_out, n)
        status[n] = worst
        for i in range(3):
            L = q_out[n, i, 0] if worst == OK else np.nan
            sliders[n, i] = L
            modules[n, i] = L + offset[i]
        if want_legs and worst != OK:
            _nan_row(legs, n)


@_inline
def _legs_at(K3, q_out, n, e, legs):
    # legs[n] (_put_leg) from the joint values q_out[n] (frames and wrench anew)
    for i in range(3):
        origins, rots, p_end, _ = leg_frames(K3[i], q_out[n, i, 0], q_out[n, i, 1],
                                             q_out[n, i, 2], q_out[n, i, 3],
                                             q_out[n, i, 4], q_out[n, i, 5])
        _put_leg(legs, n, i, dl_row(_wrench_yo((origins, rots, p_end)), e), origins)


@_njit
def _fk_numba(K3, sliders, theta_out, status, iters, q_out, det, max_iter, legs):
    # legs (N, 3, 6): dL/dtheta at the solution (exact: the attitude steps used the
    # y_o of _newton_leg) and the levers (_put_leg), NaN where not OK.
    jac = np.empty((3, 3))
    res = np.empty(3)
    for n in range(sliders.shape[0]):
        _nan_row(legs, n)
        th0, th1, th2 = theta_out[n, 0], theta_out[n, 1], theta_out[n, 2]
        st = NOT_CONVERGED
        warm = False
        for it in range(max_iter + 1):
            rp = euler_matrix(th0, th1, th2)
            e = euler_rates(th0, th1, th2)
            worst = 0.0
            leg_fail = OK
            for i in range(3):
                k = K3[i]
                if warm:
                    q = (q_out[n, i, 0], q_out[n, i, 1], q_out[n, i, 2], q_out[n, i, 3],
                         q_out[n, i, 4], q_out[n, i, 5])
                    cs = _leg_cs(q)
                else:
                    q, cs, disc = ideal_start_cs(k, rp)
                    if disc <= 0.0:
                        leg_fail = UNREACHABLE
                        break
                q, lst, yo, _, _ = _newton_leg(k, rp, q, cs, MAX_ITER)
                if lst != OK:
                    leg_fail = lst
                    break
                for c in range(6):
                    q_out[n, i, c] = q[c]
                res[i] = q[0] - sliders[n, i]
                worst = max(worst, abs(res[i]))
                row = dl_row(yo, e)
                for m in range(3):
                    jac[i, m] = row[m]
            if leg_fail != OK:
                st = leg_fail
                break
            warm = True
            if worst < TOL_SLIDER_MM:
                st = OK
                iters[n] = it
                det[n] = _det3((jac[0, 0], jac[0, 1], jac[0, 2]),
                               (jac[1, 0], jac[1, 1], jac[1, 2]),
                               (jac[2, 0], jac[2, 1], jac[2, 2]))
                _legs_at(K3, q_out, n, e, legs)
                break
            if it == max_iter:
                break
            step = _solve3((jac[0, 0], jac[0, 1], jac[0, 2]), (jac[1, 0], jac[1, 1], jac[1, 2]),
                           (jac[2, 0], jac[2, 1], jac[2, 2]), (res[0], res[1], res[2]))
            th0 -= step[0]
            th1 -= step[1]
            th2 -= step[2]
        theta_out[n, 0], theta_out[n, 1], theta_out[n, 2] = th0, th1, th2
        status[n] = st


@_inline
def _fk_leg_linearisation(k, q, cs, rp, e, target):
    """One leg's part of the joint Newton step of FK (all 18 loop equations at once).

    Returns the leg's row of A dtheta = b, the blocks and residual for its own step,
    its convergence flag and its U and S centres. With the slider fixed at ``target``
    the first row of J_q^-1 (the wrench y) gives
    (y_o . E) dtheta = target - L + y_p . r_p + y_o . r_o.
    """
    origins, rots, p_end, r_end = _frames_cs(k, q, cs)
    dp, do = loop_residual(k, p_end, r_end, rp)
    a, b, c, d = joint_blocks(origins, rots, p_end)
    f = factor_joint_jacobian(a, b, c, d)       # shared with the leg's own step
    yp, yo = wrench_factored(f, b)
    row = dl_row(yo, e)
    rhs = (target - q[0] + yp[0] * dp[0] + yp[1] * dp[1] + yp[2] * dp[2]
           + yo[0] * do[0] + yo[1] * do[1] + yo[2] * do[2])
    closed = _closed(dp, do) and abs(q[0] - target) < TOL_SLIDER_MM
    return row, rhs, (f, b), dp, do, closed, origins


@_inline
def _fk_leg_step(q, cs, blocks, dp, do, e, dth):
    # J dq = -(r + dr/dtheta dtheta), dr/dtheta = (0, -E): orientation part do - E dth
    w = (e[0][0] * dth[0] + e[1][0] * dth[1] + e[2][0] * dth[2],
         e[0][1] * dth[0] + e[1][1] * dth[1] + e[2][1] * dth[2],
         e[0][2] * dth[0] + e[1][2] * dth[1] + e[2][2] * dth[2])
    f, b = blocks
    s = solve_factored(f, b, dp, (do[0] - w[0], do[1] - w[1], do[2] - w[2]))
    return _step_leg(q, cs, s)


@_njit
def _fk_joint_numba(K3, sliders, theta_out, status, iters, q_out, det, max_iter, legs):
    """FK by Newton on all 18 loop equations of the three legs at once.

    One iteration costs one Newton step per leg (the nested scheme of
    :func:`_fk_numba` solves every leg to closure at every attitude step), with
    the attitude step from the slider rows of the legs' wrenches. Poses that do
    not converge are left NOT_CONVERGED for the caller to retry with the nested
    scheme. legs (N, 3, 6): dL/dtheta at the solution, the rows of the last
    linearisation (that of the accepted iterate), and the levers there
    (:func:`_put_leg`); q_out and legs NaN where not OK (they may come unfilled).
    """
    for n in range(sliders.shape[0]):
        th0, th1, th2 = theta_out[n, 0], theta_out[n, 1], theta_out[n, 2]
        ca, sa, cb, sb, cg, sg = _cos_sin3(th0, th1, th2)
        rp = euler_matrix_cs(ca, sa, cb, sb, cg, sg)
        q0, cs0, d0 = ideal_start_cs(K3[0], rp)
        q1, cs1, d1 = ideal_start_cs(K3[1], rp)
        q2, cs2, d2 = ideal_start_cs(K3[2], rp)
        st = NOT_CONVERGED
        if d0 <= 0.0 or d1 <= 0.0 or d2 <= 0.0:
            status[n] = UNREACHABLE
            _nan_pose(q_out, legs, n)
            continue
        e = euler_rates_cs(cb, sb, cg, sg)
        for it in range(max_iter + 1):
            r0, b0, bl0, dp0, do0, c0, o0 = _fk_leg_linearisation(K3[0], q0, cs0, rp, e,
                                                              sliders[n, 0])
            r1, b1, bl1, dp1, do1, c1, o1 = _fk_leg_linearisation(K3[1], q1, cs1, rp, e,
                                                              sliders[n, 1])
            r2, b2, bl2, dp2, do2, c2, o2 = _fk_leg_linearisation(K3[2], q2, cs2, rp, e,
                                                              sliders[n, 2])
            if c0 and c1 and c2:
                st = OK
                iters[n] = it
                det[n] = _det3(r0, r1, r2)      # rows of dL/dtheta (SPEC §5)
                break
            if it == max_iter:
                break
            dt = _solve3(r0, r1, r2, (b0, b1, b2))
            q0, cs0 = _fk_leg_step(q0, cs0, bl0, dp0, do0, e, dt)
            q1, cs1 = _fk_leg_step(q1, cs1, bl1, dp1, do1, e, dt)
            q2, cs2 = _fk_leg_step(q2, cs2, bl2, dp2, do2, e, dt)
            # the attitude's cos and sin by _turn (no trig call once steps are small)
            ca, sa = _turn(ca, sa, th0, dt[0])
            cb, sb = _turn(cb, sb, th1, dt[1])
            cg, sg = _turn(cg, sg, th2, dt[2])
            th0 += dt[0]
            th1 += dt[1]
            th2 += dt[2]
            rp = euler_matrix_cs(ca, sa, cb, sb, cg, sg)
            e = euler_rates_cs(cb, sb, cg, sg)
        if st == OK and abs(th1) >= 0.5 * np.pi:
            st = NOT_CONVERGED        # |beta| < 90 deg always (SPEC §2): not this one
        if st == OK and (cs0[3] >= 0.0 or cs0[7] <= 0.0 or cs1[3] >= 0.0
                         or cs1[7] <= 0.0 or cs2[3] >= 0.0 or cs2[7] <= 0.0):
            st = WRONG_BRANCH
        status[n] = st
        if st == OK:
            theta_out[n, 0], theta_out[n, 1], theta_out[n, 2] = th0, th1, th2
            for c in range(6):
                q_out[n, 0, c], q_out[n, 1, c], q_out[n, 2, c] = q0[c], q1[c], q2[c]
            _put_leg(legs, n, 0, r0, o0)
            _put_leg(legs, n, 1, r1, o1)
            _put_leg(legs, n, 2, r2, o2)
        else:
            _nan_pose(q_out, legs, n)


@_inline
def _model_row(cj, p, a, b, g, rest, i0, i1, i2):
    # one row of home's second-order model: F_j (rest = theta_j - t_j) and dF_j/dtheta
    f = (rest + cj[0] * p[0] + cj[1] * p[1] + cj[2] * p[2] + cj[3] * p[3] + cj[4] * p[4]
         + cj[5] * p[5])
    return f, (i0 + 2.0 * cj[0] * a + cj[3] * b + cj[4] * g,
               i1 + 2.0 * cj[1] * b + cj[3] * a + cj[5] * g,
               i2 + 2.0 * cj[2] * g + cj[4] * a + cj[5] * b)


@_njit
def _predicted_start_numba(sliders, home_sliders, jinv, c, steps, settled, max_rad,
                           out):
    """:func:`_predicted_start`'s Newton steps pose by pose (the same numbers to
    rounding; c (3, 6): C = J^-1 Q)."""
    for n in range(sliders.shape[0]):
        d0 = sliders[n, 0] - home_sliders[0]
        d1 = sliders[n, 1] - home_sliders[1]
        d2 = sliders[n, 2] - home_sliders[2]
        t0 = jinv[0, 0] * d0 + jinv[0, 1] * d1 + jinv[0, 2] * d2
        t1 = jinv[1, 0] * d0 + jinv[1, 1] * d1 + jinv[1, 2] * d2
        t2 = jinv[2, 0] * d0 + jinv[2, 1] * d1 + jinv[2, 2] * d2
        a, b, g = t0, t1, t2
        step = np.inf
        for _ in range(steps):
            p = (a * a, b * b, g * g, a * b, a * g, b * g)
            # F_j = theta_j + C_j . P - t_j and its row I_j + C_j dP/dtheta
            f0, r0 = _model_row(c[0], p, a, b, g, a - t0, 1.0, 0.0, 0.0)
            f1, r1 = _model_row(c[1], p, a, b, g, b - t1, 0.0, 1.0, 0.0)
            f2, r2 = _model_row(c[2], p, a, b, g, g - t2, 0.0, 0.0, 1.0)
            x = _solve3(r0, r1, r2, (f0, f1, f2))
            a, b, g = a - x[0], b - x[1], g - x[2]
            step = max(abs(x[0]), abs(x[1]), abs(x[2]))
        if (abs(a) <= max_rad and abs(b) <= max_rad and abs(g) <= max_rad
                and step <= settled):
            out[n, 0], out[n, 1], out[n, 2] = a, b, g
        else:
            out[n, 0], out[n, 1], out[n, 2] = 0.0, 0.0, 0.0


@_inline
def _d_model(m, a, b, g, p):
    # one leg's D(att): constant, linear and quadratic terms (_other_start_numpy)
    return (m[0] + m[1] * a + m[2] * b + m[3] * g + m[4] * p[0] + m[5] * p[1]
            + m[6] * p[2] + m[7] * p[3] + m[8] * p[4] + m[9] * p[5])


@_njit
def _other_start_numba(att, legs, model, out):
    """:func:`_other_start_numpy` pose by pose (the same numbers to rounding)."""
    for n in range(att.shape[0]):
        a, b, g = att[n, 0], att[n, 1], att[n, 2]
        p = (a * a, b * b, g * g, a * b, a * g, b * g)
        # (a tuple, not a list: a list is an allocation per pose)
        d = (_d_model(model[0], a, b, g, p), _d_model(model[1], a, b, g, p),
             _d_model(model[2], a, b, g, p))
        x = _solve3(legs[n, 0], legs[n, 1], legs[n, 2], d)
        if math.isfinite(x[0] + x[1] + x[2]):
            out[n, 0], out[n, 1], out[n, 2] = a - x[0], b - x[1], g - x[2]
        else:
            out[n, 0], out[n, 1], out[n, 2] = a, b, g
