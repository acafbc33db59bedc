"""Joint usage and trajectory checks against the machine's limits (SPEC §2, §10.1).

Before a trajectory is sent to a simulator, every sample is checked against
the limits of the machine file. The quantities and their definitions:

S-joint rotation (leg (j, i))
    The angle between the lever direction -- the unit vector from the S-joint
    centre towards the U-joint centre (chain frame 6 origin to frame 0 origin),
    expressed in the platform frame -- and the platform-fixed socket axis of
    that S joint. The socket axes are ``machine.limits.socket_axes`` (three unit
    vectors in platform coordinates, one per module, the same for both
    platforms) or, when that is ``None``, the lever direction (S -> U, platform
    frame) of the *nominal* machine (the given geometry, all errors zero) at the
    mean attitude of the ``iso14242-paper`` gait: the mean of the law's Euler
    angles over one cycle, (1.5, -4, 3.5) deg, computed, not hard-coded
    (:func:`socket_axes`). Limit: ``machine.s_joint_limit`` (30 deg by default).
U-joint deflection (leg (j, i))
    The angle between the lever direction (U -> S, base frame) and the U
    joint's neutral axis, the nominal lever direction (U -> S, base frame) at
    the same mean gait attitude (:func:`u_neutral_axes`). Limit:
    ``machine.limits.u_joint_limit_deg`` when set, else reported only. The U
    angles theta1, theta2 (joint values ``q[..., 1]``, ``q[..., 2]``, SPEC §3)
    are reported too.
Stroke (module i)
    The module displacement L_i (platform-1 slider position) within
    ``machine.limits.stroke_mm``.
Velocity, acceleration (module i)
    First and second time derivatives of the module displacement curves along
    the trajectory, at the times given (so at the trajectory's frequency):
    :func:`numpy.gradient` with the sample times (second order inside); a
    periodic trajectory (``period_s`` given) wraps around its ends. Limits:
    ``velocity_mm_s`` and ``acceleration_mm_s2`` when set, else reported only.
Conditioning (platform j)
    The reciprocal 2-norm condition number 1/cond(dL/dtheta) of the IK Jacobian
    of the platform (SPEC §5; 1 = isotropic, 0 = singular). Limit:
    ``machine.limits.min_condition_inverse`` (a lower bound).
Reachability (leg (j, i))
    The IK status of each leg (SPEC §5): unreachable, not converged or off the
    working branch is a violation. Its margin is the lever reach margin, the
    lever length minus the horizontal distance from the U-joint column to the
    S-joint centre, in mm (the leg cannot close when it is negative).

Both platforms are checked, since both move: module commands are computed for
platform 1 by IK with the model (or given, e.g. compensated commands), platform
2 sits at the attitude that forward kinematics gives for the same module
displacements (:func:`check_trajectory`).

Everything is vectorised over the samples; :func:`joint_usage` is the kernel
shared with pose planning and takes ~ms for thousands of poses. Each pose's leg
geometry is computed once, from the joint values the IK or FK already found (the
FK of platform 2 is not followed by another IK), in blocks of a few thousand poses
(the numpy pass) or, from :data:`_NUMBA_MIN` poses on, by its compiled twin
(:mod:`hipcal.limits_numba`). Long inputs can be checked in blocks and the results
joined (:func:`check_poses` with ``sample_offset``, :func:`combine_checks`): the
result types and the table are in :mod:`hipcal.margins`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hipcal.chain import leg_constants
from hipcal.errors import InputError
from hipcal.geometry import LegGeometry, leg_geometry
from hipcal.kinematics import (
    NOT_CONVERGED,
    OK,
    STATUS_MESSAGES,
    check_attitudes,
    check_errors,
    forward_kinematics,
    inverse_kinematics,
)
from hipcal.machine import Machine
from hipcal.margins import (
    LIMIT_NAMES,
    CheckResult,
    LimitMargin,
    Violation,
    _legs,
    _row,
    combine_checks,
)
from hipcal.params import ErrorParameters

__all__ = ["JointUsage", "LimitMargin", "Violation", "CheckResult", "mean_gait_attitude",
           "socket_axes", "u_neutral_axes", "joint_usage", "check_trajectory",
           "module_rates", "check_poses", "LIMIT_NAMES", "combine_checks"]

#: Samples of one cycle used to average the gait law for the mean attitude.
_MEAN_SAMPLES = 3600


def mean_gait_attitude(law: str = "iso14242-paper") -> np.ndarray:
    """Mean of the gait law's Euler angles over one cycle, shape (3,), rad.

    For ``iso14242-paper`` this is (1.5, -4, 3.5) deg: the offsets of Eq. 22.
    """
    from hipcal.motion import gait_attitudes

    t = np.arange(_MEAN_SAMPLES) / _MEAN_SAMPLES
    return gait_attitudes(t, law).mean(axis=0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@functools.lru_cache(maxsize=8)
def _nominal_levers(machine: Machine, platform: int) -> tuple[np.ndarray, np.ndarray]:
    """Nominal lever directions at the mean gait attitude: (S->U platform frame, U->S base).

    A memo of a function of the machine alone (arrays read-only): every block of a large
    check asks it (issue 13: 4 ms a block, a gait mean and an IK)."""
    att = mean_gait_attitude()[None]
    errors = ErrorParameters.zeros(machine.n_platforms)
    ik = inverse_kinematics(machine, errors, att, platform=platform)
    if not ik.success:
        n, i, msg = ik.failures()[0]
        raise InputError(f"cannot define the joint axes: at the mean gait attitude "
                         f"(1.5, -4, 3.5) deg, leg {platform}{i}: {msg}")
    geo = leg_geometry(machine, errors, att, ik.q, platform=platform)
    u_to_s = geo.levers[0]                                       # (3 legs, 3) base frame
    s_to_u_plat = -u_to_s @ geo.rotations[0]                     # R^T v, row-wise
    for a in (s_to_u_plat, u_to_s):
        a.setflags(write=False)
    return s_to_u_plat, u_to_s


def socket_axes(machine: Machine) -> np.ndarray:
    """Platform-fixed socket axis of each S joint, shape (3, 3): row i for module i.

    Unit vectors in platform coordinates, the same for both platforms:
    ``machine.limits.socket_axes`` when the machine file gives them, otherwise the
    lever direction (unit vector from the S-joint centre towards the U-joint
    centre, platform frame) of the nominal machine (this geometry, all errors
    zero) at the mean attitude of the ``iso14242-paper`` gait,
    :func:`mean_gait_attitude` = (1.5, -4, 3.5) deg.

    Raises
    ------
    InputError
        The mean gait attitude is unreachable for the nominal machine.
    """
    return _joint_axes(machine, ())[0]


def _joint_axes(machine: Machine, platforms: Sequence[int]
                ) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """:func:`socket_axes` and :func:`u_neutral_axes` of ``platforms``, each IK done once."""
    levers: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def nominal(j: int) -> tuple[np.ndarray, np.ndarray]:
        if j not in levers:
            levers[j] = _nominal_levers(machine, j)
        return levers[j]

    given = machine.limits.socket_axes
    sock = _unit(np.asarray(given, dtype=float)) if given is not None else nominal(1)[0]
    return sock, {j: nominal(j)[1] for j in platforms}


def u_neutral_axes(machine: Machine, platform: int = 1) -> np.ndarray:
    """Neutral axis of each U joint of ``platform``, shape (3, 3), base frame.

    The nominal lever direction (unit vector from the U-joint centre to the
    S-joint centre, base frame) at the mean attitude of the ``iso14242-paper``
    gait; the U-joint deflection is measured from it.
    """
    return _nominal_levers(machine, platform)[1]


@dataclass(frozen=True)
class JointUsage:
    """Joint usage of one platform's legs at a set of attitudes (:func:`joint_usage`).

    All arrays are NaN where the IK of that leg (or, for ``inv_condition``, of any
    leg of the pose) failed. Angles in rad, lengths in mm (library units).

    Attributes
    ----------
    attitudes : ndarray, shape (N, 3)
        Platform attitudes (alpha, beta, gamma), rad.
    s_angle : ndarray, shape (N, 3)
        S-joint rotation per leg: angle between the lever direction (S -> U,
        platform frame) and the socket axis (:func:`socket_axes`), rad.
    u_deflection : ndarray, shape (N, 3)
        U-joint deflection: angle between the lever direction (U -> S, base
        frame) and the U joint's neutral axis (:func:`u_neutral_axes`), rad.
    theta1, theta2 : ndarray, shape (N, 3)
        U-joint angles (q[..., 1], q[..., 2] of SPEC §3), rad.
    modules : ndarray, shape (N, 3)
        Module displacements L1..L3, mm (this platform's slider positions plus
        its slider offset).
    inv_condition : ndarray, shape (N,)
        1 / cond_2(dL/dtheta) per pose.
    status : ndarray of int, shape (N, 3)
        IK status per leg (:data:`hipcal.kinematics.STATUS_MESSAGES`; 0 = OK).
    reach_margin : ndarray, shape (N, 3)
        Lever length minus the horizontal distance from the U-joint column to the
        S-joint centre, mm (negative: the leg cannot close). Defined for all legs.
    platform : int
    """

    attitudes: np.ndarray
    s_angle: np.ndarray
    u_deflection: np.ndarray
    theta1: np.ndarray
    theta2: np.ndarray
    modules: np.ndarray
    inv_condition: np.ndarray
    status: np.ndarray
    reach_margin: np.ndarray
    platform: int

    def __len__(self) -> int:
        return int(self.attitudes.shape[0])


def _rows_finite(a: np.ndarray) -> np.ndarray:
    """Whether every entry of each row (first axis) of ``a`` is finite, shape (N,).

    The sum of a row is finite exactly when its entries are (angles and lengths are far
    from overflow); one contiguous pass, where ``isfinite(a).all(axis=...)`` reduces over
    short axes slowly at 10^6 rows."""
    a = np.asarray(a, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):          # inf - inf is NaN: not finite
        if np.isfinite(a.sum()):             # the usual case, in one pass: all rows finite
            return np.ones(a.shape[0], dtype=bool)
        return np.isfinite(a.reshape(a.shape[0], -1).sum(axis=1))


def _angle_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between unit vectors along the last axis, accurate at small angles."""
    return 2.0 * np.arctan2(np.linalg.norm(u - v, axis=-1), np.linalg.norm(u + v, axis=-1))


def joint_usage(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray, *,
                platform: int = 1, axes: tuple[np.ndarray, np.ndarray] | None = None,
                q: np.ndarray | None = None, modules: np.ndarray | None = None,
                legs: np.ndarray | None = None) -> JointUsage:
    """S-joint rotation, U-joint deflection and angles, stroke, conditioning, IK status.

    Vectorised over poses (IK by :func:`hipcal.kinematics.inverse_kinematics`,
    then the leg frames for all legs at once); thousands of poses take
    milliseconds. Definitions: see the module docstring.

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters or None
        Error vector (mm, rad); None = nominal. The joint axes are always those of
        the nominal machine (:func:`socket_axes`, :func:`u_neutral_axes`).
    attitudes : array-like, shape (N, 3)
        Attitudes of ``platform``, rad.
    platform : int
        1 or 2.
    axes : (socket axes (3, 3), U neutral axes (3, 3)), optional
        Precomputed joint axes (to save their IK in a loop); default computed.
    q, modules : ndarray, shapes (N, 3, 6) and (N, 3), optional
        The joint variables of every leg at ``attitudes`` and the module
        displacements, all finite, when the caller has them (from its IK or FK):
        the IK is then not solved again.
    legs : ndarray, shape (N, 3, 6), optional
        With ``q``: the legs' dL/dtheta rows and lever directions there, as the
        kinematics gives them (``IKResult.legs``, ``FKResult.legs``; NaN where not
        known): the leg chain is not evaluated again for those poses.

    Returns
    -------
    JointUsage
        Failed legs are flagged in ``status`` and hold NaN.
    """
    errors = check_errors(machine, errors)
    att = check_attitudes(attitudes)
    if q is not None:
        q = np.asarray(q, dtype=float)
        status = np.full(q.shape[:2], OK)
        mods = np.asarray(modules, dtype=float)
    else:
        ik = inverse_kinematics(machine, errors, att, platform=platform, jacobian=True)
        q, status, mods, legs = ik.q, ik.leg_status, ik.modules, ik.legs
    if axes is None:
        sock, neutral_of = _joint_axes(machine, (platform,))
        axes = (sock, neutral_of[platform])
    return _usage(machine, errors, att, q, status, mods, platform, axes, legs=legs)


#: Poses per block of the joint-usage pass: the leg geometry and the angles of a block
#: stay in the CPU cache (the numbers do not depend on it: every operation is per pose).
_BLOCK = 4096
#: From this many poses on, the leg geometry comes from its compiled twin (numba).
_NUMBA_MIN = 16384


def _geometry_backend(n: int) -> str:
    """"numba" for a large batch when numba is installed (its import and cache load cost
    more than the numpy pass below :data:`_NUMBA_MIN` poses), else "numpy"."""
    if n < _NUMBA_MIN:
        return "numpy"
    from hipcal import jit

    return "numba" if jit.available() else "numpy"


#: The per-leg arrays of :class:`JointUsage` that :func:`_usage` fills (the check's table
#: reads them side by side for its platforms, :class:`_UsageArrays`).
_LEG_FIELDS = ("s_angle", "u_deflection", "theta1", "theta2", "reach_margin")


class _UsageArrays:
    """The joint usage of ``n_platforms`` platforms side by side: (N, 3 P) per leg quantity
    (platform k in columns 3 k..3 k + 2, as the check's table rows read them) and
    (N, P) conditioning, filled in place by :func:`_usage`."""

    def __init__(self, n: int, n_platforms: int) -> None:
        self.legs = {f: np.empty((n, 3 * n_platforms)) for f in _LEG_FIELDS}
        self.inv_condition = np.empty((n, n_platforms))

    def put(self, k: int, usage: JointUsage) -> None:
        """Copy ``usage`` (computed elsewhere) into platform slot ``k``."""
        for f in _LEG_FIELDS:
            self.legs[f][:, 3 * k:3 * k + 3] = getattr(usage, f)
        self.inv_condition[:, k] = usage.inv_condition


def _usage(machine: Machine, errors: ErrorParameters, att: np.ndarray, q: np.ndarray,
           status: np.ndarray, modules: np.ndarray, platform: int,
           axes: tuple[np.ndarray, np.ndarray], into: _UsageArrays | None = None,
           slot: int = 0, legs: np.ndarray | None = None) -> JointUsage:
    """:func:`joint_usage` of joint values ``q`` (NaN on failed legs) with leg status
    ``status`` (N, 3): the leg geometry once per pose, in blocks of :data:`_BLOCK`.

    ``legs`` (N, 3, 6), optional: the dL/dtheta rows and lever directions at q from the
    kinematics (``IKResult.legs``, ``FKResult.legs``; NaN where not known): the poses
    that have them skip the leg chain. The arrays are written into platform slot
    ``slot`` of ``into`` (default: arrays of their own) and the result holds views of
    them: no copy follows.
    """
    sock, neutral = (np.asarray(a, dtype=float) for a in axes)
    n = att.shape[0]
    if into is None:
        into, slot = _UsageArrays(n, 1), 0
    backend = _geometry_backend(n)
    leg_ok = status == OK
    cols = slice(3 * slot, 3 * slot + 3)
    out = into.legs
    if backend == "numba":
        from hipcal.jit import kernel_array as arg
        from hipcal.limits_numba import leg_usage

        leg_usage(arg(leg_constants(machine, errors, platform)), arg(att), arg(q),
                  np.require(leg_ok, np.bool_, ["C", "W"]), arg(sock), arg(neutral),
                  arg(np.empty((0, 3, 6)) if legs is None else legs), out["s_angle"],
                  out["u_deflection"], out["theta1"], out["theta2"], out["reach_margin"],
                  into.inv_condition, 3 * slot)
    for k in range(0, n if backend == "numpy" else 0, _BLOCK):
        b = slice(k, k + _BLOCK)
        geo = leg_geometry(machine, errors, att[b], q[b], platform=platform)
        ok = leg_ok[b]
        levers, jac = _known_legs(geo, None if legs is None else legs[b])
        with np.errstate(invalid="ignore"):
            s_to_u_plat = -np.einsum("nba,nib->nia", geo.rotations, levers)  # R^T (U - S)
            out["s_angle"][b, cols] = np.where(ok, _angle_between(s_to_u_plat, sock[None]),
                                               np.nan)
            out["u_deflection"][b, cols] = np.where(
                ok, _angle_between(levers, neutral[None]), np.nan)
        out["theta1"][b, cols] = np.where(ok, q[b, :, 1], np.nan)
        out["theta2"][b, cols] = np.where(ok, q[b, :, 2], np.nan)
        out["reach_margin"][b, cols] = geo.reach
        # A singular joint Jacobian gives a non-finite dL/dtheta: that pose is singular.
        pose_ok = ok.all(axis=1)
        good = pose_ok & np.isfinite(jac).all(axis=(1, 2))
        sv = np.linalg.svd(np.where(good[:, None, None], jac, np.eye(3)[None]),
                           compute_uv=False)
        into.inv_condition[b, slot] = np.where(good, sv[:, -1] / sv[:, 0],
                                               np.where(pose_ok, 0.0, np.nan))
    return JointUsage(
        attitudes=att, modules=modules, inv_condition=into.inv_condition[:, slot],
        status=status.copy(), platform=platform,
        **{f: out[f][:, cols] for f in _LEG_FIELDS})


def _known_legs(geo: LegGeometry, legs: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Levers and dL/dtheta (N, 3, 3) each: from ``legs`` (N, 3, 6) where a pose has all
    three (the numba twin's rule), from the leg chain of ``geo`` elsewhere."""
    if legs is None:
        return geo.levers, geo.dl_dtheta
    known = np.isfinite(legs[:, :, 0]).all(axis=1)
    if known.all():
        return legs[..., 3:], legs[..., :3]
    k = known[:, None, None]
    return (np.where(k, legs[..., 3:], geo.levers), np.where(k, legs[..., :3], geo.dl_dtheta))


def module_rates(t_s: np.ndarray, modules: np.ndarray, period_s: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration of the module displacement curves, (N, 3) each.

    :func:`numpy.gradient` against the sample times (second-order accurate,
    uneven spacing allowed), applied twice. With ``period_s`` the curves are
    periodic with that period (e.g. whole gait cycles) and the derivative wraps
    around the ends; otherwise one-sided differences are used at the ends.

    Parameters
    ----------
    t_s : array-like, shape (N,)
        Strictly increasing times, s.
    modules : array-like, shape (N, 3)
        Module displacements, mm.
    period_s : float, optional
        Period of the trajectory, s (> t_s[-1] - t_s[0]).

    Returns
    -------
    velocity : ndarray, shape (N, 3), mm/s
    acceleration : ndarray, shape (N, 3), mm/s^2
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(modules, dtype=float)
    n = t.size
    if n < 2:
        return np.zeros_like(y), np.zeros_like(y)
    if period_s is not None and not period_s > t[-1] - t[0]:
        raise InputError(f"period {period_s} s must exceed the trajectory's duration "
                         f"{t[-1] - t[0]} s")

    def diff(v: np.ndarray) -> np.ndarray:
        if period_s is not None:
            te = np.concatenate([[t[-1] - period_s], t, [t[0] + period_s]])
            ve = np.concatenate([v[-1:], v, v[:1]])
            return np.gradient(ve, te, axis=0)[1:-1]
        return np.gradient(v, t, axis=0, edge_order=2 if n >= 3 else 1)

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        vel = diff(y)       # (times too close for float64: refused by check_trajectory)
        return vel, diff(vel)


def check_trajectory(machine: Machine, errors: ErrorParameters | None, t_s: np.ndarray,
                     attitudes: np.ndarray, *, modules: np.ndarray | None = None,
                     platforms: Sequence[int] | None = None, period_s: float | None = None,
                     reached: np.ndarray | None = None, joints: np.ndarray | None = None,
                     legs: np.ndarray | None = None, sample_offset: int = 0) -> CheckResult:
    """Check every sample of a trajectory against the machine's limits.

    Module commands are the platform-1 IK of ``attitudes`` with the model (or
    ``modules`` when given, e.g. compensated commands); every checked platform is
    then evaluated at the attitude forward kinematics gives for these module
    displacements (platform 1 at ``attitudes`` itself when the commands come from
    its IK). Definitions of every quantity: see the module docstring.

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters or None
        Error vector (mm, rad); None = nominal.
    t_s : array-like, shape (N,)
        Sample times in s at the speed the trajectory will run (the gait
        frequency is in these times); strictly increasing.
    attitudes : array-like, shape (N, 3)
        Desired attitudes, rad (platform 1, or the start guess of the FK of each
        platform when ``modules`` is given).
    modules : array-like, shape (N, 3), optional
        Module displacement commands, mm.
    platforms : sequence of int, optional
        Platforms to check; default all of the machine's.
    period_s : float, optional
        Period of a periodic trajectory (whole gait cycles), s: velocity and
        acceleration wrap around its ends.
    reached : array-like, shape (N, P, 3), optional
        With ``modules``: the attitudes every platform reaches with them (rad, NaN
        where its FK failed), e.g. :attr:`hipcal.compensate.Commands.reached`, so that
        the forward kinematics is not solved again.
    joints : array-like, shape (N, P, 3, 6), optional
        With ``reached``: the joint variables there (:attr:`hipcal.compensate.Commands.q`,
        NaN where FK failed): the poses whose joints are known skip their IK.
    legs : array-like, shape (N, P, 3, 6), optional
        With ``joints``: per leg the row of dL/dtheta and the lever direction there
        (:attr:`hipcal.compensate.Commands.legs`, NaN where not known): those poses
        skip the leg chain of the joint-usage pass.
    sample_offset : int
        Index of the first sample in a longer input that is checked block by block
        (:func:`combine_checks`): violations and margins count samples from it.

    Returns
    -------
    CheckResult
        Unreachable samples are reported as reachability violations, not raised.
    """
    errors = check_errors(machine, errors)
    att = check_attitudes(attitudes)
    t = np.asarray(t_s, dtype=float).reshape(-1)
    if t.size != att.shape[0]:
        raise InputError(f"{t.size} times for {att.shape[0]} attitudes")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise InputError("times must be strictly increasing")
    plats = tuple(range(1, machine.n_platforms + 1)) if platforms is None else tuple(platforms)
    for j in plats:
        if j not in range(1, machine.n_platforms + 1):
            raise InputError(f"platform must be 1..{machine.n_platforms}, got {j!r}")
    sock, neutral = _joint_axes(machine, sorted(set(plats) | ({1} if modules is None else set())))
    usage: dict[int, JointUsage] = {}
    if modules is None:
        ik1 = joint_usage(machine, errors, att, platform=1, axes=(sock, neutral[1]))
        cmd = ik1.modules
        if 1 in plats:
            usage[1] = ik1
    else:
        cmd = np.asarray(modules, dtype=float)
        if cmd.shape != att.shape:
            raise InputError(f"modules: expected shape {att.shape}, got {cmd.shape}")
    given_q = joints is not None and reached is not None and modules is not None
    # Every platform's usage goes straight into the side-by-side arrays the table reads.
    side = _UsageArrays(att.shape[0], len(plats))
    for k, j in enumerate(plats):
        if j in usage:
            side.put(k, usage[j])
            continue
        lj = None
        if given_q:
            qj = np.asarray(joints, dtype=float)[:, j - 1]      # copied only if changed
            if legs is not None:
                lj = np.asarray(legs, dtype=float)[:, j - 1]
        else:
            qj = np.full((att.shape[0], 3, 6), np.nan)
        if reached is not None and modules is not None:
            at_j = np.array(np.asarray(reached, dtype=float)[:, j - 1])
        else:
            at_j = np.full_like(att, np.nan)
            ok = np.isfinite(cmd).all(axis=1)
            if ok.any():
                fk = forward_kinematics(machine, errors, cmd[ok], platform=j, guess=att[ok])
                at_j[ok] = fk.attitudes
                qj[ok] = fk.q       # the joints at the solution: no IK again
                lj = np.full((att.shape[0], 3, 6), np.nan)
                lj[ok] = fk.legs
        usage[j] = _platform_usage(machine, errors, att, at_j, qj, cmd, j, (sock, neutral[j]),
                                   side, k, lj)

    vel, acc = module_rates(t, cmd, period_s)
    # Rates that are not finite though no failed sample is in their stencil (the same
    # differences of a NaN-where-failed indicator on even times say where one is): the
    # times are too close for float64.
    n = t.size
    finite_rates = _rows_finite(vel + acc)
    if finite_rates.all():
        over = np.zeros(n, dtype=bool)
    else:
        gap = np.where(np.isfinite(cmd).all(axis=1), 0.0, np.nan)[:, None]
        gv, ga = module_rates(np.arange(n, dtype=float), gap, None if period_s is None else n)
        over = np.isfinite(gv[:, 0] + ga[:, 0]) & ~finite_rates
    if over.any():
        k = int(np.argmax(over))
        raise InputError(f"the module velocity or acceleration at t = {t[k]:.4g} s is not "
                         "finite: the sample times are too close together", index=k,
                         count=int(over.sum()), item="sample")
    legs = _legs(plats)
    u = [usage[j] for j in plats]

    def legcat(attr: str) -> np.ndarray:
        if attr in side.legs:
            return side.legs[attr]
        return np.concatenate([getattr(x, attr) for x in u], axis=1)

    status = legcat("status")
    notes = np.vectorize(lambda s: STATUS_MESSAGES.get(int(s), "?"))(status) if (
        status != OK).any() else None
    lim = machine.limits
    deg = np.rad2deg
    mods = ["module 1", "module 2", "module 3"]
    def row(name: str, unit: str, values: np.ndarray, labels: Sequence[str],
            lower: float | None, upper: float | None, **kw) -> tuple[LimitMargin, list]:
        return _row(name, unit, values, labels, t, lower, upper, offset=sample_offset, **kw)

    results = [
        row("reachability", "mm", legcat("reach_margin"), legs, 0.0, None,
            extra_bad=status != OK, notes=notes),
        row("S-joint rotation", "deg", deg(legcat("s_angle")), legs, None,
            round(math.degrees(machine.s_joint_limit), 12)),
        row("U-joint deflection", "deg", deg(legcat("u_deflection")), legs, None,
            lim.u_joint_limit_deg),
        row("U-joint theta1", "deg", deg(legcat("theta1")), legs, None, None),
        row("U-joint theta2", "deg", deg(legcat("theta2")), legs, None, None),
        row("stroke", "mm", cmd, mods, lim.stroke_mm[0], lim.stroke_mm[1]),
        row("velocity", "mm/s", vel, mods, None, lim.velocity_mm_s, magnitude=True),
        row("acceleration", "mm/s^2", acc, mods, None, lim.acceleration_mm_s2,
            magnitude=True),
        row("conditioning", "1", side.inv_condition,
            [f"platform {j}" for j in plats], lim.min_condition_inverse, None),
    ]
    # Legs that failed have no joint values: only reachability speaks for them.
    margins = tuple(r[0] for r in results)
    violations = tuple(sorted((v for r in results for v in r[1]), key=lambda v: v.sample))
    return CheckResult(t_s=t, modules=cmd, velocity=vel, acceleration=acc, usage=usage,
                       margins=margins, violations=violations, machine=machine)


def _platform_usage(machine: Machine, errors: ErrorParameters, att: np.ndarray,
                    at_j: np.ndarray, qj: np.ndarray, cmd: np.ndarray, j: int,
                    axes: tuple[np.ndarray, np.ndarray], into: _UsageArrays,
                    slot: int, legs: np.ndarray | None = None) -> JointUsage:
    """Joint usage of platform ``j`` at the attitudes ``at_j`` it reaches (NaN where its FK
    failed) with joints ``qj`` (NaN where not known) and their ``legs`` (N, 3, 6) (NaN
    where not known; None: none): the IK runs only where the joints are not known.
    Where FK failed the pose is evaluated at the desired attitude ``att`` and is at
    least NOT_CONVERGED, with no joint values: reachability flags the leg."""
    fk_ok = _rows_finite(at_j)
    at_j[~fk_ok] = att[~fk_ok]
    status = np.full((att.shape[0], 3), OK)
    todo = ~(fk_ok & _rows_finite(qj))
    failed = ~fk_ok
    if todo.any() or failed.any():
        qj = np.array(qj)               # the caller's joints stay as they are
    if todo.any():
        ik = inverse_kinematics(machine, errors, at_j[todo], platform=j, jacobian=True)
        qj[todo], status[todo] = ik.q, ik.leg_status
        legs = np.full(qj.shape, np.nan) if legs is None else np.array(legs)
        legs[todo] = ik.legs
    if failed.any():
        status[failed] = np.maximum(status[failed], NOT_CONVERGED)
        qj[failed] = np.nan
    return _usage(machine, errors, at_j, qj, status, cmd, j, axes, into, slot, legs)


def check_poses(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray, *,
                modules: np.ndarray | None = None, platforms: Sequence[int] | None = None,
                reached: np.ndarray | None = None, joints: np.ndarray | None = None,
                legs: np.ndarray | None = None, sample_offset: int = 0) -> CheckResult:
    """Check independent poses (not a timed trajectory) against the machine's limits.

    :func:`check_trajectory` with the same arguments but no times: every limit except
    velocity and acceleration, which need a timed trajectory and are reported only.
    Pose ``k`` (0-based) is sample ``k`` of the result, at ``t_s = k``; its
    ``machine`` has no velocity and acceleration limits. A long input can be checked
    in blocks, each with ``sample_offset`` = its first pose's index, then joined by
    :func:`combine_checks`.
    """
    from dataclasses import replace

    att = check_attitudes(attitudes)
    static = replace(machine, limits=replace(machine.limits, velocity_mm_s=None,
                                             acceleration_mm_s2=None))
    t = np.arange(sample_offset, sample_offset + att.shape[0], dtype=float)
    return check_trajectory(static, errors, t, att, modules=modules, platforms=platforms,
                            reached=reached, joints=joints, legs=legs,
                            sample_offset=sample_offset)
