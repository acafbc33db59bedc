"""Status codes and result objects of the kinematics (SPEC §5).

:mod:`hipcal.kinematics` computes them and re-exports every name here; the working
assembly that :data:`OTHER_ASSEMBLY` refers to is defined in its docstring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hipcal.errors import InputError

__all__ = ["IKResult", "FKResult", "STATUS_MESSAGES", "OK", "UNREACHABLE", "NOT_CONVERGED",
           "WRONG_BRANCH", "OTHER_ASSEMBLY", "TOL_POSITION_MM", "TOL_ORIENTATION_RAD",
           "TOL_SLIDER_MM", "MAX_ITER", "MAX_ITER_FK"]

# Convergence of the leg loop (SPEC §5).
TOL_POSITION_MM = 1e-9
TOL_ORIENTATION_RAD = 1e-12
TOL_SLIDER_MM = 1e-9
MAX_ITER = 30
MAX_ITER_FK = 40

#: Per-pose status codes, as in ``scipy.optimize`` results.
OK, UNREACHABLE, NOT_CONVERGED, WRONG_BRANCH, OTHER_ASSEMBLY = 0, 1, 2, 3, 4
STATUS_MESSAGES = {
    OK: "converged",
    UNREACHABLE: "unreachable: an S joint is farther than the lever length from its U joint",
    NOT_CONVERGED: "Newton iteration did not converge",
    WRONG_BRANCH: "solution left the working assembly branch (sin t2 < 0, sin t5 > 0, "
                  "|beta| < 90 deg)",
    OTHER_ASSEMBLY: "outside the working assembly: past a singularity of dL/dtheta seen "
                    "from home (det(dL/dtheta) of the opposite sign to home's), not reached "
                    "from home by moving the sliders",
}


class _LegsAndStatus:
    """What IKResult and FKResult share: views of their ``legs`` and the status test."""

    legs: np.ndarray | None
    status: np.ndarray

    @property
    def dl_dtheta(self) -> np.ndarray | None:
        """d(slider i)/d(alpha, beta, gamma) at the solution, (N, 3, 3) mm/rad, from the
        legs' slider wrenches there (SPEC §5); None where the result has no legs."""
        return None if self.legs is None else self.legs[..., :3]

    @property
    def levers(self) -> np.ndarray | None:
        """Lever directions at the solution, unit vectors from the U-joint to the S-joint
        centre, base frame, (N, 3, 3); None where the result has no legs."""
        return None if self.legs is None else self.legs[..., 3:]

    @property
    def success(self) -> bool:
        return bool(np.all(self.status == OK))


@dataclass(frozen=True)
class IKResult(_LegsAndStatus):
    """Result of :func:`inverse_kinematics`.

    Attributes
    ----------
    modules : ndarray, shape (N, 3)
        Module displacements L1..L3 in mm (platform-1 slider positions; for
        platform 2 its slider positions plus the slider spacing). NaN where the
        pose failed.
    sliders : ndarray, shape (N, 3)
        This platform's slider displacements, mm (NaN where failed).
    q : ndarray, shape (N, 3, 6)
        Joint values per leg: (L mm, t1, t2, t4, t5, t6 rad); NaN where failed.
    leg_status : ndarray, shape (N, 3)
        Status code per leg (:data:`STATUS_MESSAGES`).
    status : ndarray, shape (N,)
        Worst leg status per pose.
    platform : int
    legs : ndarray, shape (N, 3, 6), or None
        Only when asked (``inverse_kinematics(..., jacobian=True)``): per leg, its row of
        dL/dtheta at the solution and its lever direction (:attr:`dl_dtheta`,
        :attr:`levers`); NaN where the pose failed.
    """

    modules: np.ndarray
    sliders: np.ndarray
    q: np.ndarray
    leg_status: np.ndarray
    status: np.ndarray
    platform: int
    legs: np.ndarray | None = None

    def failures(self) -> list[tuple[int, int, str]]:
        """(pose index, leg number 1..3, message) for every failed leg."""
        out = []
        for n, i in zip(*np.nonzero(self.leg_status != OK), strict=True):
            out.append((int(n), int(i) + 1, STATUS_MESSAGES[int(self.leg_status[n, i])]))
        return out

    def raise_on_failure(self, what: str = "pose") -> None:
        """Raise :class:`InputError` naming the first failed pose and leg."""
        f = self.failures()
        if f:
            n, i, msg = f[0]
            poses = len({x[0] for x in f})
            raise InputError(f"leg {self.platform}{i}: {msg}", index=n, count=poses, item=what)


@dataclass(frozen=True)
class FKResult(_LegsAndStatus):
    """Result of :func:`forward_kinematics`.

    Attributes
    ----------
    attitudes : ndarray, shape (N, 3)
        (alpha, beta, gamma) in rad; NaN where the pose failed.
    status : ndarray, shape (N,)
        Status code per pose (:data:`STATUS_MESSAGES`).
    iterations : ndarray, shape (N,)
        Newton iterations on the attitude.
    q : ndarray, shape (N, 3, 6)
        Joint values of the three legs at the solution.
    platform : int
    legs : ndarray, shape (N, 3, 6), or None
        Per leg, its row of dL/dtheta at the solution (the rows of FK's last
        linearisation, SPEC §5) and its lever direction there (:attr:`dl_dtheta`,
        :attr:`levers`); NaN where the pose failed.
    """

    attitudes: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    q: np.ndarray
    platform: int
    legs: np.ndarray | None = None

    def raise_on_failure(self, what: str = "pose") -> None:
        bad = np.flatnonzero(self.status != OK)
        if bad.size:
            n = int(bad[0])
            raise InputError(f"platform {self.platform}: {STATUS_MESSAGES[int(self.status[n])]}",
                             index=n, count=int(bad.size), item=what)
