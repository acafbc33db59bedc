"""Compensated slider commands (SPEC §7.6).

With an identified error vector, the module displacements that make the model
reach the desired attitudes. The two platforms share the three module inputs,
so only one can in general be corrected exactly: ``platform=1`` or ``2`` solves
that platform's IK, ``"both"`` minimises both platforms' attitude errors in the
least-squares sense (:func:`solve_both`). The attitude each platform then actually reaches (in the
model) is returned, so the residual of the platform not fully corrected can be
reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.compromise import PlatformTerms, platform_terms
from hipcal.errors import InputError, SolveError
from hipcal.kinematics import (
    IKResult,
    check_attitudes,
    forward_kinematics,
    inverse_kinematics,
    other_platform_guess,
)
from hipcal.machine import Machine
from hipcal.params import ErrorParameters

__all__ = ["Commands", "command_modules", "solve_both"]

#: Convergence of the both-commands solve: the Newton step, mm. FK closes the sliders to
#: 1e-9 mm (SPEC §5), so a step that stops shrinking below FLOOR is at that noise floor.
_BOTH_TOL_MM, _BOTH_FLOOR_MM, _BOTH_MAX_ITER = 1e-10, 1e-8, 30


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
    legs : ndarray, shape (N, P, 3, 6) or None
        With ``q``: per leg its row of dL/dtheta and its lever direction there
        (``IKResult.legs``, ``FKResult.legs``), NaN where FK failed: the limit check's
        conditioning and joint angles without the leg chain again.
    """

    modules: np.ndarray
    reached: np.ndarray
    desired: np.ndarray
    platform: int | str
    q: np.ndarray | None = None
    legs: np.ndarray | None = None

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
           desired: np.ndarray, exact: IKResult, q: np.ndarray, legs: np.ndarray
           ) -> Commands:
    """The commands ``modules`` with the FK of every platform there: attitudes, joint
    variables and legs; platform ``exact.platform`` is the one whose IK ``exact`` made
    them (its joints and legs already in ``q`` and ``legs``, :func:`_by_platform`), so
    it reaches its target (to the IK tolerance) without solving FK again."""
    n, P = modules.shape[0], machine.n_platforms
    out = np.empty((n, P, 3))
    at = desired[:, exact.platform - 1]
    for j in range(1, P + 1):
        if j == exact.platform:
            out[:, j - 1] = at
            continue
        # FK gives NaN attitudes, joints and legs where it failed (written in place); it
        # starts one Newton step from where the commands hold the exact platform
        start = other_platform_guess(machine, errors, at, exact.legs, source=exact.platform,
                                     platform=j)
        fk = forward_kinematics(machine, errors, modules, platform=j, guess=start,
                                out=(q[:, j - 1], legs[:, j - 1]))
        out[:, j - 1] = fk.attitudes
    return Commands(modules, out, desired, exact.platform, q, legs)


def _by_platform(n: int, P: int) -> np.ndarray:
    """An (n, P, 3, 6) array stored platform by platform: each platform's (n, 3, 6) is
    contiguous, as the limit check's compiled pass takes it (no copy per platform)."""
    return np.moveaxis(np.empty((P, n, 3, 6)), 0, 1)


def command_modules(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                    *, platform: int | str = 1, attitudes2: np.ndarray | None = None,
                    max_iter: int = _BOTH_MAX_ITER) -> Commands:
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
    max_iter : int
        Most Newton steps of the ``"both"`` solve (:func:`solve_both`).

    Raises
    ------
    InputError
        A pose that the model cannot reach, naming the pose.
    SolveError
        ``"both"``: no convergence, naming the pose.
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
        # its last FK of both platforms is at the commands: nothing to solve again
        return solve_both(machine, errors, att, att2, max_iter=max_iter, terms=False)[0]
    elif platform in (1, 2) and platform <= P:
        # Both hips normally follow the same gait: the other platform's target is the same
        # attitude, so its residual error can be reported.
        desired[:] = att[:, None]
        q, legs = _by_platform(n, P), _by_platform(n, P)
        ik = inverse_kinematics(machine, errors, att, platform=platform, jacobian=True,
                                out=(q[:, platform - 1], legs[:, platform - 1]))
        ik.raise_on_failure()
    else:
        raise InputError(f"platform must be 1, 2 or both (machine has {P}), got {platform!r}")
    return _reach(machine, errors, ik.modules, desired, ik, q, legs)


def solve_both(machine: Machine, errors: ErrorParameters, att: np.ndarray,
               att2: np.ndarray | None = None, *, max_iter: int = _BOTH_MAX_ITER,
               terms: bool = True
               ) -> tuple[Commands, tuple[PlatformTerms, PlatformTerms] | None]:
    """The ``--platform both`` commands (SPEC §7.6) and their derivative terms.

    Per pose the commands c minimise psi_1(c) + psi_2(c), psi_j the squared rotation
    error |log(R_desired^T R(Theta_j(c)))|^2 / 2 of platform j (SPEC §7.2), from the
    mean of the two platforms' IK, by Newton's method with the exact Hessian of
    :func:`hipcal.compromise.platform_terms` (quadratic convergence; its Gauss-Newton
    part at a pose whose Hessian is not positive definite). Gauss-Newton alone
    (the solver before) converged linearly and stalled at FK's 1e-9 mm noise floor
    on poses where the compromise leaves a residual (it failed the nominal machine
    with different targets for the two platforms).

    Parameters
    ----------
    machine, errors :
        A two-platform machine and its error vector (mm, rad), checked by the caller.
    att : ndarray, shape (N, 3)
        Desired attitudes of platform 1 (and of platform 2 without ``att2``), rad.
    att2 : ndarray, shape (N, 3), optional
        Desired attitudes of platform 2, rad.
    max_iter : int
        Most Newton steps.
    terms : bool
        Return the derivatives at the commands (for a derivative through the
        compromise, :mod:`hipcal.adjust`); False skips their last evaluation.

    Returns
    -------
    commands : Commands
        Module commands (N, 3) mm, the attitudes both platforms reach (N, 2, 3) rad and
        their joint values (N, 2, 3, 6).
    terms : (PlatformTerms, PlatformTerms) or None
        The derivatives of each platform's cost at the commands (None if not asked).

    Raises
    ------
    InputError
        A pose one of the platforms cannot reach.
    SolveError
        No convergence in ``max_iter`` Newton steps, naming the pose.
    """
    desired = np.stack([att, att if att2 is None else att2], axis=1)
    starts = []
    for j in (1, 2):
        ik = inverse_kinematics(machine, errors, desired[:, j - 1], platform=j)
        ik.raise_on_failure()
        starts.append(ik.modules)
    c = 0.5 * (starts[0] + starts[1])
    reached = desired.copy()
    q, legs = _by_platform(c.shape[0], 2), _by_platform(c.shape[0], 2)
    last, done = math.inf, False
    for it in range(max_iter + 1):
        for j in (1, 2):
            fk = forward_kinematics(machine, errors, c, platform=j, guess=reached[:, j - 1],
                                    out=(q[:, j - 1], legs[:, j - 1]))
            fk.raise_on_failure()
            reached[:, j - 1] = fk.attitudes
        if done and not terms:
            return Commands(c, reached, desired, "both", q, legs), None
        t = tuple(platform_terms(machine, errors, desired[:, j - 1], reached[:, j - 1], j)
                  for j in (1, 2))
        if done:
            return Commands(c, reached, desired, "both", q, legs), t
        if it == max_iter:
            break
        h = t[0].hess + t[1].hess
        pd = np.all(np.linalg.eigvalsh(h) > 0, axis=1)
        h[~pd] = (t[0].gauss_newton + t[1].gauss_newton)[~pd]
        step = -np.linalg.solve(h, (t[0].grad + t[1].grad)[..., None])[..., 0]
        c = c + step
        size = float(np.abs(step).max())
        done = size < _BOTH_TOL_MM or (size < _BOTH_FLOOR_MM and size > 0.1 * last)
        last = size
    n = int(np.argmax(np.abs(step).max(axis=1)))
    raise SolveError(f"the least-squares commands for both platforms did not converge in "
                     f"{max_iter} iterations (last step {last:.2g} mm)", index=n)
