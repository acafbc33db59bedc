"""The numpy backend of the kinematics: the :mod:`hipcal.chain` kernels vectorised
over all (pose, leg) pairs (SPEC §5).

The same schemes as the numba loops of :mod:`hipcal.kinematics`, which calls these for
batches below :data:`hipcal.backend.NUMBA_MIN_POSES_IK` and where numba is missing;
the tests check that the two agree.
"""

from __future__ import annotations

import numpy as np

from hipcal.chain import (
    dl_row,
    euler_matrix,
    euler_rates,
    factor_joint_jacobian,
    ideal_start,
    joint_blocks,
    leg_constants_batch,
    leg_frames,
    lever_direction,
    loop_residual,
    slider_wrench,
    solve_factored,
    solve_newton_step,
    wrench_factored,
)
from hipcal.kinresult import (
    MAX_ITER,
    NOT_CONVERGED,
    OK,
    TOL_ORIENTATION_RAD,
    TOL_POSITION_MM,
    TOL_SLIDER_MM,
    UNREACHABLE,
    WRONG_BRANCH,
)


def _leg_rotations(att: np.ndarray) -> tuple[np.ndarray, ...]:
    # Platform rotations as a kernel 9-tuple, each entry repeated for the three legs.
    return tuple(np.repeat(c, 3) for c in euler_matrix(att[:, 0], att[:, 1], att[:, 2]))


# ----------------------------------------------------------------------------------------
# numpy backend: the kernels vectorised over all (pose, leg) pairs


def _legs_numpy(K: np.ndarray, rp: tuple, q: np.ndarray | None, max_iter: int):
    """Newton on the loop of every (pose, leg) column.

    K : (N_CONST, M) constants, rp : 9-tuple of (M,) platform rotations,
    q : (6, M) start or None for the closed-form start. Returns q (6, M), status (M,).
    """
    m = K.shape[1]
    status = np.zeros(m, dtype=np.int64)
    if q is None:
        *q0, disc = ideal_start(K, rp)
        q = np.array(q0)
        status[disc <= 0.0] = UNREACHABLE
    else:
        q = np.array(q, dtype=float)
    todo = status == OK
    for _ in range(max_iter + 1):
        idx = np.flatnonzero(todo)
        if idx.size == 0:
            break
        k = K[:, idx]
        r = tuple(c[idx] for c in rp)
        qi = q[:, idx]
        origins, rots, p_end, r_end = leg_frames(k, *qi)
        dp, do = loop_residual(k, p_end, r_end, r)
        ep = np.sqrt(dp[0] ** 2 + dp[1] ** 2 + dp[2] ** 2)
        eo = np.sqrt(do[0] ** 2 + do[1] ** 2 + do[2] ** 2)
        done = (ep < TOL_POSITION_MM) & (eo < TOL_ORIENTATION_RAD)
        todo[idx[done]] = False
        go = ~done
        if not go.any():
            break
        blocks = joint_blocks(origins, rots, p_end)
        step = np.array(solve_newton_step(*blocks, dp, do))
        q[:, idx[go]] = qi[:, go] + step[:, go]
    status[todo] = NOT_CONVERGED
    ok = status == OK
    bad_branch = ok & ((np.sin(q[2]) >= 0) | (np.sin(q[4]) <= 0))
    status[bad_branch] = WRONG_BRANCH
    return q, status


def _wrench_numpy(K: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # The slider wrench (y_p, y_o), (3, M) each, of every column at joint values q (6, M).
    origins, rots, p_end, _ = leg_frames(K, *q)
    yp, yo = slider_wrench(*joint_blocks(origins, rots, p_end))
    return np.array(yp), np.array(yo)


def _wrench_det(K: np.ndarray, q: np.ndarray, n: int,
                theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """det of the rows y_o of each pose's three legs (columns 3 k + i), shape (n,): the
    sign of det(dL/dtheta), as the numba kernels give it; with the attitudes ``theta``
    (n, 3) also the legs there as the kernels write them (n, 3, 6): dL/dtheta = Y E
    (SPEC §5) and the lever directions, U centre -> S centre. Else None."""
    origins, rots, p_end, _ = leg_frames(K, *q)
    _, yo = slider_wrench(*joint_blocks(origins, rots, p_end))
    y = np.array(yo).reshape(3, n, 3).transpose(1, 2, 0)       # (pose, leg, component)
    with np.errstate(invalid="ignore", over="ignore"):
        det = np.linalg.det(np.nan_to_num(y))
    if theta is None:
        return det, None
    e = tuple(tuple(np.repeat(x, 3) for x in col)                # per (pose, leg) column
              for col in euler_rates(theta[:, 0], theta[:, 1], theta[:, 2]))
    with np.errstate(invalid="ignore", divide="ignore"):
        legs = np.stack([*dl_row(yo, e), *lever_direction(origins[0], origins[6])], axis=-1)
    return det, legs.reshape(n, 3, 6)


def _ik_numpy(K3: np.ndarray, att: np.ndarray, max_iter: int, rows: bool = False):
    # q (N, 3, 6), leg status (N, 3), det (N,) and, if asked, the legs (N, 3, 6) as
    # _wrench_det gives them (else None)
    n = att.shape[0]
    K = leg_constants_batch(K3, n)
    q, status = _legs_numpy(K, _leg_rotations(att), None, max_iter)
    det, jac = _wrench_det(K, q, n, att if rows else None)
    return q.T.reshape(n, 3, 6), status.reshape(n, 3), det, jac


def _fk_numpy(K3: np.ndarray, sliders: np.ndarray, guess: np.ndarray, max_iter: int):
    n = sliders.shape[0]
    K = leg_constants_batch(K3, n)
    theta = guess.copy()
    status = np.full(n, NOT_CONVERGED, dtype=np.int64)
    q = None
    iters = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    for it in range(max_iter + 1):
        q, leg_status = _legs_numpy(K, _leg_rotations(theta), q, MAX_ITER)
        leg_status = leg_status.reshape(n, 3)
        failed = active & (leg_status != OK).any(axis=1)
        status[failed] = leg_status.max(axis=1)[failed]
        active &= ~failed
        resid = q[0].reshape(n, 3) - sliders
        conv = active & (np.abs(resid).max(axis=1) < TOL_SLIDER_MM)
        status[conv] = OK
        iters[conv] = it
        active &= ~conv
        if not active.any() or it == max_iter:
            break
        # Rows of dL/dtheta: y_o . E (SPEC §5).
        _, yo = _wrench_numpy(K, q)
        e = euler_rates(theta[:, 0], theta[:, 1], theta[:, 2])
        yo = yo.reshape(3, n, 3)
        jac = np.stack([np.stack([sum(yo[c][:, i] * e[k][c] for c in range(3))
                                  for k in range(3)], axis=-1) for i in range(3)], axis=1)
        step = np.zeros_like(theta)
        step[active] = -np.linalg.solve(jac[active], resid[active][..., None])[..., 0]
        theta = theta + step
    det, legs = _wrench_det(K, q, n, theta)
    return theta, status, iters, q.T.reshape(n, 3, 6), det, _where_ok(status == OK, legs)


def _fk_joint_numpy(K3: np.ndarray, sliders: np.ndarray, guess: np.ndarray, max_iter: int):
    """numpy twin of :func:`_fk_joint_numba`: Newton on the 18 loop equations of a pose.

    The same operations in the same order, vectorised over the poses still iterating, so
    that small batches (which skip numba, issue 13) get the numba backend's results.
    Returns theta (N, 3) (the guess where not OK), status, iters, q (N, 3, 6) (NaN where
    not OK), det (N,) (the sign of det(dL/dtheta)), the legs (N, 3, 6) of
    :func:`_wrench_det` (NaN where not OK); NOT_CONVERGED poses are for the caller to
    retry with :func:`_fk_numpy`.
    """
    n = sliders.shape[0]
    K = leg_constants_batch(K3, n)
    target = sliders.reshape(-1)
    theta = guess.copy()
    status = np.full(n, NOT_CONVERGED, dtype=np.int64)
    iters = np.zeros(n, dtype=np.int64)
    *q0, disc = ideal_start(K, _leg_rotations(theta))
    q = np.array(q0)                                            # (6, 3N)
    reach = (np.asarray(disc).reshape(n, 3) > 0.0).all(axis=1)
    status[~reach] = UNREACHABLE
    active = reach.copy()
    legs = np.arange(3)
    for it in range(max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        cols = (3 * idx[:, None] + legs).ravel()
        k, qi, th = K[:, cols], q[:, cols], theta[idx]
        rp = _leg_rotations(th)
        e = tuple(tuple(np.repeat(x, 3) for x in row)
                  for row in euler_rates(th[:, 0], th[:, 1], th[:, 2]))
        origins, rots, p_end, r_end = leg_frames(k, *qi)
        dp, do = loop_residual(k, p_end, r_end, rp)
        a, b, c, d = joint_blocks(origins, rots, p_end)
        f = factor_joint_jacobian(a, b, c, d)        # shared by the wrench and the step
        yp, yo = wrench_factored(f, b)
        tgt = target[cols]
        closed = ((dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2] < TOL_POSITION_MM**2)
                  & (do[0] * do[0] + do[1] * do[1] + do[2] * do[2] < TOL_ORIENTATION_RAD**2)
                  & (np.abs(qi[0] - tgt) < TOL_SLIDER_MM)).reshape(-1, 3).all(axis=1)
        status[idx[closed]] = OK
        iters[idx[closed]] = it
        active[idx[closed]] = False
        go = ~closed
        if it == max_iter or not go.any():
            break
        row = dl_row(yo, e)
        rhs = (tgt - qi[0] + yp[0] * dp[0] + yp[1] * dp[1] + yp[2] * dp[2]
               + yo[0] * do[0] + yo[1] * do[1] + yo[2] * do[2])
        A = np.stack(row, axis=-1).reshape(-1, 3, 3)            # (pose, leg, m)
        dth = np.linalg.solve(A, rhs.reshape(-1, 3)[..., None])[..., 0]
        dt = np.repeat(dth, 3, axis=0)                          # per column
        w = [e[0][j] * dt[:, 0] + e[1][j] * dt[:, 1] + e[2][j] * dt[:, 2] for j in range(3)]
        step = solve_factored(f, b, dp, (do[0] - w[0], do[1] - w[1], do[2] - w[2]))
        gc = np.repeat(go, 3)
        q[:, cols[gc]] = qi[:, gc] + np.array(step)[:, gc]
        theta[idx[go]] = th[go] + dth[go]
    ok = status == OK
    # |beta| < 90 deg always (SPEC §2); then the working branch of every leg.
    status[ok & (np.abs(theta[:, 1]) >= 0.5 * np.pi)] = NOT_CONVERGED
    ok = status == OK
    branch = ((np.sin(q[2]) >= 0.0) | (np.sin(q[4]) <= 0.0)).reshape(n, 3).any(axis=1)
    status[ok & branch] = WRONG_BRANCH
    ok = status == OK
    theta = np.where(ok[:, None], theta, guess)
    det, legs = _wrench_det(K, q, n, theta)
    q = np.where(np.repeat(ok, 3)[None, :], q, np.nan)
    return theta, status, iters, q.T.reshape(n, 3, 6), det, _where_ok(ok, legs)


def _where_ok(ok: np.ndarray, legs: np.ndarray) -> np.ndarray:
    # the legs (N, 3, 6) where the pose is OK, NaN elsewhere (as the numba kernels)
    return np.where(ok[:, None, None], legs, np.nan)
