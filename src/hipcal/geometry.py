"""Leg geometry at joint solutions: joint centres, levers, slider wrench, reach (SPEC §3, §5).

One evaluation of the three leg chains of a platform at N poses, vectorised
over all (pose, leg) pairs, shared by the IK Jacobians
(:func:`hipcal.kinematics.ik_jacobians`), the joint-usage checks
(:mod:`hipcal.limits`) and the machine drawings (:mod:`hipcal.drawing`).
The joint values come from the caller (the IK of :mod:`hipcal.kinematics`),
so this module sits below kinematics. Lengths in mm, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from hipcal.chain import (
    K_FRAME0_ORIGIN,
    K_LEVER,
    K_PLATFORM_CENTRE,
    K_S_JOINT,
    joint_blocks,
    leg_constants,
    leg_constants_batch,
    leg_frames,
    slider_wrench,
)
from hipcal.errors import InputError
from hipcal.machine import Machine
from hipcal.names import LEG_PARAMETERS
from hipcal.params import ErrorParameters
from hipcal.transforms import euler_rate_matrices, matrices_from_euler

__all__ = ["LegGeometry", "leg_geometry", "dl_deps"]


#: Poses per pass of the numpy chain: its ~100 temporaries of 3 x block doubles stay in
#: the CPU cache (2-3x faster than one pass over 10^5 poses, the same numbers).
BLOCK = 4096


@dataclass(frozen=True, eq=False)
class LegGeometry:
    """The legs of one platform at N poses (:func:`leg_geometry`).

    Arrays are (N, 3 legs, ...); NaN where the joint values are NaN (a failed leg),
    except ``rotations`` and ``reach``, which depend on the attitude only. Joint
    centres, levers and the slider wrench are computed together on first use, in
    blocks of :data:`BLOCK` poses; ``dl_dtheta`` from them.

    Attributes
    ----------
    platform : int
        1 or 2.
    attitudes : ndarray, shape (N, 3)
        Platform attitudes (alpha, beta, gamma), rad.
    q : ndarray, shape (N, 3, 6)
        Joint values per leg (L mm, t1, t2, t4, t5, t6 rad).
    rotations : ndarray, shape (N, 3, 3)
        Platform rotation matrices R = Rz(gamma) Ry(beta) Rx(alpha).
    u_centres, s_centres : ndarray, shape (N, 3, 3)
        U-joint (chain frame 0) and S-joint (frame 6) centres, base frame, mm.
    levers : ndarray, shape (N, 3, 3)
        Lever directions, unit vectors from the U-joint to the S-joint centre,
        base frame.
    wrench_position, wrench_orientation : ndarray, shape (N, 3, 3)
        The slider wrench y = (y_p, y_o), first row of J_q^-1 (SPEC §5): a loop
        residual (v_p, v_o) moves the slider by -(y_p . v_p + y_o . v_o).
    dl_dtheta : ndarray, shape (N, 3, 3)
        d(slider i)/d(alpha, beta, gamma), mm/rad.
    reach : ndarray, shape (N, 3)
        Lever reach margin: lever length minus the horizontal distance from the
        U-joint column to the S-joint centre placed by the platform pose, mm
        (negative: the leg cannot close). Defined for every leg.
    """

    platform: int
    attitudes: np.ndarray
    q: np.ndarray
    rotations: np.ndarray
    reach: np.ndarray
    _constants: np.ndarray = field(repr=False)      # leg_constants, (3, N_CONST)

    def __len__(self) -> int:
        return int(self.attitudes.shape[0])

    @cached_property
    def _chain(self) -> tuple:
        # The chain frames as the kernels return them, columns ordered (pose, leg):
        # dl_deps starts from them without restacking all seven frames.
        return _frames(self._constants, self.q)

    @cached_property
    def _points(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """U centres, S centres, y_p, y_o, each (N, 3, 3)."""
        n = len(self)
        if "_chain" in self.__dict__ or n <= BLOCK:
            return _points_of(self._chain, n)
        parts = [_points_of(_frames(self._constants, self.q[k:k + BLOCK]),
                            min(BLOCK, n - k)) for k in range(0, n, BLOCK)]
        return tuple(np.concatenate([p[c] for p in parts]) for c in range(4))

    @property
    def u_centres(self) -> np.ndarray:
        return self._points[0]

    @property
    def s_centres(self) -> np.ndarray:
        return self._points[1]

    @cached_property
    def levers(self) -> np.ndarray:
        d = self.s_centres - self.u_centres
        with np.errstate(invalid="ignore", divide="ignore"):
            return d / np.linalg.norm(d, axis=-1, keepdims=True)

    @property
    def wrench_position(self) -> np.ndarray:
        return self._points[2]

    @property
    def wrench_orientation(self) -> np.ndarray:
        return self._points[3]

    @cached_property
    def dl_dtheta(self) -> np.ndarray:
        return np.einsum("nic,nca->nia", self.wrench_orientation,
                         euler_rate_matrices(self.attitudes))


def _frames(K3: np.ndarray, q: np.ndarray) -> tuple:
    """:func:`hipcal.chain.leg_frames` of every (pose, leg) column of joint values q."""
    n = q.shape[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        return leg_frames(leg_constants_batch(K3, n), *q.reshape(n * 3, 6).T)


def _points_of(chain: tuple, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """U centres, S centres and the slider wrench (y_p, y_o) of ``n`` poses' chains."""
    origins, rots, p_end, _ = chain
    with np.errstate(invalid="ignore", divide="ignore"):
        yp, yo = slider_wrench(*joint_blocks(origins, rots, p_end))
    # (3, M) as the kernels give them, seen as (N, 3, 3): dl_deps sums over this layout.
    return (np.stack(origins[0], axis=-1).reshape(n, 3, 3),
            np.stack(origins[6], axis=-1).reshape(n, 3, 3),
            np.array(yp).T.reshape(n, 3, 3), np.array(yo).T.reshape(n, 3, 3))


def leg_geometry(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                 q: np.ndarray, *, platform: int = 1) -> LegGeometry:
    """Joint centres, levers, slider wrench, dL/dtheta and reach of every leg (SPEC §3, §5).

    The chain kernels over all (pose, leg) pairs, on first use of what needs them.

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters or None
        Error vector (mm, rad); None = nominal.
    attitudes : array-like, shape (N, 3)
        Attitudes of ``platform``, rad.
    q : array-like, shape (N, 3, 6)
        Joint values of its legs at these attitudes (``IKResult.q``); NaN rows
        (failed legs) give NaN geometry.
    platform : int
        1 or 2.

    Returns
    -------
    LegGeometry
    """
    if errors is None:
        errors = ErrorParameters.zeros(machine.n_platforms)
    if platform not in range(1, machine.n_platforms + 1):
        raise InputError(f"platform must be 1..{machine.n_platforms}, got {platform!r}")
    att = np.asarray(attitudes, dtype=float)
    qq = np.asarray(q, dtype=float)
    n = att.shape[0]
    if att.shape != (n, 3) or qq.shape != (n, 3, 6):
        raise ValueError(f"expected attitudes (N, 3) and q (N, 3, 6), got {att.shape} and "
                         f"{qq.shape}")
    K3 = leg_constants(machine, errors, platform)
    rot = matrices_from_euler(att)
    # Reach: S centre from the platform pose (valid even where the IK failed).
    u0 = K3[:, K_FRAME0_ORIGIN]
    s_plat = K3[:, K_PLATFORM_CENTRE][None] + np.einsum("nab,ib->nia", rot, K3[:, K_S_JOINT])
    reach = K3[:, K_LEVER][None] - np.hypot(s_plat[..., 0] - u0[:, 0], s_plat[..., 1] - u0[:, 1])
    return LegGeometry(platform=platform, attitudes=att, q=qq, rotations=rot, reach=reach,
                       _constants=K3)


def dl_deps(machine: Machine, errors: ErrorParameters | None, geometry: LegGeometry
            ) -> np.ndarray:
    """dL/deps of every leg, shape (N, 3, P), from the slider wrench (SPEC §5).

    Each column of dr/deps is an elementary twist of the chain end taken at the
    chain end point p: a translation t gives (t, 0); a rotation about unit axis w
    through point o gives (w x (p - o), w); then dL/deps = -(y_p . v + y_o . w).
    Platform-centre errors move the target, so they enter with a minus sign.
    ``errors`` must be those ``geometry`` was computed with; P = len(errors.names).
    """
    if errors is None:
        errors = ErrorParameters.zeros(machine.n_platforms)
    origins, rots, p_end, r_end = geometry._chain
    n = len(geometry)
    m = 3 * n
    yp = geometry.wrench_position.reshape(m, 3)
    yo = geometry.wrench_orientation.reshape(m, 3)
    names = errors.names
    idx = {name: k for k, name in enumerate(names)}

    def vec(v):
        return np.stack([np.broadcast_to(np.asarray(c, dtype=float), (m,)) for c in v], -1)

    def dot(a, b):
        return np.einsum("ma,ma->m", a, b)

    def rotation(w, o):
        return -(dot(yp, np.cross(w, p - o)) + dot(yo, w))

    p = vec(p_end)
    col = [[vec(r[k::3]) for k in range(3)] for r in rots]   # col[frame][axis] (M, 3)
    r_end_cols = [vec(r_end[k::3]) for k in range(3)]
    leg = np.tile(np.arange(3), n)
    j = geometry.platform
    loc = np.empty((m, len(LEG_PARAMETERS)))
    loc[:, 0] = -yp[:, 2]                                    # dL: along base Z
    loc[:, 1] = -dot(yp, col[2][2])                          # dl: along z_2
    for c in range(3):
        loc[:, 2 + c] = dot(yp, r_end_cols[c])               # dra: along -axes of the end
        loc[:, 5 + c] = -yp[:, c]                            # drb: along base axes
    # db: rotation -z_end about the S centre plus the change of the S-joint offset in
    # platform coordinates, d/d(db) (-ra cos, -ra sin, 0) = (ra sin, -ra cos, 0).
    alpha = np.array(machine.alpha_o) + np.array([errors[f"db_{j}{i + 1}"] for i in range(3)])
    dt = np.stack([machine.ra * np.sin(alpha), -machine.ra * np.cos(alpha), np.zeros(3)], -1)
    w_db = -r_end_cols[2]
    shift = sum(r_end_cols[c] * dt[leg, c][:, None] for c in range(3))
    loc[:, 8] = rotation(w_db, vec(origins[6])) - dot(yp, shift)
    for k in range(1, 6):
        xk = col[k][0]
        loc[:, 8 + k] = -dot(yp, xk)                         # da_k: along x_k
        loc[:, 13 + k] = rotation(xk, vec(origins[k]))       # dal_k: about x_k at o_k
    out = np.zeros((m, len(names)))
    gidx = np.array([[idx[f"{q}_{j}{i + 1}"] for q in LEG_PARAMETERS] for i in range(3)])
    out[np.arange(m)[:, None], gidx[leg]] = loc
    # dd_i: rotation about Z through (drb_x, drb_y) of module i, shared by both sliders.
    drb = np.array([[errors[f"drb_x_{j}{i + 1}"], errors[f"drb_y_{j}{i + 1}"], 0.0]
                    for i in range(3)])
    ez = np.broadcast_to([0.0, 0.0, 1.0], (m, 3))
    dd_idx = np.array([idx[f"dd_{i + 1}"] for i in range(3)])
    out[np.arange(m), dd_idx[leg]] = rotation(ez, drb[leg])
    # Platform centre errors (Eq. 14): platform 2's carry into platform 1.
    carriers = [1, 2] if (j == 1 and machine.n_platforms == 2) else [j]
    for jj in carriers:
        for c, ax in enumerate("XYZ"):
            out[:, idx[f"d{ax}_o{jj}"]] = yp[:, c]
    return out.reshape(n, 3, -1)
