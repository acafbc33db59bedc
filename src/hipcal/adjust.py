"""Platform-2 slider shims: two stations from one set of commands (SPEC §7.6, issue 14).

The three modules carry both platforms, so with geometric errors one set of
module commands cannot put both platforms on the desired attitudes: the shared
least-squares compromise (``--platform both``, :func:`hipcal.compensate.
command_modules`) leaves degrees of error. The two platforms' ideal commands
differ, per module, by an almost constant offset along the gait, and a constant
offset is what a technician can remove: move the platform-2 slider of each module
by a shim u_i (mm; + = up its module, so that its slider position error dL_2i
becomes dL_2i + u_i). :func:`adjust_sliders` finds the shims that minimise both
platforms' attitude errors along a trajectory when the machine is driven by
``--platform both`` commands computed with the adjusted model.

Objective: the Euler-angle errors (reached - desired, the per-axis numbers the
reports show) of both platforms at every sample, each axis scaled by
sqrt(weight); ``scipy.optimize.least_squares`` with box bounds.

Exact derivatives: the shim enters platform 2 only as a shift of its slider input
(the chain carries L + dL, SPEC §3 Eq. 11), so the both-commands c(u) solve
g_1(c) + g_2(c + u) = 0 (:mod:`hipcal.compromise`) and the implicit function
theorem gives dc/du = -(H_1 + H_2)^-1 H_2, hence
dtheta_1/du = -Theta_1' (H_1 + H_2)^-1 H_2 and
dtheta_2/du = Theta_2' (H_1 + H_2)^-1 H_1, with the exact Hessians H_j of
:func:`hipcal.compromise.platform_terms` (the Gauss-Newton part alone is 13 % off
on the bundled example). Tests check it against finite differences.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from hipcal.compensate import Commands, command_modules, solve_both
from hipcal.compromise import PlatformTerms
from hipcal.errors import InputError, SolveError
from hipcal.kinematics import (
    check_attitudes,
    check_errors,
    forward_kinematics,
    inverse_kinematics,
    many_small_calls,
)
from hipcal.limits import CheckResult, check_trajectory
from hipcal.machine import Machine
from hipcal.motion import GAIT_LAWS, Trajectory, trajectory
from hipcal.params import ErrorParameters
from hipcal.transforms import wrap_angle

log = logging.getLogger(__name__)

__all__ = ["Adjustment", "ErrorStats", "ShimSensitivity", "adjust_sliders", "shimmed_errors",
           "shim_jacobian", "SHIM_NAMES", "CASES", "SHIM_ERROR_MM"]

#: The parameters a shim changes: platform-2 slider position errors, modules 1..3.
SHIM_NAMES: tuple[str, str, str] = ("dL_21", "dL_22", "dL_23")
#: The three command cases compared, in report order.
CASES: tuple[str, str, str] = ("platform_1_only", "both_no_shims", "both_with_shims")
#: Shim error of the sensitivity statement, mm (every sign combination on the 3 modules).
SHIM_ERROR_MM = 0.05
_AXES = ("alpha", "beta", "gamma")
#: A shim this close to its bound sits on it (trf keeps its iterates strictly inside).
_AT_BOUND_MM = 1e-7
_STROKE_PASSES, _STROKE_TOL_MM = 30, 1e-6


# ----------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class ErrorStats:
    """Attitude errors of one command case along the trajectory (Euler angles, deg).

    Attributes
    ----------
    max_deg, rms_deg : ndarray, shape (P, 3)
        Largest absolute error and RMS per platform (rows) and axis (alpha, beta,
        gamma), deg, over the samples the platform reaches (NaN if none).
    max_all_deg, rms_all_deg : float
        The same over both platforms and all three axes.
    unreached : ndarray of int, shape (P,)
        Samples where the platform cannot assemble at these commands (its forward
        kinematics fails, e.g. platform 2 under far-off platform-1 commands): left out
        of the statistics above.
    """

    max_deg: np.ndarray
    rms_deg: np.ndarray
    max_all_deg: float
    rms_all_deg: float
    unreached: np.ndarray

    @classmethod
    def of(cls, residual_deg: np.ndarray) -> ErrorStats:
        """From errors (N, P, 3), deg; NaN rows are samples a platform does not reach."""
        r = np.asarray(residual_deg, dtype=float)
        bad = ~np.isfinite(r).all(axis=2)                       # (N, P)
        a = np.where(bad[..., None], np.nan, np.abs(r))
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)     # all-NaN columns -> NaN
            return cls(np.nanmax(a, axis=0), np.sqrt(np.nanmean(a ** 2, axis=0)),
                       float(np.nanmax(a)), float(np.sqrt(np.nanmean(a ** 2))),
                       bad.sum(axis=0))


@dataclass(frozen=True)
class ShimSensitivity:
    """What a shim set wrong by ``shim_error_mm`` on each module costs.

    Exact, not linearised: for each of the 8 sign combinations s, the machine runs
    with shims u + s * shim_error_mm while the commands come from the model
    adjusted by u (platform 1 is unaffected; platform 2 by forward kinematics).

    Attributes
    ----------
    shim_error_mm : float
    max_deg, rms_deg : ndarray, shape (P, 3)
        Worst over the 8 combinations of the per platform and axis max and RMS, deg.
    max_all_deg, rms_all_deg : float
        Worst over the combinations of the max and RMS over both platforms, deg.
    worst_signs : tuple of 3 int
        The combination with the largest overall RMS (+1 = shim too thick, i.e. slider
        too high).
    """

    shim_error_mm: float
    max_deg: np.ndarray
    rms_deg: np.ndarray
    max_all_deg: float
    rms_all_deg: float
    worst_signs: tuple[int, int, int]


@dataclass(frozen=True)
class Adjustment:
    """Result of :func:`adjust_sliders`, in the manner of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    shim_mm : ndarray, shape (3,)
        Shim u_i of the platform-2 slider of module i, mm (+ = slider moved up its
        module: dL_2i becomes dL_2i + u_i).
    success : bool
        The optimiser converged (``status`` > 0).
    status : int
        ``scipy.optimize.least_squares`` status (1..4 converged, 0 max evaluations).
    message : str
        The optimiser's message, then one sentence per bounded shim.
    nfev, njev : int
        Residual and Jacobian evaluations.
    bounded : ndarray of bool, shape (3,)
        The shim sits on its bound: the unbounded optimum lies outside.
    bounds_mm : ndarray, shape (3, 2)
        Allowed range of each shim, mm (platform-2 slider stroke, ``max_shim_mm``).
    bound_reasons : tuple of 3 str
        What sets the active bound of each module ("stroke", "max_shim_mm" or "").
    errors : ErrorParameters
        The given model's error vector (mm, rad).
    adjusted_errors : ErrorParameters
        The same with dL_2i + u_i: the model after the shims.
    trajectory : Trajectory
        Times and desired attitudes used (both platforms follow the same attitudes).
    weights : ndarray, shape (3,)
        Weights of the squared alpha, beta, gamma errors in the objective.
    commands : dict of str to Commands
        Commands and reached attitudes of each case of :data:`CASES`, in the model
        (``both_with_shims`` with the adjusted model).
    stats : dict of str to ErrorStats
        Errors of each case along the trajectory.
    jac : ndarray, shape (N, 2, 3, 3)
        d(reached Euler angles of platform j)/d(shim) at the solution, rad/mm:
        [sample, platform, axis, module], unweighted.
    sensitivity : ShimSensitivity
    limits : CheckResult
        Joint and stroke limits of the shimmed both-commands with the adjusted model
        (:func:`hipcal.limits.check_trajectory`).
    slider2_mm : ndarray, shape (3, 2)
        Range (min, max) of each platform-2 slider position along the trajectory
        with the shims, mm (module displacement - slider spacing + shim).
    slider2_allowed_mm : tuple of 2 float
        The platform-2 slider stroke: the module stroke shifted down by the spacing.
    period_s : float or None
        Period used for the velocity check (None: not periodic).
    max_shim_mm : float or None
        The clamp range asked for (|u_i| <= max_shim_mm), None = the stroke only.
    """

    shim_mm: np.ndarray
    success: bool
    status: int
    message: str
    nfev: int
    njev: int
    bounded: np.ndarray
    bounds_mm: np.ndarray
    bound_reasons: tuple[str, str, str]
    errors: ErrorParameters
    adjusted_errors: ErrorParameters
    trajectory: Trajectory
    weights: np.ndarray
    commands: dict[str, Commands] = field(repr=False)
    stats: dict[str, ErrorStats] = field(repr=False)
    jac: np.ndarray = field(repr=False)
    sensitivity: ShimSensitivity = field(repr=False)
    limits: CheckResult = field(repr=False)
    slider2_mm: np.ndarray = field(repr=False)
    slider2_allowed_mm: tuple[float, float] = (0.0, 0.0)
    period_s: float | None = None
    max_shim_mm: float | None = None

    @property
    def slider2_ok(self) -> bool:
        """Every platform-2 slider stays within its stroke along the trajectory."""
        lo, hi = self.slider2_allowed_mm
        return bool(np.all(self.slider2_mm[:, 0] >= lo - 1e-9)
                    and np.all(self.slider2_mm[:, 1] <= hi + 1e-9))

    @property
    def limits_ok(self) -> bool:
        """The shimmed commands respect every limit of the machine file."""
        return self.limits.ok and self.slider2_ok

    @property
    def gain(self) -> float:
        """Both-platform RMS error without shims over that with shims (> 1: better)."""
        after = self.stats["both_with_shims"].rms_all_deg
        before = self.stats["both_no_shims"].rms_all_deg
        return before / after if after > 0 else math.inf

    def summary_lines(self) -> list[str]:
        """A few lines for the terminal: shims, before/after, sensitivity, limits."""
        u = ", ".join(f"module {i + 1} {x:+.3f} mm" for i, x in enumerate(self.shim_mm))
        b, a = self.stats["both_no_shims"], self.stats["both_with_shims"]
        s = self.sensitivity
        lines = [f"platform-2 slider shims: {u}",
                 f"--platform both along {self.trajectory.name}: max {b.max_all_deg:.3f} -> "
                 f"{a.max_all_deg:.3f} deg, RMS {b.rms_all_deg:.3f} -> {a.rms_all_deg:.3f} deg",
                 f"a shim error of {s.shim_error_mm:g} mm costs up to max {s.max_all_deg:.3f} "
                 f"deg, RMS {s.rms_all_deg:.3f} deg"]
        if self.bounded.any():
            lines.append("bounded: " + "; ".join(
                f"module {i + 1} ({self.bound_reasons[i]})" for i in np.flatnonzero(
                    self.bounded)))
        if not self.limits_ok:
            lines.append("limits exceeded with the shims: see adjust.md")
        if not self.success:
            lines.append(f"not converged: {self.message}")
        return lines


# ----------------------------------------------------------------------------------------
# shims, residual, Jacobian


def shimmed_errors(errors: ErrorParameters, shim_mm: np.ndarray) -> ErrorParameters:
    """The error vector after the shims: dL_2i + u_i (mm), everything else unchanged."""
    u = np.asarray(shim_mm, dtype=float).reshape(3)
    return errors.replace(**{n: errors[n] + float(x) for n, x in zip(SHIM_NAMES, u,
                                                                     strict=True)})


def _euler_residual(cmd: Commands) -> np.ndarray:
    """Reached minus desired Euler angles, (N, 2, 3), rad (wrapped)."""
    return wrap_angle(cmd.reached - cmd.desired)


def _shim_jacobian_at(terms: tuple[PlatformTerms, PlatformTerms]) -> np.ndarray:
    """d(reached Euler angles)/d(shim), (N, 2, 3 axis, 3 module), rad/mm.

    Implicit function theorem on g_1(c) + g_2(c + u) = 0: dc/du = -(H_1 + H_2)^-1 H_2.
    """
    t1, t2 = terms
    total = t1.hess + t2.hess
    out = np.empty(t1.theta_prime.shape[:1] + (2, 3, 3))
    out[:, 0] = -t1.theta_prime @ np.linalg.solve(total, t2.hess)
    out[:, 1] = t2.theta_prime @ np.linalg.solve(total, t1.hess)
    return out


def shim_jacobian(machine: Machine, errors: ErrorParameters, attitudes: np.ndarray,
                  shim_mm: np.ndarray = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Errors of both platforms under ``--platform both`` commands and their shim Jacobian.

    Parameters
    ----------
    machine, errors :
        The model, before the shims (mm, rad).
    attitudes : array-like, shape (N, 3)
        Desired attitudes of both platforms, rad.
    shim_mm : array-like, shape (3,)
        Shims u, mm: the commands are those of the adjusted model (dL_2i + u_i).

    Returns
    -------
    residual : ndarray, shape (N, 2, 3)
        Reached minus desired Euler angles of platforms 1, 2, rad.
    jac : ndarray, shape (N, 2, 3, 3)
        d residual / d u, rad/mm ([sample, platform, axis, module]): exact, through the
        both-commands solve (implicit function theorem) and the forward kinematics.
    """
    errors = check_errors(machine, errors)
    cmd, terms = solve_both(machine, shimmed_errors(errors, shim_mm),
                            check_attitudes(attitudes))
    return _euler_residual(cmd), _shim_jacobian_at(terms)


# ----------------------------------------------------------------------------------------
# the optimisation


def _check_inputs(machine: Machine, errors: ErrorParameters | None, weights: object,
                  max_shim_mm: float | None) -> tuple[ErrorParameters, np.ndarray]:
    if machine.n_platforms != 2:
        raise InputError("slider adjustment needs a two-platform machine: with one platform "
                         "there is no second slider to shim (use --platform 1 commands)")
    if not machine.adjustable_sliders:
        raise InputError("the machine file says the platform-2 sliders cannot be moved "
                         "([geometry] adjustable_sliders = false); drive with --platform "
                         "both, or set adjustable_sliders = true if they can be shimmed")
    errors = check_errors(machine, errors)
    try:
        w = np.asarray(weights, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"weights must be 3 numbers (alpha, beta, gamma), got {weights!r}"
                         ) from None
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise InputError(f"weights must be 3 finite numbers >= 0 (alpha, beta, gamma), not "
                         f"all 0, got {list(np.atleast_1d(weights))}")
    if max_shim_mm is not None and not (math.isfinite(max_shim_mm) and max_shim_mm > 0):
        raise InputError(f"max_shim_mm must be a positive number of mm, got {max_shim_mm!r}")
    return errors, w


def _as_trajectory(attitudes: np.ndarray | Trajectory | None, period_s: float | None
                   ) -> tuple[Trajectory, float | None, bool]:
    """(trajectory, period, timed): a gait law by default, an array as untimed poses."""
    if attitudes is None:
        tr = trajectory(GAIT_LAWS[0])
        return tr, (1.0 if period_s is None else period_s), True
    if isinstance(attitudes, Trajectory):
        return attitudes, period_s, True
    att = check_attitudes(attitudes)
    return Trajectory(np.arange(att.shape[0], dtype=float), att, "poses"), None, False


def _box(stroke_bounds: np.ndarray, max_shim_mm: float | None, stroke: tuple[float, float]
         ) -> tuple[np.ndarray, list[tuple[str, str]]]:
    """Shim bounds (3, 2): the stroke bounds intersected with |u| <= max_shim_mm."""
    bounds = stroke_bounds.copy()
    reasons = [("stroke", "stroke")] * 3
    if max_shim_mm is not None:
        reasons = [("stroke" if bounds[i, 0] > -max_shim_mm else "max_shim_mm",
                    "stroke" if bounds[i, 1] < max_shim_mm else "max_shim_mm")
                   for i in range(3)]
        bounds = np.column_stack([np.maximum(bounds[:, 0], -max_shim_mm),
                                  np.minimum(bounds[:, 1], max_shim_mm)])
    bad = np.flatnonzero(bounds[:, 0] > bounds[:, 1])
    if bad.size:
        i = int(bad[0])
        raise InputError(f"module {i + 1}: no shim keeps the platform-2 slider within its "
                         f"stroke ({stroke[0]:g}..{stroke[1]:g} mm shifted down by the slider "
                         "spacing) along this trajectory: the commands span more than the "
                         "stroke allows (hipcal check shows the trajectory's limits)")
    return bounds, reasons


class _Problem:
    """Residual and exact Jacobian of the shim least squares, with one cached solve."""

    def __init__(self, machine: Machine, errors: ErrorParameters, att: np.ndarray,
                 weights: np.ndarray) -> None:
        self.machine, self.errors, self.att = machine, errors, att
        self.sqrt_w = np.sqrt(weights)
        self._key: bytes | None = None
        self._solved: tuple[Commands, tuple[PlatformTerms, PlatformTerms]] | None = None
        self.njev = 0

    def solve(self, u: np.ndarray) -> tuple[Commands, tuple[PlatformTerms, PlatformTerms]] | None:
        key = np.asarray(u, dtype=float).tobytes()
        if key != self._key:
            self._key = key
            try:
                self._solved = solve_both(self.machine, shimmed_errors(self.errors, u),
                                           self.att)
            except (InputError, SolveError) as exc:
                # A trial step the model cannot follow: least_squares shrinks its region.
                log.debug("shims %s: %s", u, exc)
                self._solved = None
        return self._solved

    def commands(self, u: np.ndarray) -> Commands | None:
        solved = self.solve(u)
        return None if solved is None else solved[0]

    def residual(self, u: np.ndarray) -> np.ndarray:
        cmd = self.commands(u)
        if cmd is None:
            return np.full(6 * self.att.shape[0], np.nan)
        return (_euler_residual(cmd) * self.sqrt_w).ravel()

    def jacobian(self, u: np.ndarray) -> np.ndarray:
        self.njev += 1
        solved = self.solve(u)
        if solved is None:  # pragma: no cover - least_squares asks only at accepted points
            raise SolveError(f"shims {u}: the both-commands failed")
        jac = _shim_jacobian_at(solved[1])
        return (jac * self.sqrt_w[None, None, :, None]).reshape(-1, 3)


def _start(machine: Machine, errors: ErrorParameters, att: np.ndarray) -> np.ndarray:
    """Mean difference of the two platforms' own IK commands: the near-constant offset."""
    m = []
    for j in (1, 2):
        ik = inverse_kinematics(machine, errors, att, platform=j)
        ik.raise_on_failure()
        m.append(ik.modules)
    return (m[1] - m[0]).mean(axis=0)


def _sensitivity(machine: Machine, adjusted: ErrorParameters, after: Commands,
                 shim_error_mm: float) -> ShimSensitivity:
    """Errors when the installed shims differ from the advised ones by +-shim_error_mm."""
    base = _euler_residual(after)
    rows = []
    for k in range(8):
        signs = np.array([1 if k & (1 << i) else -1 for i in range(3)])
        wrong = shimmed_errors(adjusted, shim_error_mm * signs)
        fk = forward_kinematics(machine, wrong, after.modules, platform=2,
                                guess=after.reached[:, 1])     # NaN where it cannot assemble
        r = base.copy()
        r[:, 1] = wrap_angle(fk.attitudes - after.desired[:, 1])
        rows.append((tuple(int(s) for s in signs), ErrorStats.of(np.rad2deg(r))))
    worst = max(rows, key=lambda x: x[1].rms_all_deg)
    return ShimSensitivity(
        shim_error_mm, np.max([s.max_deg for _, s in rows], axis=0),
        np.max([s.rms_deg for _, s in rows], axis=0), max(s.max_all_deg for _, s in rows),
        max(s.rms_all_deg for _, s in rows), worst[0])


def _solve_shims(problem: _Problem, machine: Machine, u: np.ndarray, ref: np.ndarray,
                 max_shim_mm: float | None, max_nfev: int
                 ) -> tuple[np.ndarray, OptimizeResult, np.ndarray, list[tuple[str, str]], int]:
    """Bounded least squares; the stroke bounds follow the commands the shims produce.

    Each platform-2 slider must stay in its stroke: min/max over the trajectory of
    (module command + u_i) within ``stroke_mm``. The commands move with the shims, so
    a box bound is set from ``ref`` (the commands without shims), the problem solved,
    and each stroke bound that is exceeded, or that holds a shim short of the stroke,
    moved by a secant step on its slack until the slack is 0 (the slider exactly at
    its stroke end) or positive with the bound inactive.
    """
    stroke = machine.limits.stroke_mm
    lo_s, hi_s = stroke
    stroke_b = np.column_stack([lo_s - ref.min(axis=0), hi_s - ref.max(axis=0)])
    # slack(b) per (module, side) >= 0 inside the stroke; d slack/d bound: +1 lower, -1 upper
    slope = np.array([[1.0, -1.0]] * 3)
    previous: dict[tuple[int, int], tuple[float, float]] = {}
    nfev = 0
    for _ in range(_STROKE_PASSES):
        bounds, reasons = _box(stroke_b, max_shim_mm, stroke)
        x0 = np.clip(u, bounds[:, 0], bounds[:, 1])
        if not np.isfinite(problem.residual(x0)).all():
            raise SolveError(f"the both-commands fail at the starting shims {x0} mm")
        res = least_squares(problem.residual, x0, jac=problem.jacobian,
                            bounds=(bounds[:, 0], bounds[:, 1]), method="trf",
                            x_scale=1.0, ftol=1e-10, xtol=1e-10, gtol=1e-10,
                            max_nfev=max(1, max_nfev - nfev))
        nfev += res.nfev
        u = res.x
        p2 = problem.commands(u).modules + u
        slack = np.column_stack([p2.min(axis=0) - lo_s, hi_s - p2.max(axis=0)])
        moved = False
        for i in range(3):
            for side, sign in ((0, -1), (1, 1)):
                held = reasons[i][side] == "stroke" and (
                    res.active_mask[i] == sign or abs(u[i] - bounds[i, side]) <= _AT_BOUND_MM)
                f = slack[i, side]
                if f >= -_STROKE_TOL_MM and not (held and f > _STROKE_TOL_MM):
                    continue
                b = stroke_b[i, side] if held else u[i]
                if (i, side) in previous and abs(b - previous[i, side][0]) > 1e-12:
                    est = (f - previous[i, side][1]) / (b - previous[i, side][0])
                    if 0.05 <= est * slope[i, side] / abs(slope[i, side]) <= 2.0:
                        slope[i, side] = est
                previous[i, side] = (b, f)
                stroke_b[i, side] = b - f / slope[i, side]
                moved = True
        if not moved or nfev >= max_nfev:
            break
    return u, res, bounds, reasons, nfev


@many_small_calls
def adjust_sliders(machine: Machine, errors: ErrorParameters | None,
                   attitudes: np.ndarray | Trajectory | None = None, *,
                   weights: tuple[float, float, float] | np.ndarray = (1.0, 1.0, 1.0),
                   max_shim_mm: float | None = None, start_mm: np.ndarray | None = None,
                   period_s: float | None = None, max_nfev: int = 100) -> Adjustment:
    """Platform-2 slider shims that let ``--platform both`` commands serve both platforms.

    Minimises sum over samples, platforms j = 1, 2 and axes a of w_a (theta_ja -
    theta_desired,a)^2, theta_j the attitude platform j reaches (forward
    kinematics of the adjusted model) under the both-commands of the adjusted
    model (dL_2i + u_i), by ``scipy.optimize.least_squares`` (trust region
    reflective, box bounds) with the exact Jacobian (module docstring).

    Parameters
    ----------
    machine : Machine
        A two-platform machine whose platform-2 sliders can be moved
        (``adjustable_sliders``).
    errors : ErrorParameters or None
        The model's error vector (mm, rad), e.g. from a calibration; None = nominal.
    attitudes : array-like (N, 3) rad, Trajectory, or None
        Desired attitudes of both platforms. None: the ``iso14242-paper`` gait at
        100 Hz over one 1 Hz cycle. An array is a set of untimed poses (velocity
        and acceleration limits are then not checked).
    weights : 3 floats >= 0
        Weights of the squared alpha, beta, gamma errors (default equal).
    max_shim_mm : float, optional
        Largest shim the slider clamps allow, mm (|u_i| <= max_shim_mm). The
        platform-2 slider stroke (``machine.limits.stroke_mm`` shifted down by the
        slider spacing) always bounds the shims.
    start_mm : array-like (3,), optional
        Starting shims, mm; default the mean difference between the platforms' own
        IK commands along the trajectory.
    period_s : float, optional
        Period of a trajectory of whole cycles, for the velocity check
        (default 1 s for the default gait, else none).
    max_nfev : int
        Most residual evaluations (each one both-commands solve).

    Returns
    -------
    Adjustment
        Not converging or a bounded shim is reported in the result, not raised.

    Raises
    ------
    InputError
        A one-platform machine, sliders that cannot be moved, bad weights or bounds,
        or desired attitudes the model cannot reach.
    """
    errors, w = _check_inputs(machine, errors, weights, max_shim_mm)
    if isinstance(max_nfev, bool) or not isinstance(max_nfev, int) or max_nfev < 1:
        raise InputError(f"max_nfev must be an integer >= 1, got {max_nfev!r}")
    tr, period, timed = _as_trajectory(attitudes, period_s)
    att = tr.attitudes
    cases = {CASES[0]: command_modules(machine, errors, att, platform=1),
             CASES[1]: solve_both(machine, errors, att)[0]}
    problem = _Problem(machine, errors, att, w)
    u = _start(machine, errors, att) if start_mm is None else np.asarray(
        start_mm, dtype=float).reshape(3)
    u, res, bounds, reasons, nfev = _solve_shims(problem, machine, u, cases[CASES[1]].modules,
                                                 max_shim_mm, max_nfev)
    adjusted = shimmed_errors(errors, u)
    cmd = problem.commands(u)
    cases[CASES[2]] = cmd
    bounded = np.zeros(3, dtype=bool)
    why = ["", "", ""]
    notes = []
    for i in range(3):
        for side, word in ((0, "lower"), (1, "upper")):
            if abs(u[i] - bounds[i, side]) <= _AT_BOUND_MM or (
                    res.active_mask[i] == (-1 if side == 0 else 1)):
                bounded[i] = True
                why[i] = reasons[i][side]
                what = ("the platform-2 slider stroke" if why[i] == "stroke"
                        else f"max_shim_mm = {max_shim_mm:g}")
                notes.append(f"module {i + 1}: shim held at its {word} bound "
                             f"{bounds[i, side]:+.4f} mm set by {what}; the unbounded "
                             "optimum lies beyond it")
    message = " ".join([res.message] + [n + "." for n in notes])
    stats = {k: ErrorStats.of(np.rad2deg(_euler_residual(c))) for k, c in cases.items()}
    check_machine = machine if timed else replace(machine, limits=replace(
        machine.limits, velocity_mm_s=None, acceleration_mm_s2=None))
    limits = check_trajectory(check_machine, adjusted, tr.t_s, att, modules=cmd.modules,
                              period_s=period)
    s = machine.slider_spacing
    lo_s, hi_s = machine.limits.stroke_mm
    slider2 = np.column_stack([(cmd.modules + u).min(axis=0) - s,
                               (cmd.modules + u).max(axis=0) - s])
    return Adjustment(
        shim_mm=u.copy(), success=bool(res.status > 0), status=int(res.status),
        message=message, nfev=int(nfev), njev=int(problem.njev), bounded=bounded,
        bounds_mm=bounds, bound_reasons=tuple(why), errors=errors, adjusted_errors=adjusted,
        trajectory=tr, weights=w, commands=cases, stats=stats,
        jac=_shim_jacobian_at(problem.solve(u)[1]),
        sensitivity=_sensitivity(machine, adjusted, cmd, SHIM_ERROR_MM), limits=limits,
        slider2_mm=slider2, slider2_allowed_mm=(lo_s - s, hi_s - s), period_s=period,
        max_shim_mm=None if max_shim_mm is None else float(max_shim_mm))
