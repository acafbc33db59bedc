"""Compensated slider commands (SPEC §7.6).

With an identified error vector, the module displacements that make the model
reach the desired attitudes. The two platforms share the three module inputs,
so only one can in general be corrected exactly: ``platform=1`` or ``2`` solves
that platform's IK, ``"both"`` minimises both platforms' attitude errors in the
least-squares sense. The attitude each platform then actually reaches (in the
model) is returned, so the residual of the platform not fully corrected can be
reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hipcal.errors import InputError, SolveError
from hipcal.kinematics import (
    check_attitudes,
    forward_kinematics,
    ik_jacobians,
    inverse_kinematics,
)
from hipcal.machine import Machine
from hipcal.params import ErrorParameters
from hipcal.transforms import body_rates, rotation_log

__all__ = ["Commands", "command_modules"]


@dataclass(frozen=True)
class Commands:
    """Module commands and what they achieve in the model.

    Attributes
    ----------
    modules : ndarray, shape (N, 3)
        Module displacements L1..L3 to command, mm.
    reached : ndarray, shape (N, P, 3)
        Attitudes each platform reaches with these commands in the model, rad
        (NaN for a platform whose FK failed).
    desired : ndarray, shape (N, P, 3)
        Desired attitudes, rad (NaN where no target was given).
    platform : int or str
        1, 2 or "both": which platform the commands correct.
    q : ndarray, shape (N, P, 3, 6) or None
        Joint variables of every leg at the reached attitudes (IK of the corrected
        platform, FK of the others), NaN where FK failed: the limit check reuses them
        (:func:`hipcal.limits.check_poses`) instead of solving the IK again.
    """

    modules: np.ndarray
    reached: np.ndarray
    desired: np.ndarray
    platform: int | str
    q: np.ndarray | None = None

    def residual_deg(self) -> np.ndarray:
        """Reached minus desired attitudes, shape (N, P, 3), deg."""
        return np.rad2deg(self.reached - self.desired)

    def worst_miss_deg(self) -> np.ndarray:
        """Largest |reached - desired| of each platform and angle, shape (P, 3), deg; NaN
        for a platform with no finite residual (no target, or every FK failed)."""
        res = np.abs(self.residual_deg())
        worst = np.full(res.shape[1:], np.nan)
        seen = np.isfinite(res).any(axis=0)
        with np.errstate(invalid="ignore"):
            worst[seen] = np.nanmax(np.where(np.isfinite(res), res, -np.inf), axis=0)[seen]
        return worst


def _reach(machine: Machine, errors: ErrorParameters, modules: np.ndarray,
           guess: np.ndarray, exact: int | None = None, exact_q: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """FK of every platform at ``modules`` and the joint variables there, (N, P, 3) rad
    and (N, P, 3, 6); platform ``exact`` is the one whose IK (joints ``exact_q``) made
    them, so it reaches its target (to the IK tolerance) without solving FK again."""
    n, P = modules.shape[0], machine.n_platforms
    out = np.full((n, P, 3), np.nan)
    q = np.full((n, P, 3, 6), np.nan)
    for j in range(1, P + 1):
        if j == exact:
            out[:, j - 1] = guess[:, j - 1]
            if exact_q is not None:
                q[:, j - 1] = exact_q
            continue
        fk = forward_kinematics(machine, errors, modules, platform=j, guess=guess[:, j - 1])
        out[:, j - 1] = fk.attitudes
        ok = fk.status == 0
        q[ok, j - 1] = fk.q[ok]
    return out, q


def command_modules(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                    *, platform: int | str = 1, attitudes2: np.ndarray | None = None,
                    max_iter: int = 20) -> Commands:
    """Module displacements that make the model reach the desired attitudes (SPEC §7.6).

    Parameters
    ----------
    machine, errors :
        The (identified) machine; ``errors=None`` is the nominal machine.
    attitudes : array-like, shape (N, 3)
        Desired attitude of the corrected platform (``platform`` 1 or 2), or of
        platform 1 when ``platform="both"``; rad.
    platform : {1, 2, "both"}
    attitudes2 : array-like, shape (N, 3), optional
        Desired attitude of platform 2 for ``platform="both"`` (default: the same
        as ``attitudes``, the machine's normal use: both hips move alike).

    Raises
    ------
    InputError
        A pose that the model cannot reach, naming the pose.
    """
    errors = errors if errors is not None else ErrorParameters.zeros(machine.n_platforms)
    att = check_attitudes(attitudes)
    n = att.shape[0]
    P = machine.n_platforms
    desired = np.full((n, P, 3), np.nan)
    if platform == "both":
        if P != 2:
            raise InputError("both needs a two-platform machine", option="platform")
        att2 = att if attitudes2 is None else check_attitudes(attitudes2, "platform-2 attitudes")
        if att2.shape != att.shape:
            raise InputError("platform-1 and platform-2 attitudes differ in length")
        desired[:, 0], desired[:, 1] = att, att2
        modules = _both(machine, errors, att, att2, max_iter)
    elif platform in (1, 2) and platform <= P:
        # Both hips normally follow the same gait: the other platform's target is the same
        # attitude, so its residual error can be reported.
        desired[:] = att[:, None]
        ik = inverse_kinematics(machine, errors, att, platform=platform)
        ik.raise_on_failure()
        modules, exact_q = ik.modules, ik.q
    else:
        raise InputError(f"platform must be 1, 2 or both (machine has {P}), got {platform!r}")
    exact = platform if platform in (1, 2) else None
    reached, q = _reach(machine, errors, modules, desired, exact,
                        exact_q if exact is not None else None)
    return Commands(modules, reached, desired, platform, q)


def _both(machine: Machine, errors: ErrorParameters, att1: np.ndarray, att2: np.ndarray,
          max_iter: int) -> np.ndarray:
    """Gauss-Newton over the 3 module inputs on both platforms' rotation errors."""
    starts = []
    for j, target in ((1, att1), (2, att2)):
        ik = inverse_kinematics(machine, errors, target, platform=j)
        ik.raise_on_failure()
        starts.append(ik.modules)
    modules = 0.5 * (starts[0] + starts[1])
    theta = np.stack([att1, att2], axis=1)
    for _ in range(max_iter):
        resid, jac = [], []
        for j, target in ((1, att1), (2, att2)):
            fk = forward_kinematics(machine, errors, modules, platform=j, guess=theta[:, j - 1])
            fk.raise_on_failure()
            theta[:, j - 1] = fk.attitudes
            _, dl_dth, _ = ik_jacobians(machine, errors, fk.attitudes, platform=j)
            # log(R_desired^T R_actual), SPEC §7.2
            resid.append(rotation_log(target, fk.attitudes))
            # d(rotation error)/d(modules) = (body rate matrix) (dL/dtheta)^-1
            jac.append(body_rates(fk.attitudes) @ np.linalg.inv(dl_dth))
        r = np.concatenate(resid, axis=1)                   # (N, 6)
        J = np.concatenate(jac, axis=1)                     # (N, 6, 3)
        step = np.linalg.solve(np.einsum("nka,nkb->nab", J, J),
                               np.einsum("nka,nk->na", J, r)[..., None])[..., 0]
        modules = modules - step
        if np.abs(step).max() < 1e-10:
            return modules
    worst = np.abs(step).max(axis=1)
    n = int(np.argmax(worst))
    raise SolveError(f"the least-squares commands for both platforms did not "
                     f"converge in {max_iter} iterations (last step {worst[n]:.2g} mm)", index=n)
