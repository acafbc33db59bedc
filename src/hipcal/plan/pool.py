"""Candidate poses of a calibration plan (issue 4; SPEC §7.4).

Poses from :func:`hipcal.motion.poses_from_spec` (``random:N`` uniform in the
workspace box, ``gait:N``, or a trajectory CSV), kept only where *both*
platforms are feasible at the nominal machine: every leg reachable by IK,
every S-joint rotation within ``machine.s_joint_limit``, every U-joint
deflection within ``machine.limits.u_joint_limit_deg`` (when set), the module
displacements within ``machine.limits.stroke_mm`` and the reciprocal condition
number 1/cond(dL/dtheta) of each platform at least
``machine.limits.min_condition_inverse``. The quantities are those of
:func:`hipcal.limits.joint_usage` (definitions in :mod:`hipcal.limits`).
Platform 1 is commanded by its nominal IK; platform 2 sits where nominal FK
puts it for the same module displacements
(:func:`hipcal.design.nominal_platform_attitudes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.design import nominal_platform_attitudes
from hipcal.errors import InputError
from hipcal.kinematics import OK
from hipcal.limits import joint_usage, socket_axes, u_neutral_axes
from hipcal.machine import Machine
from hipcal.motion import poses_from_spec

__all__ = ["DEFAULT_POOL", "PAPER_PLAN", "PAPER_LAW", "REJECTION_REASONS", "Pool",
           "candidate_pool"]

DEFAULT_POOL = "random:2000"
#: Poses per chunk of the feasibility checks (bounded memory for large pools).
POOL_CHUNK = 20_000
#: The paper's calibration poses (10 samples of the gait), for comparison.
PAPER_PLAN = "gait:10"
PAPER_LAW = "iso14242-paper"
#: Why a candidate pose can be rejected, in report order.
REJECTION_REASONS: tuple[str, ...] = (
    "unreachable", "S-joint rotation", "U-joint deflection", "stroke", "conditioning")


@dataclass(frozen=True, eq=False)
class Pool:
    """Feasible candidate poses (:func:`candidate_pool`).

    Attributes
    ----------
    spec : str
        The pose set it came from (``random:N``, ``gait:N`` or a file).
    seed : int
        Seed of ``random:N``.
    attitudes : ndarray, shape (N, 3)
        Target attitudes of platform 1, rad.
    modules : ndarray, shape (N, 3)
        Nominal module displacements (platform-1 IK), mm.
    platform_attitudes : ndarray, shape (N, P, 3)
        Attitude of each platform at these displacements (nominal FK), rad.
    index : ndarray of int, shape (N,)
        Position of each kept pose in the candidate list.
    n_candidates : int
        Poses before the feasibility filter.
    rejected : dict of str to int
        Poses failing each limit (:data:`REJECTION_REASONS`); a pose can fail several.
        Unreachable poses are not checked further.
    n_rejected : int
        Poses rejected for any reason.
    s_angle_max : ndarray, shape (N,)
        Largest S-joint rotation over the legs of both platforms, rad.
    inv_condition : ndarray, shape (N,)
        Smaller 1/cond(dL/dtheta) of the two platforms.
    limits : dict
        The limits applied (``s_joint_limit_deg``, ``u_joint_limit_deg``, ``stroke_mm``,
        ``min_inv_condition``).
    """

    spec: str
    seed: int
    attitudes: np.ndarray
    modules: np.ndarray
    platform_attitudes: np.ndarray
    index: np.ndarray
    n_candidates: int
    rejected: dict[str, int]
    n_rejected: int
    s_angle_max: np.ndarray
    inv_condition: np.ndarray
    limits: dict

    def __len__(self) -> int:
        return int(self.attitudes.shape[0])

    def summary(self) -> str:
        """One line: candidates, feasible poses and why the others were rejected."""
        seed = f" (seed {self.seed})" if self.spec.strip().lower().startswith("random") else ""
        why = ", ".join(f"{n} {r}" for r, n in self.rejected.items() if n) or "none"
        return (f"pool {self.spec}{seed}: {self.n_candidates} candidate poses, {len(self)} "
                f"feasible for both platforms; rejected {self.n_rejected} ({why})")


def candidate_pool(machine: Machine, spec: str = DEFAULT_POOL, *, seed: int = 0,
                   law: str = PAPER_LAW, stroke: tuple[float, float] | None = None,
                   min_inv_condition: float | None = None) -> Pool:
    """Feasible candidate poses for calibration (both platforms, nominal machine).

    Parameters
    ----------
    machine : Machine
    spec : str
        ``random:N`` (uniform in :data:`hipcal.motion.WORKSPACE_BOX_DEG`), ``gait:N``
        (the gait ``law`` at N instants of one cycle) or a trajectory CSV.
    seed : int
        Seed of ``random:N``.
    law : str
        Gait law of ``gait:N``.
    stroke : (float, float), optional
        Module displacement range, mm; default ``machine.limits.stroke_mm``.
    min_inv_condition : float, optional
        Smallest allowed 1/cond(dL/dtheta); default ``machine.limits.min_condition_inverse``.

    Returns
    -------
    Pool
        The feasible poses and the rejection counts per reason.

    Raises
    ------
    InputError
        A bad pose specification, bad limits, or no feasible pose.
    """
    stroke = tuple(machine.limits.stroke_mm) if stroke is None else tuple(stroke)
    if len(stroke) != 2 or not (math.isfinite(stroke[0]) and math.isfinite(stroke[1])
                                and stroke[0] < stroke[1]):
        raise InputError(f"stroke must be (min, max) in mm with min < max, got {stroke}")
    min_ic = machine.limits.min_condition_inverse if min_inv_condition is None \
        else float(min_inv_condition)
    if not (math.isfinite(min_ic) and 0 <= min_ic <= 1):
        raise InputError(f"the smallest allowed 1/cond must be in [0, 1], got {min_ic}")
    att = poses_from_spec(spec, law=law, seed=seed)
    n = att.shape[0]
    # Per-pose checks, in chunks: memory of one chunk's joint geometry, not the pool's.
    parts = [_feasibility(machine, att[k:k + POOL_CHUNK]) for k in range(0, n, POOL_CHUNK)]
    modules, plat, reach, s_max, u_max, inv_c = (
        np.concatenate([p[i] for p in parts]) for i in range(6))
    with np.errstate(invalid="ignore"):
        bad = {
            "unreachable": ~reach,
            "S-joint rotation": reach & (s_max > machine.s_joint_limit),
            "U-joint deflection": reach & (np.zeros(n, bool) if machine.limits.u_joint_limit_deg
                                           is None else u_max > math.radians(
                                               machine.limits.u_joint_limit_deg)),
            "stroke": reach & ((modules < stroke[0]) | (modules > stroke[1])).any(axis=1),
            "conditioning": reach & (inv_c < min_ic),
        }
    keep = ~np.any(list(bad.values()), axis=0)
    rejected = {r: int(bad[r].sum()) for r in REJECTION_REASONS}
    limits = {"s_joint_limit_deg": math.degrees(machine.s_joint_limit),
              "u_joint_limit_deg": machine.limits.u_joint_limit_deg,
              "stroke_mm": stroke, "min_inv_condition": min_ic}
    if not keep.any():
        why = ", ".join(f"{c} {r}" for r, c in rejected.items() if c)
        raise InputError(f"pool {spec}: none of the {n} poses is feasible for both platforms "
                         f"({why})")
    return Pool(spec=str(spec), seed=int(seed), attitudes=att[keep], modules=modules[keep],
                platform_attitudes=plat[keep], index=np.flatnonzero(keep), n_candidates=n,
                rejected=rejected, n_rejected=int((~keep).sum()), s_angle_max=s_max[keep],
                inv_condition=inv_c[keep], limits=limits)


def _feasibility(machine: Machine, att: np.ndarray) -> tuple[np.ndarray, ...]:
    """Nominal modules (N, 3), platform attitudes (N, P, 3), reached (N,), largest S-joint
    rotation and U-joint deflection (N,) rad, smaller 1/cond (N,) of poses ``att``."""
    sock = socket_axes(machine)
    u1 = joint_usage(machine, None, att, platform=1, axes=(sock, u_neutral_axes(machine, 1)))
    modules = u1.modules
    plat, reach = nominal_platform_attitudes(machine, modules, att)
    usages = [u1]
    for j in range(2, machine.n_platforms + 1):
        guess = np.where(reach[:, None], plat[:, j - 1], att)
        usages.append(joint_usage(machine, None, guess, platform=j,
                                  axes=(sock, u_neutral_axes(machine, j))))
    for u in usages:
        reach &= (u.status == OK).all(axis=1)
    with np.errstate(invalid="ignore"):
        s_max = np.max([np.nanmax(np.where(reach[:, None], u.s_angle, 0.0), axis=1)
                        for u in usages], axis=0)
        u_max = np.max([np.nanmax(np.where(reach[:, None], u.u_deflection, 0.0), axis=1)
                        for u in usages], axis=0)
        inv_c = np.min([np.where(reach, u.inv_condition, np.inf) for u in usages], axis=0)
    return modules, plat, reach, s_max, u_max, inv_c
