"""Compiled twin of the per-pose joint-usage pass of :mod:`hipcal.limits` (numba).

For large batches (``hipcal ik`` on 10^5-10^6 poses) the numpy pass spends its time
in temporaries and in one LAPACK call per pose for the condition number; this loop
computes the same quantities per (pose, leg) from the :mod:`hipcal.chain` kernels
with no temporaries: the S-joint rotation, the U-joint deflection, the reach margin
and 1/cond(dL/dtheta) (SPEC §5; definitions in :mod:`hipcal.limits`). The singular
values come in closed form: sigma_max from the largest eigenvalue of J^T J,
sigma_min = |det J| / (sigma_1 sigma_2) with sigma_1 sigma_2 the largest singular
value of the cofactor matrix (:func:`inverse_condition_3x3`), and by one-sided Jacobi
where two singular values nearly coincide (the closed form lost 3e-9 there): equal to
the SVD to ~1e-12 x cond(J), i.e. to 1e-12 relative for any conditioning a machine is
allowed (tests/test_limits.py checks the twins).

Imported only for large batches, so that small commands never load numba. The
chain.py kernels compiled in are part of the cache's key (``depends``).
"""

from __future__ import annotations

import math

import numpy as np

from hipcal import jit
from hipcal.chain import (
    K_FRAME0_ORIGIN,
    K_LEVER,
    K_PLATFORM_CENTRE,
    K_S_JOINT,
    atan2,
    dl_row,
    euler_matrix_cs,
    euler_rates_cs,
    joint_blocks,
    leg_frames,
    lever_direction,
    slider_wrench,
)

__all__ = ["leg_usage", "inverse_condition_3x3", "jacobi_inverse_condition"]

_B0 = K_FRAME0_ORIGIN.start
_OP = K_PLATFORM_CENTRE.start
_SL = K_S_JOINT.start
_D3 = K_LEVER


# numba is imported, and the chain kernels registered with it, at the first call
# (hipcal.jit), as for hipcal.kinematics.
_njit = jit.Kernels(globals(), depends=("hipcal.chain",), cache=True, nogil=True,
                    error_model="numpy")


@_njit
def _angle(u0, u1, u2, v0, v1, v2):  # pragma: no cover - compiled
    # 2 atan2(|u - v|, |u + v|): accurate at small angles (limits._angle_between)
    d = math.sqrt((u0 - v0) ** 2 + (u1 - v1) ** 2 + (u2 - v2) ** 2)
    s = math.sqrt((u0 + v0) ** 2 + (u1 + v1) ** 2 + (u2 + v2) ** 2)
    return 2.0 * atan2(d, s)


#: Largest |r| (the cosine of 3 phi in Smith's formula) at which the closed form is used:
#: beyond it two eigenvalues are nearly equal (relative gap below ~3e-3), where acos
#: turns the rounding of r into ~sqrt(eps) of the angle (3e-9 relative error seen); the
#: error is 2 eps / sqrt(1 - r^2) relative, below 1e-13 up to this bound.
_SMITH_R_MAX = 1.0 - 1e-5


#: Largest sigma_1 / sigma_2 (squared: lambda_1 / lambda_2) at which the middle eigenvalue
#: of J^T J, 3 q - lambda_1 - lambda_3, is used: its rounding is ~eps lambda_1, relative
#: ~eps x this ratio (2e-14 at 100).
_MIDDLE_RATIO_MAX = 100.0


@_njit
def _top_eigenvalues(a00, a11, a22, a01, a02, a12):  # pragma: no cover - compiled
    """The two largest eigenvalues of a symmetric 3x3 matrix, closed form (Smith 1961),
    and whether they are accurate to ~1e-13 of the largest (not where two eigenvalues
    nearly coincide: _SMITH_R_MAX)."""
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    if p2 <= 0.0:
        return q, q, True                         # a multiple of the identity
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = (a00 - q) / p, (a11 - q) / p, (a22 - q) / p
    b01, b02, b12 = a01 / p, a02 / p, a12 / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
               + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, r))
    phi = math.acos(r) / 3.0
    top = q + 2.0 * p * math.cos(phi)
    low = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    return top, 3.0 * q - top - low, abs(r) <= _SMITH_R_MAX


@_njit
def _top_singular_squared(m):  # pragma: no cover - compiled
    """sigma_1(m)^2 and sigma_2(m)^2: the two largest eigenvalues of m^T m (and whether
    they are accurate, :func:`_top_eigenvalues`)."""
    return _top_eigenvalues(
        m[0][0] * m[0][0] + m[1][0] * m[1][0] + m[2][0] * m[2][0],
        m[0][1] * m[0][1] + m[1][1] * m[1][1] + m[2][1] * m[2][1],
        m[0][2] * m[0][2] + m[1][2] * m[1][2] + m[2][2] * m[2][2],
        m[0][0] * m[0][1] + m[1][0] * m[1][1] + m[2][0] * m[2][1],
        m[0][0] * m[0][2] + m[1][0] * m[1][2] + m[2][0] * m[2][2],
        m[0][1] * m[0][2] + m[1][1] * m[1][2] + m[2][1] * m[2][2])


@_njit
def _jacobi_rotation(c0, c1):  # pragma: no cover - compiled
    """Columns c0, c1 turned in their plane to be orthogonal (one-sided Jacobi), and
    whether they were not orthogonal to rounding already."""
    a = c0[0] * c0[0] + c0[1] * c0[1] + c0[2] * c0[2]
    b = c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2]
    g = c0[0] * c1[0] + c0[1] * c1[1] + c0[2] * c1[2]
    if not abs(g) > 2e-16 * math.sqrt(a * b):
        return c0, c1, False
    z = (b - a) / (2.0 * g)
    t = math.copysign(1.0, z) / (abs(z) + math.sqrt(1.0 + z * z))
    cs = 1.0 / math.sqrt(1.0 + t * t)
    sn = cs * t
    return ((cs * c0[0] - sn * c1[0], cs * c0[1] - sn * c1[1], cs * c0[2] - sn * c1[2]),
            (sn * c0[0] + cs * c1[0], sn * c0[1] + cs * c1[1], sn * c0[2] + cs * c1[2]), True)


@_njit
def jacobi_inverse_condition(j):  # pragma: no cover - compiled
    """sigma_min / sigma_max of a 3x3 matrix by one-sided Jacobi (Demmel and Veselic
    1992): the columns are rotated until orthogonal, their norms are the singular
    values, each to a few ulp whatever their spacing. ~2x the closed form's time:
    :func:`inverse_condition_3x3` uses it only where two singular values nearly
    coincide."""
    c0 = (j[0, 0], j[1, 0], j[2, 0])
    c1 = (j[0, 1], j[1, 1], j[2, 1])
    c2 = (j[0, 2], j[1, 2], j[2, 2])
    for _ in range(30):                  # quadratic convergence: ~4 sweeps
        c0, c1, m0 = _jacobi_rotation(c0, c1)
        c0, c2, m1 = _jacobi_rotation(c0, c2)
        c1, c2, m2 = _jacobi_rotation(c1, c2)
        if not (m0 or m1 or m2):
            break
    s0 = math.sqrt(c0[0] * c0[0] + c0[1] * c0[1] + c0[2] * c0[2])
    s1 = math.sqrt(c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2])
    s2 = math.sqrt(c2[0] * c2[0] + c2[1] * c2[1] + c2[2] * c2[2])
    hi = max(s0, s1, s2)
    return min(s0, s1, s2) / hi if hi > 0.0 else 0.0


@_njit
def inverse_condition_3x3(j):  # pragma: no cover - compiled
    """sigma_min / sigma_max of a 3x3 matrix ``j`` (0 for a singular one).

    sigma_min = |det j| / (sigma_1 sigma_2). Where sigma_1 / sigma_2 <= 10 (every
    workspace pose: cond(dL/dtheta) is 1.1-3.9 along the gait) sigma_2 comes from the
    same closed form as sigma_1, accurate there; else sigma_1 sigma_2 is the largest
    singular value of the cofactor matrix of j: only largest eigenvalues and a
    determinant are taken, each accurate to rounding, where the small eigenvalues of
    j^T j would lose digits to cancellation. Where two singular values nearly coincide
    (of j or of its cofactor matrix) Smith's formula loses digits instead: then by
    :func:`jacobi_inverse_condition`.
    """
    r0 = (j[0, 0], j[0, 1], j[0, 2])
    r1 = (j[1, 0], j[1, 1], j[1, 2])
    r2 = (j[2, 0], j[2, 1], j[2, 2])
    s1, s2, ok1 = _top_singular_squared((r0, r1, r2))
    if not s1 > 0.0:
        return 0.0
    # cofactor rows: c_i = r_(i+1) x r_(i+2)
    c0 = (r1[1] * r2[2] - r1[2] * r2[1], r1[2] * r2[0] - r1[0] * r2[2],
          r1[0] * r2[1] - r1[1] * r2[0])
    c1 = (r2[1] * r0[2] - r2[2] * r0[1], r2[2] * r0[0] - r2[0] * r0[2],
          r2[0] * r0[1] - r2[1] * r0[0])
    c2 = (r0[1] * r1[2] - r0[2] * r1[1], r0[2] * r1[0] - r0[0] * r1[2],
          r0[0] * r1[1] - r0[1] * r1[0])
    det = r0[0] * c0[0] + r0[1] * c0[1] + r0[2] * c0[2]
    if ok1 and s2 * _MIDDLE_RATIO_MAX >= s1:
        # sigma_3 / sigma_1 = |det| / (sigma_1^2 sigma_2): one closed form (workspace poses)
        return abs(det) / (s1 * math.sqrt(s2))
    s12, _, ok2 = _top_singular_squared((c0, c1, c2))
    if not s12 > 0.0:
        return 0.0
    if not (ok1 and ok2):
        return jacobi_inverse_condition(j)
    return abs(det) / math.sqrt(s1 * s12)


@_njit
def leg_usage(K3, att, q, leg_ok, sock, neutral, legs, s_angle, u_defl, theta1, theta2, reach,
              inv_cond, col):  # pragma: no cover - compiled
    """Fill columns ``col..col+2`` of s_angle, u_defl, theta1, theta2, reach (N, W) and
    column ``col // 3`` of inv_cond (N, W / 3) for joint values q (N, 3, 6) at attitudes
    att (N, 3) rad; ``leg_ok`` (N, 3) marks the legs with joint values.

    ``legs`` (N, 3, 6), or (0, 3, 6) for none: per leg the row of dL/dtheta and the lever
    direction at q, as the IK and FK kernels give them (``IKResult.legs``); a pose whose
    legs are given (finite) skips the leg chain, the others have it evaluated here.
    One pass per pose, written where the check reads it (both platforms of a check side
    by side, ``col`` = 3 (j - 1)), no temporaries. Failed legs get NaN angles; a pose
    with a failed leg NaN conditioning, a pose whose joint Jacobian is singular
    (non-finite dL/dtheta) conditioning 0.
    """
    jac = np.empty((3, 3))
    c3 = col // 3
    given = legs.shape[0] > 0
    for n in range(att.shape[0]):
        a, b, g = att[n, 0], att[n, 1], att[n, 2]
        cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
        r = euler_matrix_cs(math.cos(a), math.sin(a), cb, sb, cg, sg)
        e = euler_rates_cs(cb, sb, cg, sg)
        pose_ok = True
        finite = True
        known = given and math.isfinite(legs[n, 0, 0] + legs[n, 1, 0] + legs[n, 2, 0])
        for i in range(3):
            k = K3[i]
            c = col + i
            # reach: the S centre placed by the platform pose (defined for every leg)
            sx = k[_OP] + r[0] * k[_SL] + r[1] * k[_SL + 1] + r[2] * k[_SL + 2]
            sy = k[_OP + 1] + r[3] * k[_SL] + r[4] * k[_SL + 1] + r[5] * k[_SL + 2]
            reach[n, c] = k[_D3] - math.hypot(sx - k[_B0], sy - k[_B0 + 1])
            if not leg_ok[n, i]:
                pose_ok = False
                s_angle[n, c] = np.nan
                u_defl[n, c] = np.nan
                theta1[n, c] = np.nan
                theta2[n, c] = np.nan
                continue
            theta1[n, c] = q[n, i, 1]
            theta2[n, c] = q[n, i, 2]
            if known:
                v0, v1, v2 = legs[n, i, 3], legs[n, i, 4], legs[n, i, 5]
                for m in range(3):
                    jac[i, m] = legs[n, i, m]
            else:
                origins, rots, p_end, _ = leg_frames(k, q[n, i, 0], q[n, i, 1], q[n, i, 2],
                                                     q[n, i, 3], q[n, i, 4], q[n, i, 5])
                v0, v1, v2 = lever_direction(origins[0], origins[6])
                if pose_ok:
                    bl_a, bl_b, bl_c, bl_d = joint_blocks(origins, rots, p_end)
                    _, yo = slider_wrench(bl_a, bl_b, bl_c, bl_d)
                    jac[i, 0], jac[i, 1], jac[i, 2] = dl_row(yo, e)
            # lever S -> U in platform coordinates: -R^T v
            w0 = -(r[0] * v0 + r[3] * v1 + r[6] * v2)
            w1 = -(r[1] * v0 + r[4] * v1 + r[7] * v2)
            w2 = -(r[2] * v0 + r[5] * v1 + r[8] * v2)
            s_angle[n, c] = _angle(w0, w1, w2, sock[i, 0], sock[i, 1], sock[i, 2])
            u_defl[n, c] = _angle(v0, v1, v2, neutral[i, 0], neutral[i, 1], neutral[i, 2])
            if pose_ok:
                for m in range(3):
                    if not math.isfinite(jac[i, m]):
                        finite = False
        if not pose_ok:
            inv_cond[n, c3] = np.nan
        elif not finite:
            inv_cond[n, c3] = 0.0
        else:
            inv_cond[n, c3] = inverse_condition_3x3(jac)
