"""Inverse and forward kinematics with errors, and their exact derivatives (SPEC §5).

All functions are batched over poses (leading axis N) and take the machine and
an error vector; nothing is cached between calls. Two backends run the same
kernels of :mod:`hipcal.chain`: ``"numba"`` (compiled per-leg loops, the
default when numba is installed and the batch is large, see
:func:`default_backend`) and ``"numpy"`` (vectorised over all poses);
the tests check that they agree.

Working assembly. For given sliders the platform has several attitudes (assembly
modes); the machine's is the one reached from home (0, 0, 0) by moving the sliders
without crossing a singularity of dL/dtheta (sliders stationary while the platform
moves, where two assemblies meet): the attitudes whose legs close on their working
branch and where det(dL/dtheta) has its sign at home. On the feasible workspace (IK
plus the static limits of :mod:`hipcal.limits`) this pointwise test is the region
connected to home: every such attitude is joined to home by a straight segment inside
it (``tests/test_kinematics_assembly.py`` checks this, and FK(IK(x)) = x there, edges
included). As det(dL/dtheta) = det(Y) cos(beta), Y the rows y_o of the legs' slider
wrenches (SPEC §5), the kernels test det(Y). IK refuses an attitude outside it and FK
never answers one (status :data:`OTHER_ASSEMBLY`).
"""

from __future__ import annotations

import functools
import logging
from typing import NamedTuple

import numpy as np

from hipcal import backend as _backends
from hipcal import jit
from hipcal import kinematics_numba as _nb
from hipcal.backend import (  # noqa: F401 - re-exported
    NUMBA_MIN_POSES_FK,
    NUMBA_MIN_POSES_IK,
    compiled_kernels,
    default_backend,
    many_small_calls,
)
from hipcal.backend import resolve as _backend
from hipcal.chain import (
    euler_matrix,
    ideal_start,
    leg_constants,
    with_start_offsets,
)
from hipcal.errors import InputError
from hipcal.geometry import dl_deps, leg_geometry
from hipcal.kinematics_numpy import (  # noqa: F401 - the numpy twins, tested against numba
    _fk_joint_numpy,
    _fk_numpy,
    _ik_numpy,
    _leg_rotations,
    _legs_numpy,
    _wrench_det,
    _wrench_numpy,
)
from hipcal.kinresult import (  # noqa: F401 - re-exported
    MAX_ITER,
    MAX_ITER_FK,
    NOT_CONVERGED,
    OK,
    OTHER_ASSEMBLY,
    STATUS_MESSAGES,
    TOL_ORIENTATION_RAD,
    TOL_POSITION_MM,
    TOL_SLIDER_MM,
    UNREACHABLE,
    WRONG_BRANCH,
    FKResult,
    IKResult,
)
from hipcal.machine import Machine
from hipcal.params import (
    KINEMATICS_ANGLE_DEG,
    KINEMATICS_LENGTH_FRACTION,
    ErrorParameters,
    check_error_sizes,
)

log = logging.getLogger(__name__)

__all__ = ["IKResult", "FKResult", "inverse_kinematics", "forward_kinematics",
           "ik_jacobians", "fk_jacobian", "STATUS_MESSAGES", "OK", "UNREACHABLE",
           "NOT_CONVERGED", "WRONG_BRANCH", "OTHER_ASSEMBLY", "default_backend",
           "compiled_kernels", "many_small_calls", "check_attitudes", "check_errors",
           "other_platform_guess"]



def check_attitudes(attitudes: np.ndarray, name: str = "attitudes") -> np.ndarray:
    """Validate attitudes, shape (N, 3) rad, finite, |beta| < 90 deg; returns a float array."""
    a = np.atleast_2d(np.asarray(attitudes, dtype=float))
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name}: expected shape (N, 3), got {np.shape(attitudes)}")
    # whole-array tests first (an axis=1 reduction costs ~10x more); rows only on failure
    if not np.isfinite(a).all():
        bad = ~np.isfinite(a).all(axis=1)
        raise InputError(f"{name}: pose {int(np.argmax(bad)) + 1} is not finite")
    if not np.abs(a[:, 1]).max(initial=0.0) < np.pi / 2:
        big = np.abs(a[:, 1]) >= np.pi / 2
        raise InputError(f"{name}: pose {int(np.argmax(big)) + 1} has |beta| >= 90 deg")
    return a


def _check_modules(modules: np.ndarray) -> np.ndarray:
    m = np.atleast_2d(np.asarray(modules, dtype=float))
    if m.ndim != 2 or m.shape[1] != 3:
        raise InputError(f"module displacements: expected shape (N, 3), got {np.shape(modules)}")
    bad = ~np.isfinite(m).all(axis=1)
    if bad.any():
        raise InputError(f"module displacements: pose {int(np.argmax(bad)) + 1} is not finite")
    return m


def _platform(machine: Machine, platform: int) -> int:
    if platform not in range(1, machine.n_platforms + 1):
        raise InputError(f"platform must be 1..{machine.n_platforms}, got {platform!r}")
    return platform


def check_errors(machine: Machine, errors: ErrorParameters | None, *,
                 check_sizes: bool = True) -> ErrorParameters:
    """The error vector for ``machine`` (zeros for None), checked to match its platforms
    and, unless ``check_sizes`` is False, to be small against the geometry
    (:func:`hipcal.params.check_error_sizes` with the kinematics bounds: a lever error
    of half the lever or more is refused, not computed with)."""
    if errors is None:
        return ErrorParameters.zeros(machine.n_platforms)
    if errors.n_platforms != machine.n_platforms:
        raise InputError(f"error vector is for {errors.n_platforms} platform(s), the machine has "
                         f"{machine.n_platforms}")
    if check_sizes:
        check_error_sizes(machine, errors, length_fraction=KINEMATICS_LENGTH_FRACTION,
                          angle_deg=KINEMATICS_ANGLE_DEG)
    return errors


# ----------------------------------------------------------------------------------------
# public API


def _kernel_constants(K3: np.ndarray) -> np.ndarray:
    """Leg constants as the kernels take them: float64, C-ordered, read-only (as the
    cached home copies every call passes; a writeable array would be another type).
    Every other array goes through :func:`hipcal.jit.kernel_array`."""
    if K3.dtype == np.float64 and K3.flags.c_contiguous and not K3.flags.writeable:
        return K3
    out = np.array(K3, dtype=np.float64, order="C")
    out.setflags(write=False)
    return out


class _IKSolution(NamedTuple):
    """What the IK kernels return for N attitudes (arrays of this call's own)."""

    #: Joint values (N, 3, 6) (L mm, t1, t2, t4, t5, t6 rad), NaN on failed legs.
    q: np.ndarray
    #: Status per leg (N, 3) and worst per pose (N,).
    leg_status: np.ndarray
    status: np.ndarray
    #: det of the legs' y_o rows (N,): its sign is that of det(dL/dtheta).
    det: np.ndarray
    #: Slider displacements and module displacements (N, 3), mm, NaN on failed poses.
    sliders: np.ndarray
    modules: np.ndarray
    #: Per leg (N, 3, 6): the row of dL/dtheta at the solution (mm/rad) and the lever
    #: direction; NaN on failed poses; None unless asked.
    legs: np.ndarray | None = None


def _joint_arrays(out: tuple[np.ndarray, np.ndarray] | None, n: int,
                  legs: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3, 6) arrays of joint values and legs a solve writes: ``out`` checked (C-
    ordered writeable float64 of that shape: the kernels write them directly), or new
    ones (legs (0, 3, 6) when not asked)."""
    if out is None:
        return np.empty((n, 3, 6)), np.empty((n if legs else 0, 3, 6))
    for a in out:
        if a.shape != (n, 3, 6) or a.dtype != np.float64 or not a.flags.c_contiguous \
                or not a.flags.writeable:
            raise ValueError(f"out: C-ordered writeable float64 arrays of shape ({n}, 3, 6)")
    return out


def _solve_ik(K3: np.ndarray, att: np.ndarray, backend: str, max_iter: int,
              home_sign: float = 0.0, offset: float = 0.0, jacobian: bool = False,
              out: tuple[np.ndarray, np.ndarray] | None = None) -> _IKSolution:
    """IK of ``att`` (N, 3) with leg constants K3; ``home_sign`` (0: no test) refuses the
    other assembly, ``offset`` (mm) makes the modules from the sliders; ``jacobian``: also
    dL/dtheta and the levers at the solution; ``out``: the (q, legs) arrays to fill
    (:func:`_joint_arrays`; with ``jacobian``)."""
    n = att.shape[0]
    q, legs = _joint_arrays(out, n, jacobian)
    if backend == "numba":
        K3, att = _kernel_constants(K3), jit.kernel_array(att)
        res = _IKSolution(q, np.empty((n, 3), dtype=np.int64),
                          np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 3)),
                          np.empty((n, 3)), legs)
        _nb._ik_numba(K3, att, res.q, res.leg_status, res.det, res.status, res.sliders,
                      res.modules, float(home_sign), np.full(3, float(offset)), max_iter,
                      res.legs)
        return res if jacobian else res._replace(legs=None)
    qn, leg_status, det, legs_n = _ik_numpy(K3, att, max_iter, jacobian)
    res = _ik_finish(np.ascontiguousarray(qn), leg_status, det, home_sign, offset, legs_n)
    if out is None:
        return res
    q[...], legs[...] = res.q, res.legs         # (numpy: small batches)
    return res._replace(q=q, legs=legs)


def _ik_finish(q: np.ndarray, leg_status: np.ndarray, det: np.ndarray, home_sign: float,
               offset: float, legs: np.ndarray | None) -> _IKSolution:
    # The numpy twin of the end of _ik_numba's pose loop (q and leg_status in place).
    other = (leg_status == OK).all(axis=1) & (np.sign(det) != home_sign) & (home_sign != 0)
    leg_status[other] = OTHER_ASSEMBLY
    failed = leg_status != OK
    if failed.any():
        q[failed] = np.nan
    status = leg_status.max(axis=1)
    # A failed pose's displacements are NaN on every leg, its converged legs too (the
    # joint values q stay per leg, for the limit checks of the legs that converged).
    ok = status == OK
    sliders = np.where(ok[:, None], q[..., 0], np.nan)
    if legs is not None:
        legs = np.where(ok[:, None, None], legs, np.nan)
    return _IKSolution(q, leg_status, status, det, sliders, sliders + offset, legs)


class _Home(NamedTuple):
    """What the kinematics of one set of leg constants know about home (0, 0, 0)."""

    #: Sign of det(dL/dtheta) at home: defines the working assembly; 0 (home itself
    #: not closed) switches the assembly test off rather than refusing every pose.
    sign: float
    #: Home's sliders (3,), mm, and dL/dtheta there (3, 3), mm/rad (NaN if not closed).
    sliders: np.ndarray
    jac: np.ndarray
    #: The leg constants with the closed-form start shifted by its error at home
    #: (:func:`hipcal.chain.with_start_offsets`; unshifted if home is not closed).
    constants: np.ndarray


#: Step of the central differences of dL/dtheta at home for :func:`_home_quadratic`, rad.
_HOME_STEP_RAD = 1e-4


def _home(K3: np.ndarray, backend: str) -> _Home:
    """Home's solution for leg constants ``K3`` (3, N_CONST), cached."""
    # Asked at every IK/FK call (a calibration makes hundreds) for a few distinct models:
    # solved once per leg-constant array (issue 13: never compute the same thing twice).
    return _home_cached(np.ascontiguousarray(K3, dtype=float).tobytes(), K3.shape, backend)


@functools.lru_cache(maxsize=256)
def _home_cached(key: bytes, shape: tuple[int, ...], backend: str) -> _Home:
    K3 = np.ascontiguousarray(np.frombuffer(key, dtype=float).reshape(shape))
    ik = _solve_ik(K3, np.zeros((1, 3)), backend, MAX_ITER, jacobian=True)
    q = ik.q
    if (ik.leg_status != OK).any():
        sliders, jac, sign, shifted = np.full(3, np.nan), np.full((3, 3), np.nan), 0.0, K3
    else:
        sliders, jac = q[0, :, 0], ik.legs[0, :, :3]
        sign = float(np.sign(ik.det[0]))
        start = np.array(ideal_start(K3.T, euler_matrix(0.0, 0.0, 0.0))[:6]).T
        shifted = with_start_offsets(K3, q[0] - start)
    for a in (sliders, jac, shifted):
        a.setflags(write=False)         # shared by every caller with these constants
    return _Home(sign, sliders, jac, shifted)


def _home_quadratic(home: _Home, backend: str) -> np.ndarray:
    """Second-order term of the sliders about home, (6, 3) mm/rad^2, cached: L(theta) =
    L_home + J theta + P(theta) Q + O(theta^3), P = (a^2, b^2, g^2, a b, a g, b g), from
    central differences of dL/dtheta (zeros where those are not available). Asked only by
    FK's default start (:func:`_predicted_start`), not by every new error vector's IK."""
    return _home_quadratic_cached(home.constants.tobytes(), home.constants.shape, backend)


@functools.lru_cache(maxsize=256)
def _home_quadratic_cached(key: bytes, shape: tuple[int, ...], backend: str) -> np.ndarray:
    K3 = np.frombuffer(key, dtype=float).reshape(shape)       # read-only, as home's
    # H[i, a, b] = d2 L_i / dtheta_a dtheta_b from dL/dtheta at +-h on each axis
    h = _HOME_STEP_RAD
    steps = np.concatenate([np.eye(3) * h, -np.eye(3) * h])
    near = _solve_ik(K3, steps, backend, MAX_ITER, jacobian=True)
    quadratic = np.zeros((6, 3))
    if (near.status == OK).all():
        jp, jm = near.legs[:3, :, :3], near.legs[3:, :, :3]       # (axis a, leg i, b)
        hess = ((jp - jm) / (2 * h)).transpose(1, 0, 2)
        hess = 0.5 * (hess + hess.transpose(0, 2, 1))
        quadratic = 0.5 * np.stack([hess[:, 0, 0], hess[:, 1, 1], hess[:, 2, 2],
                                    2 * hess[:, 0, 1], 2 * hess[:, 0, 2], 2 * hess[:, 1, 2]])
    quadratic.setflags(write=False)
    return quadratic


#: Largest prediction of the FK start from home, rad; beyond it (or where the prediction
#: does not settle) FK starts at home itself (the prediction means little that far out).
_MAX_PREDICTION_RAD = 0.5
#: Newton steps on the second-order model in :func:`_predicted_start` (measured on 10^5
#: workspace poses: all settle to 1e-2 rad in 3 steps, the start is then ~1e-3 rad from
#: the answer, against ~0.04 for the first-order step; FK takes ~2.5 attitude iterations
#: instead of ~3.6).
_PREDICTION_STEPS = 3
#: Largest last Newton step for the prediction to count as settled, rad.
_PREDICTION_SETTLED_RAD = 1e-2


def _cramer3(m, f):
    """x with m x = f for many 3x3 systems given by their components, ``m[i][j]`` and
    ``f[i]`` arrays of shape (N,) (or scalars): Cramer's rule, the adjugate's columns
    times f over the determinant, a few array operations for all N. A singular system
    gives inf/NaN."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    k0, k1, k2 = m11 * m22 - m12 * m21, m12 * m20 - m10 * m22, m10 * m21 - m11 * m20
    det = m00 * k0 + m01 * k1 + m02 * k2
    return ((k0 * f[0] + (m02 * m21 - m01 * m22) * f[1] + (m01 * m12 - m02 * m11) * f[2]) / det,
            (k1 * f[0] + (m00 * m22 - m02 * m20) * f[1] + (m02 * m10 - m00 * m12) * f[2]) / det,
            (k2 * f[0] + (m01 * m20 - m00 * m21) * f[1] + (m00 * m11 - m01 * m10) * f[2]) / det)


def _predicted_start(home: _Home, sliders: np.ndarray, backend: str = "numpy") -> np.ndarray:
    """FK start from home's second-order slider model, shape (N, 3) rad.

    Solves F(theta) = theta + C P(theta) - t1 = 0, with t1 = J^-1 (L - L_home) Newton's
    first step from home and C = J^-1 Q (:func:`_home_quadratic`), by Newton's method
    from t1, all poses at once (a few array operations each; pose by pose in a compiled
    kernel for ``backend="numba"``). Poses whose prediction does not settle or lies
    beyond :data:`_MAX_PREDICTION_RAD` start at home.

    Fixed-point steps theta <- t1 - C P(theta) cost less but do not contract on the
    edge of the 45 deg machine's workspace: they oscillated there between two far
    points, and FK from one of them converged to another solution of the same sliders.
    """
    jinv = np.linalg.inv(home.jac)
    cm = np.ascontiguousarray((_home_quadratic(home, backend) @ jinv.T).T)   # rad per P_k
    if backend == "numba":
        out = np.empty((sliders.shape[0], 3))
        _nb._predicted_start_numba(jit.kernel_array(sliders), jit.kernel_array(home.sliders),
                                   jinv, cm, _PREDICTION_STEPS, _PREDICTION_SETTLED_RAD,
                                   _MAX_PREDICTION_RAD, out)
        return out
    c = cm.tolist()                                              # c[j][k]
    d = (sliders - home.sliders).T
    # per component, no matrix product: (N, 6) @ (6, 3) through BLAS costs more than
    # the arithmetic on this machine, and threads would contend with nothing to gain
    first = [jinv[j, 0] * d[0] + jinv[j, 1] * d[1] + jinv[j, 2] * d[2] for j in range(3)]
    a, b, g = first
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for _ in range(_PREDICTION_STEPS):
            p = (a * a, b * b, g * g, a * b, a * g, b * g)
            f = [(a, b, g)[j] + sum(c[j][k] * p[k] for k in range(6)) - first[j]
                 for j in range(3)]
            # dF/dtheta row by row: I + C dP/dtheta
            m = [((j == 0) + 2 * cj[0] * a + cj[3] * b + cj[4] * g,
                  (j == 1) + 2 * cj[1] * b + cj[3] * a + cj[5] * g,
                  (j == 2) + 2 * cj[2] * g + cj[4] * a + cj[5] * b) for j, cj in enumerate(c)]
            da, db, dg = _cramer3(m, f)
            a, b, g = a - da, b - db, g - dg
        out = np.stack((a, b, g), axis=1)
        step = np.maximum(np.maximum(np.abs(da), np.abs(db)), np.abs(dg))
        far = ~((np.abs(out).max(axis=1) <= _MAX_PREDICTION_RAD)
                & (step <= _PREDICTION_SETTLED_RAD))
    out[far] = 0.0
    return out


def _other_start_numpy(att: np.ndarray, legs: np.ndarray, model: np.ndarray) -> np.ndarray:
    """att - J^-1 D(att) for all poses (:func:`other_platform_guess`): ``model`` (3, 10)
    holds per leg D's constant, linear (3) and quadratic (6, P order) coefficients,
    ``legs`` (N, 3, 6) the rows of J in its first three columns."""
    a, b, g = att.T
    terms = (1.0, a, b, g, a * a, b * b, g * g, a * b, a * g, b * g)
    d = [sum(c * t for c, t in zip(row, terms, strict=True)) for row in model.tolist()]
    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.stack(_cramer3([[legs[:, i, j] for j in range(3)] for i in range(3)], d),
                        axis=1)
    out = att - step
    bad = ~np.isfinite(step).all(axis=1)
    out[bad] = att[bad]
    return out


def other_platform_guess(machine: Machine, errors: ErrorParameters | None,
                         attitudes: np.ndarray, legs: np.ndarray, *, source: int = 1,
                         platform: int = 2, backend: str | None = None) -> np.ndarray:
    """A start for the FK of ``platform`` at the commands that hold ``source`` at
    ``attitudes``: shape (N, 3), rad.

    With M_j(theta) the module displacements that hold platform j at theta (SPEC §5),
    the commands are M_s(att) and platform p's attitude solves M_p(theta) = M_s(att).
    One Newton step from att: theta ~ att - J^-1 D(att), D = M_p - M_s from the two
    platforms' second-order models at home (:func:`_home_quadratic`; D is smooth and as
    small as the machine's errors, so its model is close), J = dL/dtheta of the source
    at att standing for the platform's. On 10^5 workspace poses of two random models
    (``simulate.random_errors`` seeds 1 and 3) the start is 1.6e-4 and 1.4e-3 rad from
    the answer (median; 1.5e-2 from att itself on seed 1): FK takes 2.5 and 3.1 attitude
    iterations (3.2 from att on seed 1). Where the platforms differ much, one step
    leaves a part of it: a workspace fit of D (quadratic or cubic), or J_p = J_s + dD/dtheta
    in the step, gained nothing measurable (measured, left out).

    Parameters
    ----------
    attitudes : ndarray, shape (N, 3)
        Attitudes of platform ``source``, rad.
    legs : ndarray, shape (N, 3, 6)
        The source's legs there (``IKResult.legs``, ``FKResult.legs``): the rows of
        dL/dtheta, mm/rad, in their first three columns.
    backend : str, optional
        The backend of the FK to come (home's models are cached per backend).

    Returns ``attitudes`` themselves where home is not closed on either platform, and
    for each pose whose step is not finite (a failed pose's NaN legs).
    """
    errors = check_errors(machine, errors, check_sizes=False)
    att = check_attitudes(attitudes)
    b = _backend(backend, att.shape[0], _backends.NUMBA_MIN_POSES_FK)
    hs, hp = (_home(leg_constants(machine, errors, j), b) for j in (source, platform))
    if hs.sign == 0 or hp.sign == 0:
        return att.copy()
    quadratic = _home_quadratic(hp, b) - _home_quadratic(hs, b)          # (6, 3 legs)
    offset = machine.slider_offset(platform) - machine.slider_offset(source)
    model = np.column_stack([hp.sliders - hs.sliders + offset, hp.jac - hs.jac, quadratic.T])
    if b == "numba":
        out = np.empty_like(att)
        _nb._other_start_numba(jit.kernel_array(att), jit.kernel_array(legs), model, out)
        return out
    return _other_start_numpy(att, legs, model)


def inverse_kinematics(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                       *, platform: int = 1, backend: str | None = None,
                       max_iter: int = MAX_ITER, check_sizes: bool = True,
                       working_assembly: bool = True, jacobian: bool = False,
                       out: tuple[np.ndarray, np.ndarray] | None = None) -> IKResult:
    """Slider displacements that put ``platform`` at ``attitudes`` (SPEC §5).

    Newton's method on the six loop equations of each leg, started from the
    closed-form ideal solution with the perturbed joint centres. An attitude
    outside the machine's working assembly (module docstring) is refused with
    status :data:`OTHER_ASSEMBLY` on its three legs: its sliders would also hold
    the platform at another attitude, the one forward kinematics gives.

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters or None
        Error vector (mm, rad); None = nominal.
    attitudes : array-like, shape (N, 3) or (3,)
        (alpha, beta, gamma) rotations about X, Y, Z in rad.
    platform : int
        1 (upper) or 2 (lower).
    backend : {"numba", "numpy"}, optional
    check_sizes : bool
        Refuse errors too large to be errors (:func:`hipcal.params.check_error_sizes`);
        False only for an estimator's trial vectors, as scipy's ``check_finite``.
    working_assembly : bool
        Refuse attitudes outside the working assembly (default). False only inside an
        estimation, whose trial models and readings (IMU headings) may sit anywhere.
    jacobian : bool
        Also dL/dtheta at the solution (:attr:`IKResult.dl_dtheta`), from the legs'
        wrenches at their converged joints (what the limit check's conditioning needs;
        :func:`ik_jacobians` adds dL/deps).
    out : (ndarray, ndarray), optional
        With ``jacobian``: the arrays, shape (N, 3, 6), C-ordered float64, that become
        the result's ``q`` and ``legs`` (e.g. one platform's part of a larger array,
        :class:`hipcal.compensate.Commands`: written in place, no copy).

    Returns
    -------
    IKResult
        Failed poses are flagged in ``status`` and hold NaN, never numbers.
    """
    errors = check_errors(machine, errors, check_sizes=check_sizes)
    platform = _platform(machine, platform)
    att = check_attitudes(attitudes)
    K3 = leg_constants(machine, errors, platform)
    b = _backend(backend, att.shape[0])
    home = _home(K3, b)
    if out is not None and not jacobian:
        raise ValueError("out holds q and legs: it needs jacobian=True")
    ik = _solve_ik(home.constants, att, b, max_iter, home.sign if working_assembly else 0.0,
                   machine.slider_offset(platform), jacobian, out)
    return IKResult(ik.modules, ik.sliders, ik.q, ik.leg_status, ik.status, platform,
                    ik.legs)


def _solve_fk(K3: np.ndarray, sliders: np.ndarray, theta0: np.ndarray, backend: str,
              max_iter: int, home_sign: float,
              out: tuple[np.ndarray, np.ndarray] | None = None):
    """FK from ``theta0`` (N, 3): theta, status, iterations, q, legs (N, 3, 6: dL/dtheta
    rows and levers) at the solution; a solution past a singularity from home gets
    :data:`OTHER_ASSEMBLY`. ``out``: the (q, legs) arrays to fill (:func:`_joint_arrays`)."""
    n = sliders.shape[0]
    q, legs = _joint_arrays(out, n)             # every pose written, NaN where not OK
    if backend == "numba":
        K3, sliders = _kernel_constants(K3), jit.kernel_array(sliders)
        theta = np.array(theta0, dtype=float)
        status = np.zeros(n, dtype=np.int64)
        iters = np.zeros(n, dtype=np.int64)
        det = np.zeros(n)
        _nb._fk_joint_numba(K3, sliders, theta, status, iters, q, det, max_iter, legs)
        again = np.flatnonzero(status != OK)
        if again.size:
            # The nested scheme (legs closed at every attitude step) is slower but more
            # forgiving far from the solution: it gets the last word on hard poses.
            th = theta0[again].copy()
            st = np.zeros(again.size, dtype=np.int64)
            it = np.zeros(again.size, dtype=np.int64)
            qq = np.full((again.size, 3, 6), np.nan)
            dd = np.zeros(again.size)
            ll = np.empty((again.size, 3, 6))
            _nb._fk_numba(K3, np.ascontiguousarray(sliders[again]), th, st, it, qq, dd, max_iter,
                          ll)
            theta[again], status[again], iters[again], q[again], det[again] = th, st, it, qq, dd
            legs[again] = ll
    else:
        # The numba scheme in numpy, the nested one for the poses it misses, as above.
        # (numpy: small batches; its arrays are copied into q and legs)
        theta, status, iters, q[...], det, legs[...] = _fk_joint_numpy(K3, sliders, theta0,
                                                                       max_iter)
        again = np.flatnonzero(status != OK)
        if again.size:
            (theta[again], status[again], iters[again], q[again], det[again],
             legs[again]) = _fk_numpy(K3, sliders[again], theta0[again], max_iter)
    # An attitude with |beta| >= 90 deg is not one of this machine's (SPEC §2).
    status[(status == OK) & (np.abs(theta[:, 1]) >= 0.5 * np.pi)] = WRONG_BRANCH
    status[(status == OK) & (np.sign(det) != home_sign) & (home_sign != 0)] = OTHER_ASSEMBLY
    # Newton may land on alpha or gamma + 2 pi k, the same rotation: answer the angle in
    # [-pi, pi] (only there: a wrap of an angle already inside would round its last bit).
    for c in (0, 2):
        turned = np.abs(theta[:, c]) > np.pi
        if turned.any():
            theta[turned, c] = np.remainder(theta[turned, c] + np.pi, 2 * np.pi) - np.pi
    return theta, status, iters, q, legs


def _continue_from_home(K3, sliders, home_sliders, backend, max_iter, home_sign, steps=16):
    """FK by continuation along the straight slider path from home's sliders.

    Each step starts from the last one's attitude, so the solution stays in the
    working assembly as long as the path does; where a step fails, so does the pose.
    Returns theta, status, iterations, q, legs as :func:`_solve_fk`.
    """
    n = sliders.shape[0]
    theta = np.zeros((n, 3))
    status = np.zeros(n, dtype=np.int64)
    iters = np.zeros(n, dtype=np.int64)
    q = np.full((n, 3, 6), np.nan)
    legs = np.full((n, 3, 6), np.nan)
    live = np.arange(n)
    for k in range(1, steps + 1):
        target = home_sliders + (k / steps) * (sliders[live] - home_sliders)
        th, st, it, qq, ll = _solve_fk(K3, np.ascontiguousarray(target), theta[live], backend,
                                       max_iter, home_sign)
        theta[live], iters[live], q[live], legs[live] = th, iters[live] + it, qq, ll
        status[live] = st
        live = live[st == OK]
    return theta, status, iters, q, legs


def forward_kinematics(machine: Machine, errors: ErrorParameters | None, modules: np.ndarray,
                       *, platform: int = 1, guess: np.ndarray | None = None,
                       backend: str | None = None, max_iter: int = MAX_ITER_FK,
                       check_sizes: bool = True, working_assembly: bool = True,
                       out: tuple[np.ndarray, np.ndarray] | None = None) -> FKResult:
    """Attitude of ``platform`` for given module displacements (SPEC §5).

    Newton on theta with the exact dL/dtheta of the implicit function theorem;
    converged when every slider matches to 1e-9 mm. The answer is the attitude in
    the machine's working assembly (module docstring), the one
    :func:`inverse_kinematics` accepts: a solution found only past a singularity
    from home has status :data:`OTHER_ASSEMBLY`, never OK.

    Parameters
    ----------
    modules : array-like, shape (N, 3) or (3,)
        Module displacements L1..L3, mm (platform-1 slider positions).
    guess : array-like, shape (N, 3) or (3,), optional
        Starting attitudes, rad. Default: the root of home's second-order slider model
        (dL/dtheta and its derivatives at (0, 0, 0)), computed for all poses at once
        (:func:`_predicted_start`). Poses that fail from the start are solved again
        from home, then, if that fails too, by continuation along the straight slider
        path from home's sliders.
    check_sizes, working_assembly : bool
        As in :func:`inverse_kinematics`.
    out : (ndarray, ndarray), optional
        The arrays, shape (N, 3, 6), C-ordered float64, that become the result's ``q``
        and ``legs`` (as in :func:`inverse_kinematics`).
    """
    errors = check_errors(machine, errors, check_sizes=check_sizes)
    platform = _platform(machine, platform)
    mod = _check_modules(modules)
    n = mod.shape[0]
    sliders = mod - machine.slider_offset(platform)
    K3 = leg_constants(machine, errors, platform)
    # Chosen once: the retries below stay on the same backend.
    b = _backend(backend, n, _backends.NUMBA_MIN_POSES_FK)
    home = _home(K3, b)
    home_sign, home_sliders, K3 = home.sign, home.sliders, home.constants
    if not working_assembly:
        home_sign = 0.0              # no assembly test, no prediction, no continuation
    if guess is not None:
        theta0 = np.broadcast_to(check_attitudes(guess, "guess"), (n, 3)).copy()
    elif home_sign != 0:
        theta0 = _predicted_start(home, sliders, b)
    else:
        theta0 = np.zeros((n, 3))
    got = _solve_fk(K3, sliders, theta0, b, max_iter, home_sign, out)
    theta, status, iters, q, legs = got
    other = status == OTHER_ASSEMBLY           # a solution exists, in the other assembly
    retry = np.flatnonzero((status != OK) & (np.abs(theta0).max(axis=1) > 0))
    if retry.size:
        # A poor guess (e.g. an IMU reading with a heading offset): start again from home.
        again = _solve_fk(K3, np.ascontiguousarray(sliders[retry]), np.zeros((retry.size, 3)),
                          b, max_iter, home_sign)
        for a, v in zip(got, again, strict=True):
            a[retry] = v
        other[retry] |= again[1] == OTHER_ASSEMBLY
    hard = np.flatnonzero((status == NOT_CONVERGED) | (status == OTHER_ASSEMBLY))
    if hard.size and home_sign != 0:
        # Far from home, or Newton jumped past a singularity: follow the working assembly.
        again = _continue_from_home(K3, np.ascontiguousarray(sliders[hard]), home_sliders, b,
                                    max_iter, home_sign)
        won = again[1] == OK
        for a, v in zip(got, again, strict=True):
            a[hard[won]] = v[won]
    status[other & (status != OK)] = OTHER_ASSEMBLY
    bad = status != OK
    if bad.any():                   # in place: this call's arrays, or the caller's out
        theta[bad], q[bad], legs[bad] = np.nan, np.nan, np.nan
    return FKResult(theta, status, iters, q, platform, legs)


# ----------------------------------------------------------------------------------------
# exact derivatives


def ik_jacobians(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                 *, platform: int = 1, backend: str | None = None, check_sizes: bool = True,
                 working_assembly: bool = True) -> tuple[IKResult, np.ndarray, np.ndarray]:
    """IK and its exact Jacobians dL/dtheta and dL/deps (SPEC §5).

    Both come from the slider wrench of the leg geometry at the IK solution
    (:func:`hipcal.geometry.leg_geometry`, :func:`hipcal.geometry.dl_deps`).

    Returns
    -------
    ik : IKResult
    dl_dtheta : ndarray, shape (N, 3, 3)
        d(slider i)/d(alpha, beta, gamma), mm/rad.
    dl_deps : ndarray, shape (N, 3, P)
        d(slider i)/d(parameter), mm/mm and mm/rad, P = len(errors.names).
    """
    errors = check_errors(machine, errors, check_sizes=check_sizes)
    ik = inverse_kinematics(machine, errors, attitudes, platform=platform, backend=backend,
                            check_sizes=False, working_assembly=working_assembly)
    ik.raise_on_failure()
    geo = leg_geometry(machine, errors, check_attitudes(attitudes), ik.q, platform=platform)
    return ik, geo.dl_dtheta, dl_deps(machine, errors, geo)


def fk_jacobian(machine: Machine, errors: ErrorParameters | None, modules: np.ndarray,
                *, platform: int = 1, guess: np.ndarray | None = None,
                backend: str | None = None, check_sizes: bool = True
                ) -> tuple[FKResult, np.ndarray]:
    """FK and its exact Jacobian dtheta/deps = -(dL/dtheta)^-1 dL/deps (SPEC §5).

    Returns
    -------
    fk : FKResult
    dtheta_deps : ndarray, shape (N, 3, P)
        rad/mm and rad/rad.
    """
    errors = check_errors(machine, errors, check_sizes=check_sizes)
    fk = forward_kinematics(machine, errors, modules, platform=platform, guess=guess,
                            backend=backend, check_sizes=False)
    fk.raise_on_failure()
    _, dl_dtheta, dl_de = ik_jacobians(machine, errors, fk.attitudes, platform=platform,
                                       backend=backend, check_sizes=False)
    return fk, -np.linalg.solve(dl_dtheta, dl_de)
