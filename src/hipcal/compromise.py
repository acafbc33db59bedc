"""Exact second derivatives of the ``--platform both`` compromise (SPEC §5, §7.6).

The two platforms share the three module inputs. Per pose the both-commands c
minimise psi_1(c) + psi_2(c) with psi_j(s) = |log(R_desired^T R(Theta_j(s)))|^2 / 2,
Theta_j the forward kinematics of platform j (SPEC §5) at slider input s.
:func:`hipcal.compensate.solve_both` finds c by Newton's method with the exact
Hessians H_j = d^2 psi_j/ds^2 of this module, and the slider shims of
:mod:`hipcal.adjust` (issue 14) take the derivative *through* the compromise
from them (the implicit function theorem).

H_j needs d^2 L/dtheta^2 of every leg, which :mod:`hipcal.kinematics` does not
provide: :func:`slider_hessians` computes it from the leg chain by differentiating
the closure velocity equation once more; :func:`platform_terms` assembles psi_j's
gradient, Hessian and Gauss-Newton part in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hipcal.chain import N_CONST, euler_rates, joint_blocks, leg_constants, leg_frames
from hipcal.kinematics import check_attitudes, inverse_kinematics
from hipcal.machine import Machine
from hipcal.params import ErrorParameters
from hipcal.transforms import body_rates, matrices_from_euler, rotation_log

__all__ = ["slider_hessians", "rotation_cost_derivatives", "PlatformTerms", "platform_terms"]


# ----------------------------------------------------------------------------------------
# kinematics: exact second derivatives (SPEC §5 goes to first order)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b along the last axis (broadcasting; cheaper than np.cross on small rows)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _euler_rate_derivatives(att: np.ndarray) -> np.ndarray:
    """dE/dtheta_c of the Euler-rate matrix E (base frame), shape (M, 3 c, 3 xyz, 3 col)."""
    b, g = att[:, 1], att[:, 2]
    cb, sb, cg, sg = np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    out = np.zeros((att.shape[0], 3, 3, 3))
    # E columns: (cg cb, sg cb, -sb), (-sg, cg, 0), (0, 0, 1)
    out[:, 1, :, 0] = np.stack([-cg * sb, -sg * sb, -cb], axis=-1)
    out[:, 2, :, 0] = np.stack([-sg * cb, cg * cb, np.zeros_like(b)], axis=-1)
    out[:, 2, :, 1] = np.stack([-cg, -sg, np.zeros_like(b)], axis=-1)
    return out


def _euler_rate_matrix(att: np.ndarray) -> np.ndarray:
    """E(theta), shape (M, 3 xyz, 3 angle): omega = E thetadot (base frame)."""
    return np.stack([np.stack(c, axis=-1) for c in euler_rates(att[:, 0], att[:, 1],
                                                              att[:, 2])], axis=-1)


def slider_hessians(machine: Machine, errors: ErrorParameters, attitudes: np.ndarray,
                     platform: int) -> tuple[np.ndarray, np.ndarray]:
    """dL/dtheta and d^2 L/dtheta^2 of each leg of ``platform`` at ``attitudes``.

    Along a constrained motion theta(t) = theta + t v the chain end follows the
    platform: J(q) qdot = (0, E(theta) v) (the end point is the fixed platform
    centre; J the hybrid Jacobian of :func:`hipcal.chain.joint_blocks`, exact at
    any q). Differentiated once more: J qddot = (0, Edot v) - Jdot qdot, so
    L'' = y . ((0, Edot v) - Jdot qdot) with y the slider wrench (first row of
    J^-1). A revolute column (z_k x (p - o_k), z_k) changes through
    zdot_k = omega_k x z_k and the velocity odot_k of its origin (omega_k, odot_k:
    the motion of the link before joint k, from the earlier joints' rates). The
    Hessian follows by polarisation of this quadratic form in v.

    Returns
    -------
    dl_dtheta : ndarray, shape (N, 3, 3)
        [pose, leg, angle], mm/rad.
    d2l_dtheta2 : ndarray, shape (N, 3, 3, 3)
        [pose, leg, angle, angle], mm/rad^2.
    """
    att = check_attitudes(attitudes)
    ik = inverse_kinematics(machine, errors, att, platform=platform)
    ik.raise_on_failure()
    n = att.shape[0]
    m = 3 * n
    K = np.repeat(leg_constants(machine, errors, platform)[None], n, axis=0).reshape(
        m, N_CONST).T
    origins, rots, p_end, _ = leg_frames(K, *ik.q.reshape(m, 6).T)
    blk = joint_blocks(origins, rots, p_end)       # [[A, B], [C, D]] by columns
    jac = np.zeros((m, 6, 6))
    for k in range(3):
        for block, rows, col in ((0, slice(0, 3), k), (1, slice(0, 3), 3 + k),
                                 (2, slice(3, 6), k), (3, slice(3, 6), 3 + k)):
            jac[:, rows, col] = np.stack(np.broadcast_arrays(*blk[block][k]), axis=-1)
    y = np.linalg.solve(np.swapaxes(jac, 1, 2), np.broadcast_to(np.eye(6)[0], (m, 6))[
        ..., None])[..., 0]                                  # (m, 6): J^T y = e_1
    # Revolute joints t1, t2, t4, t5, t6: axis z of frames 0, 1, 3, 4, 5 at their origins.
    frames = (0, 1, 3, 4, 5)
    z = [np.stack([rots[f][k] for k in (2, 5, 8)], axis=-1) for f in frames]
    o = [np.stack(np.broadcast_arrays(*origins[f]), axis=-1) for f in frames]
    p = np.stack(p_end, axis=-1)
    ez = np.broadcast_to([0.0, 0.0, 1.0], (m, 3))
    att_m = np.repeat(att, 3, axis=0)
    e = _euler_rate_matrix(att_m)
    de = _euler_rate_derivatives(att_m)

    # Velocity of origin o_k per unit rate of an earlier revolute j: z_j x (o_k - o_j).
    lever = {(j, k): _cross(z[j], o[k] - o[j]) for k in range(5) for j in range(k)}
    # Directions v: e_1, e_2, e_3 (diagonal) and e_a + e_b (polarisation), (6, 3).
    pairs = ((0, 1), (0, 2), (1, 2))
    eye = np.eye(3)
    v = np.concatenate([eye, [eye[a] + eye[b] for a, b in pairs]])
    w = np.einsum("mxa,va->vmx", e, v)                         # angular velocity E v
    qd = np.linalg.solve(jac[None], np.concatenate([np.zeros_like(w), w], axis=-1)[
        ..., None])[..., 0]                                    # (6, m, 6) joint rates
    pdot = np.einsum("mak,vmk->vma", jac[:, :3], qd)           # 0 on the constrained motion
    rhs = np.zeros_like(qd)
    rhs[..., 3:] = np.einsum("mcxk,vc,vk->vmx", de, v, v)      # (sum_c v_c dE/dtheta_c) v
    omega = np.zeros_like(w)
    for k in range(5):
        odot = qd[..., :1] * ez + sum(qd[..., 1 + j, None] * lever[j, k] for j in range(k))
        zdot = _cross(omega, z[k])
        vdot = _cross(zdot, p - o[k]) + _cross(z[k], pdot - odot)
        rhs[..., :3] -= qd[..., 1 + k, None] * vdot
        rhs[..., 3:] -= qd[..., 1 + k, None] * zdot
        omega = omega + qd[..., 1 + k, None] * z[k]
    quad = np.einsum("mk,vmk->vm", y, rhs)                     # d^2 L/dt^2 along each v
    hess = np.zeros((m, 3, 3))
    for i in range(3):
        hess[:, i, i] = quad[i]
    for k, (a, b) in enumerate(pairs):
        hess[:, a, b] = hess[:, b, a] = 0.5 * (quad[3 + k] - quad[a] - quad[b])
    dl_dtheta = np.einsum("mk,mka->ma", y[:, 3:], e).reshape(n, 3, 3)
    return dl_dtheta, hess.reshape(n, 3, 3, 3)


def _skew(v: np.ndarray) -> np.ndarray:
    """[v]x of vectors (M, 3): (M, 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def _inverse_right_jacobian(rho: np.ndarray) -> np.ndarray:
    """J_r^-1(rho) of SO(3), (M, 3, 3): log(exp(rho) exp(d)) = rho + J_r^-1 d + O(d^2)."""
    phi = np.linalg.norm(rho, axis=-1)
    small = phi < 1e-4
    ps = np.where(small, 1.0, phi)
    coef = np.where(small, 1.0 / 12.0 + phi ** 2 / 720.0,
                    1.0 / ps ** 2 - (1.0 + np.cos(ps)) / (2.0 * ps * np.sin(ps)))
    s = _skew(rho)
    return np.eye(3) + 0.5 * s + coef[:, None, None] * (s @ s)


def rotation_cost_derivatives(desired: np.ndarray, reached: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (M, 3) and Hessian (M, 3, 3) of |log(R_d^T R(theta))|^2 / 2 in theta.

    With rho the log and B = R^T E (body rates): gradient B^T rho (J_r^-T rho = rho);
    Hessian B^T J_r^-1(rho) B + [rho . dB/dtheta_c e_b]_bc, dB/dtheta_c =
    R^T (dE/dtheta_c - [E e_c]x E).
    """
    rho = rotation_log(desired, reached)
    b = body_rates(reached)
    grad = np.einsum("mab,ma->mb", b, rho)
    e = _euler_rate_matrix(reached)
    de = _euler_rate_derivatives(reached)
    rot = matrices_from_euler(reached)
    db = np.einsum("mxa,mcxk->mcak", rot,
                   de - np.einsum("mcxy,myk->mcxk", _skew(np.swapaxes(e, 1, 2)), e))
    hess = (np.einsum("mab,mac,mcd->mbd", b, _inverse_right_jacobian(rho), b)
            + np.einsum("ma,mcab->mbc", rho, db))
    return grad, 0.5 * (hess + np.swapaxes(hess, 1, 2))


@dataclass(frozen=True)
class PlatformTerms:
    """Derivatives of psi_j(s) = |log(R_d^T R(Theta_j(s)))|^2 / 2 in the slider input s.

    Attributes
    ----------
    theta_prime : ndarray, shape (N, 3, 3)
        dTheta_j/ds = (dL/dtheta)^-1, rad/mm.
    grad : ndarray, shape (N, 3)
        dpsi_j/ds, rad^2/mm.
    hess : ndarray, shape (N, 3, 3)
        d^2 psi_j/ds^2, exact (with the second derivatives of the kinematics), rad^2/mm^2.
    gauss_newton : ndarray, shape (N, 3, 3)
        Its Gauss-Newton part (B Theta')^T (B Theta'), positive semi-definite.
    """

    theta_prime: np.ndarray
    grad: np.ndarray
    hess: np.ndarray
    gauss_newton: np.ndarray


def platform_terms(machine: Machine, errors: ErrorParameters, desired: np.ndarray,
                   reached: np.ndarray, platform: int) -> PlatformTerms:
    """psi_j's derivatives in s at the attitude ``reached`` (N, 3) rad of ``platform``.

    d^2 Theta/ds^2 = -Theta' [d^2 L/dtheta^2](Theta', Theta') (from L(Theta(s)) = s),
    so H = Theta'^T (d^2 phi/dtheta^2 - sum_i lambda_i d^2 L_i/dtheta^2) Theta' with
    lambda = Theta'^T dphi/dtheta = dpsi/ds.
    """
    dl, d2l = slider_hessians(machine, errors, reached, platform)
    tp = np.linalg.inv(dl)
    grad, h_phi = rotation_cost_derivatives(desired, reached)
    lam = np.einsum("nai,na->ni", tp, grad)                      # = dpsi/ds
    inner = h_phi - np.einsum("ni,niab->nab", lam, d2l)
    hess = np.einsum("nam,nab,nbk->nmk", tp, inner, tp)
    g = body_rates(reached) @ tp
    return PlatformTerms(tp, lam, 0.5 * (hess + np.swapaxes(hess, 1, 2)),
                         np.einsum("nam,nak->nmk", g, g))
