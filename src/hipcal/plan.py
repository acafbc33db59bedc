"""Calibration experiment design and predicted accuracy (issue 4; SPEC §7.3, §7.4, §7.7).

Which poses a lab measures decides how accurate the calibrated machine can be.
This module plans them and predicts the result without any measured data.

Candidate pool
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
    puts it for the same module displacements.

Information
    For each pose the whitened, prior-scaled Jacobian rows of the attitude
    residuals of both platforms (:func:`hipcal.identify.attitude_residuals` on a
    noise-free dataset at the nominal machine; columns times the prior std), a
    (3P x 123) block per pose. In these units the ``map`` posterior information
    of a design S is ``I + J_S^T J_S`` and its covariance ``(I + J_S^T J_S)^-1``
    (linearised at the nominal machine). Everything is exact in the row space of
    the pool's Jacobian (rank 54 of 123 for this machine): the other directions
    keep their prior and contribute nothing to any criterion.

Criteria (``d`` is the default)
    ``d``  log det of the posterior information (maximise; well defined below full
           rank thanks to the unit prior).
    ``a``  trace of the posterior covariance of the 123 parameters (minimise).
    ``e``  smallest eigenvalue of the posterior information over the identifiable
           subspace of the pool (maximise); ties, e.g. directions no pose has
           informed yet, are broken by the next eigenvalues (leximin).
    ``o1`` Borm-Menq observability index: geometric mean of the nonzero singular
           values of the scaled Jacobian over sqrt(number of rows) (maximise).
    ``o3`` s_min / s_max over the nonzero singular values (maximise).
    ``o1`` and ``o3`` are data-only indices (no prior); their selection ranks a
    design first by its rank (numerical, 1e-7 of the largest singular value),
    then by the index. With a sensor model (SPEC §7.7) ``d``, ``a`` and ``e`` use
    the marginal posterior of the machine parameters (the sensor parameters are
    nuisance parameters, estimated with them); ``o1``, ``o3`` stay on the machine
    columns.

Selection
    Greedy forward selection of K poses (K given), each step adding the pose with
    the best criterion value (rank-3P updates: log det(I + B Sigma B^T) by the
    matrix determinant lemma, the trace by Sherman-Morrison-Woodbury), then
    Fedorov exchange passes: each chosen pose in turn is replaced by the best pool
    pose when that strictly improves the criterion, until a whole pass changes
    nothing. Exchange finds a local optimum, so for ``d`` and ``a`` (cheap) it is
    also run from 4 seeded random designs and the best result kept. Ties are
    broken by a seeded random priority, so a plan is deterministic for a given
    seed.

Predicted accuracy
    After calibration by ``map`` the remaining model error is the posterior
    uncertainty, prior part included. At an evaluation pose the attitude the model
    predicts for given module displacements is wrong by ``G (eps - eps_hat)``,
    ``G = dtheta/deps = -(dL/dtheta)^-1 dL/deps``, with covariance
    ``G Sigma_eps G^T``. Compensated commands for platform 1 (IK of the
    identified model) put the true platform at the target plus, to first order,
    the same error. Reported per platform and Euler angle: the RMS over the
    evaluation poses (the root of the mean variance) and the 95th percentile of
    the absolute error (of the Gaussian mixture over the poses), separately for
    workspace poses (``random:500``) and the gait (``gait:100``).

    Limitation: the linearisation takes the measured poses at their targets, but
    they are where the *uncalibrated* machine goes (up to ~1 deg away). A design
    badly conditioned off its own poses feels that: for the paper's ``gait:10``
    the compensated accuracy along the gait comes out 1.3-2x worse in Monte Carlo
    (:func:`monte_carlo_accuracy`) than predicted; for well-spread (D-optimal)
    designs prediction and simulation agree within ~10 %.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import erf

from hipcal.data import Dataset, dataset_from_arrays
from hipcal.errors import InputError, SolveError
from hipcal.estimators import estimate
from hipcal.identify import DEFAULT_NOISE_DEG, attitude_residuals, identifiability
from hipcal.kinematics import OK, forward_kinematics, ik_jacobians, inverse_kinematics
from hipcal.limits import joint_usage, socket_axes, u_neutral_axes
from hipcal.machine import Machine
from hipcal.motion import poses_from_spec
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import SENSOR_MODELS, sensor_layout, sensor_model
from hipcal.transforms import body_rates, wrap_angle

__all__ = [
    "CRITERIA", "CRITERION_NAMES", "DEFAULT_POOL", "DEFAULT_EVALUATION", "PAPER_PLAN",
    "REJECTION_REASONS", "REFERENCE_SIGMA_DEG",
    "Pool", "candidate_pool", "Information", "pose_information", "DesignScores",
    "design_scores", "Selection", "select_poses", "Plan", "plan_poses",
    "PoseSetAccuracy", "Prediction", "predict_accuracy", "predicted_for_dataset",
    "MonteCarloAccuracy", "monte_carlo_accuracy",
]

#: Selection criteria (lower case), in the order ``hipcal plan --help`` lists them.
CRITERIA: tuple[str, ...] = ("d", "a", "e", "o1", "o3")
CRITERION_NAMES: dict[str, str] = {
    "d": "D-optimal: log det of the posterior information (maximise)",
    "a": "A-optimal: trace of the posterior covariance (minimise)",
    "e": "E-optimal: smallest eigenvalue of the posterior information (maximise)",
    "o1": "O1 (Borm-Menq): geometric mean of the singular values / sqrt(rows) (maximise)",
    "o3": "O3: smallest / largest singular value (maximise)",
}
DEFAULT_POOL = "random:2000"
#: Evaluation pose sets of a prediction: the workspace box and the gait.
DEFAULT_EVALUATION: tuple[str, ...] = ("random:500", "gait:100")
#: Seed of the random evaluation poses (apart from the pool's default seed 0).
EVALUATION_SEED = 7919
#: The paper's calibration poses (10 samples of the gait), for comparison.
PAPER_PLAN = "gait:10"
PAPER_LAW = "iso14242-paper"
#: Why a candidate pose can be rejected, in report order.
REJECTION_REASONS: tuple[str, ...] = (
    "unreachable", "S-joint rotation", "U-joint deflection", "stroke", "conditioning")
#: Std of a reference row (an absolute attitude from a fixture), deg (SPEC §7.7).
REFERENCE_SIGMA_DEG = 0.01
#: Sensor models a plan can assume (drift needs the timing of a real run).
PLAN_SENSORS: tuple[str, ...] = tuple(n for n, m in SENSOR_MODELS.items() if m.plannable)
#: Relative rank threshold on singular values (as :func:`hipcal.identify.identifiability`).
_RTOL = 1e-7
#: Relative tolerance below which two criterion values count as equal.
_TIE = 1e-9
#: Prior precision standing in for a flat prior (headings) inside the selection, in
#: units of the 1-deg scale of those parameters (std 1000 deg).
_FLAT = 1e-6
_CHUNK = 256
#: Random exchange starts besides the greedy one, for the cheap criteria d and a.
_RESTARTS = 4
#: A Monte-Carlo fit whose whitened residual RMS exceeds this is a failed fit.
_MC_MAX_FIT_RMS = 5.0

Progress = Callable[[str, int, int], None]


def _say(progress: Progress | None, stage: str, done: int, total: int) -> None:
    if progress is not None:
        progress(stage, done, total)


def _check_noise(noise_deg: float, repeats: int) -> tuple[float, int]:
    if not (isinstance(noise_deg, int | float) and math.isfinite(noise_deg) and noise_deg > 0):
        raise InputError(f"--noise-deg must be > 0, got {noise_deg}")
    if isinstance(repeats, bool) or int(repeats) != repeats or repeats < 1:
        raise InputError(f"--repeats must be a positive integer, got {repeats}")
    return float(noise_deg), int(repeats)


def _check_sensor(sensor: str, reference: str | None) -> None:
    if sensor not in SENSOR_MODELS:
        raise InputError(f"--sensor must be one of {', '.join(SENSOR_MODELS)}, got {sensor!r}")
    if sensor not in PLAN_SENSORS:
        raise InputError(f"--sensor {sensor} cannot be planned: the drift depends on the timing "
                         f"of a real run; plan with one of {', '.join(PLAN_SENSORS)}")
    if reference not in (None, "home"):
        raise InputError(f"--reference must be 'home', got {reference!r}")


# ----------------------------------------------------------------------------------------
# candidate pool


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


def _platform_attitudes(machine: Machine, modules: np.ndarray, guess: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Nominal FK of every platform at ``modules``: (N, P, 3) rad and an ok mask (N,)."""
    n, P = modules.shape[0], machine.n_platforms
    out = np.full((n, P, 3), np.nan)
    ok = np.isfinite(modules).all(axis=1)
    out[:, 0] = np.where(ok[:, None], guess, np.nan)
    for j in range(2, P + 1):
        if ok.any():
            fk = forward_kinematics(machine, None, modules[ok], platform=j, guess=guess[ok])
            out[ok, j - 1] = fk.attitudes
        ok &= np.isfinite(out[:, j - 1]).all(axis=1)
    return out, ok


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
    n, P = att.shape[0], machine.n_platforms
    sock = socket_axes(machine)
    u1 = joint_usage(machine, None, att, platform=1, axes=(sock, u_neutral_axes(machine, 1)))
    modules = u1.modules
    plat, reach = _platform_attitudes(machine, modules, att)
    usages = [u1]
    for j in range(2, P + 1):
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


# ----------------------------------------------------------------------------------------
# information


def _design_dataset(machine: Machine, modules: np.ndarray, platform_attitudes: np.ndarray,
                    reference: str | None, sensor: str,
                    reference_sigma_deg: float = REFERENCE_SIGMA_DEG) -> Dataset:
    """A noise-free dataset of a design at the nominal machine, reference rows last."""
    P = machine.n_platforms
    mod, att = np.asarray(modules, float), np.asarray(platform_attitudes, float)
    n = mod.shape[0]
    ref = np.zeros(n, dtype=int)
    sigma = np.full(n, np.nan)
    if reference == "home":
        home = inverse_kinematics(machine, None, np.zeros((1, 3)), platform=1)
        home.raise_on_failure("home pose")
        hatt, ok = _platform_attitudes(machine, home.modules, np.zeros((1, 3)))
        if not ok.all():
            raise InputError("the home pose is not reachable for every platform")
        ref_att = np.full((P, P, 3), np.nan)
        for j in range(P):
            ref_att[j, j] = hatt[0, j]
        mod = np.vstack([mod, np.repeat(home.modules, P, axis=0)])
        att = np.concatenate([att, ref_att])
        ref = np.concatenate([ref, np.ones(P, dtype=int)])
        sigma = np.concatenate([sigma, np.full(P, math.radians(reference_sigma_deg))])
    use_run = sensor != "ideal" or reference is not None
    return dataset_from_arrays(modules_mm=mod, attitudes=att, reference=ref, sigma=sigma,
                               run=np.ones(mod.shape[0], dtype=int) if use_run else None,
                               source="<plan>")


@dataclass(frozen=True, eq=False)
class Information:
    """Whitened, prior-scaled attitude Jacobian rows of every pool pose (:func:`pose_information`).

    Attributes
    ----------
    blocks : ndarray, shape (N, 3P, n_params)
        Rows of pose k: d(residual / sigma)/d(eps / sigma_prior), platform-major
        (platform 1 alpha-, beta-, gamma-axis of the rotation vector, then platform 2).
    sensor_blocks : ndarray, shape (N, 3P, Q)
        Rows with respect to the sensor parameters (scaled by
        :attr:`hipcal.sensor.SensorLayout.scale`); Q = 0 for ideal sensors.
    fixed : ndarray, shape (F, n_params)
        Rows every design shares (reference rows), same units.
    fixed_sensor : ndarray, shape (F, Q)
    sensor_names : tuple of str
        The sensor parameters (one run: one heading per IMU).
    sensor_prior : ndarray of bool, shape (Q,)
        True where the sensor parameter has a finite prior (unit std in scaled units),
        False for a flat prior (headings).
    basis : ndarray, shape (n_params, r)
        Orthonormal basis of the row space of the pool's Jacobian (with the fixed rows).
    names : tuple of str
    noise_deg : float
    repeats : int
    sensor : str
    reference : str or None
    """

    blocks: np.ndarray
    sensor_blocks: np.ndarray
    fixed: np.ndarray
    fixed_sensor: np.ndarray
    sensor_names: tuple[str, ...]
    sensor_prior: np.ndarray
    basis: np.ndarray
    names: tuple[str, ...]
    noise_deg: float
    repeats: int
    sensor: str
    reference: str | None

    @property
    def rank(self) -> int:
        """Dimension of the identifiable subspace of the pool."""
        return int(self.basis.shape[1])

    def __len__(self) -> int:
        return int(self.blocks.shape[0])


def _scaled_rows(machine: Machine, ds: Dataset, noise: float, sensor: str
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[str, ...], np.ndarray]:
    """Whitened prior-scaled rows of ``ds``: (K, 3P, n) machine, (K, 3P, Q) sensor, rows."""
    names = parameter_names(machine.n_platforms)
    layout = sensor_layout(sensor, ds)
    res = attitude_residuals(machine, ErrorParameters.zeros(machine.n_platforms), ds,
                             noise=noise, sensor=layout)
    K, P = ds.n_groups, ds.n_platforms
    je = res.jac * prior_std(machine, names)
    q = layout.size
    b = np.zeros((K, 3 * P, len(names)))
    bs = np.zeros((K, 3 * P, q))
    g, j, a = res.rows.T
    b[g, 3 * j + a] = je
    if q:
        bs[g, 3 * j + a] = res.jac_sensor * layout.scale
    return b, bs, res.rows, layout.names, np.isfinite(layout.prior)


def pose_information(machine: Machine, pool: Pool, *, noise_deg: float = DEFAULT_NOISE_DEG,
                     repeats: int = 1, sensor: str = "ideal", reference: str | None = None
                     ) -> Information:
    """Per-pose information of a pool: whitened, prior-scaled Jacobian blocks.

    The Jacobian is that of :func:`hipcal.identify.attitude_residuals` at the
    nominal machine on a noise-free dataset of all pool poses (module
    displacements = nominal IK, attitudes = nominal FK, both platforms measured),
    whitened by the std of a group mean (``noise_deg / sqrt(repeats)``), columns
    times :func:`hipcal.params.prior_std`.

    Parameters
    ----------
    machine : Machine
    pool : Pool
    noise_deg : float
        Attitude std of one measurement row, deg.
    repeats : int
        Rows averaged per group.
    sensor : {"ideal", "imu", "imu+tilt"}
        Attitude sensor model (SPEC §7.7); all pool poses count as one run.
    reference : {"home"}, optional
        One reference row per platform at home (std :data:`REFERENCE_SIGMA_DEG`),
        shared by every design (:attr:`Information.fixed`).
    """
    noise_deg, repeats = _check_noise(noise_deg, repeats)
    _check_sensor(sensor, reference)
    ds = _design_dataset(machine, pool.modules, pool.platform_attitudes, reference, sensor)
    noise = math.radians(noise_deg) / math.sqrt(repeats)
    b, bs, _, snames, sprior = _scaled_rows(machine, ds, noise, sensor)
    n = len(pool)
    blocks, sblocks = b[:n], bs[:n]
    n_fixed = (b.shape[0] - n) * b.shape[1]
    fixed = b[n:].reshape(n_fixed, b.shape[2])
    fixed_s = bs[n:].reshape(n_fixed, bs.shape[2])
    live = np.abs(fixed).sum(axis=1) + np.abs(fixed_s).sum(axis=1) > 0
    fixed, fixed_s = fixed[live], fixed_s[live]
    # Row space from the Gram matrix (a 123 x 123 eigenproblem: an SVD of the stacked
    # (3P N) x 123 rows costs ~20x more). Structurally null directions come out near
    # 1e-8 of the largest singular value, identifiable ones above 1e-6 for these pools.
    rows = blocks.reshape(-1, b.shape[2])
    gram = np.einsum("kra,krb->ab", blocks, blocks) + fixed.T @ fixed
    w, vec = np.linalg.eigh(gram)
    sv = np.sqrt(np.clip(w[::-1], 0.0, None))
    vec = vec[:, ::-1]
    r = int(np.sum(sv > _RTOL * sv[0])) if rows.size and sv[0] > 0 else 0
    return Information(blocks=blocks, sensor_blocks=sblocks, fixed=fixed, fixed_sensor=fixed_s,
                       sensor_names=snames, sensor_prior=sprior, basis=vec[:, :r],
                       names=parameter_names(machine.n_platforms), noise_deg=noise_deg,
                       repeats=repeats, sensor=sensor, reference=reference)


# ----------------------------------------------------------------------------------------
# selection engine


def _slogdet(a: np.ndarray) -> np.ndarray:
    sign, val = np.linalg.slogdet(a)
    return np.where(sign > 0, val, -np.inf)


def _sym_inv(a: np.ndarray) -> np.ndarray:
    out = np.linalg.inv(a)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


class _Engine:
    """Criterion values of designs in the reduced, augmented parameter space.

    Parameters are x = [V^T eps_scaled (r); sensor_scaled (q)]; the prior
    precision is 1 except for flat sensor priors (:data:`_FLAT`).
    """

    def __init__(self, info: Information, criterion: str) -> None:
        self.criterion = criterion
        v = info.basis
        self.r = r = v.shape[1]
        self.q = info.sensor_blocks.shape[2]
        self.n_params = len(info.names)
        be = info.blocks @ v
        self.rows_e = be                                          # (N, R, r)
        self.B = np.concatenate([be, info.sensor_blocks], axis=2)  # (N, R, n)
        fe = info.fixed @ v
        self.fixed_e = fe
        f = np.concatenate([fe, info.fixed_sensor], axis=1)
        prior = np.concatenate([np.ones(r), np.where(info.sensor_prior, 1.0, _FLAT)])
        self.info0 = np.diag(prior) + f.T @ f
        self.n_rows = int((np.abs(info.blocks).sum(axis=2) > 0).sum(axis=1).max(initial=0))

    def gram(self, i: int) -> np.ndarray:
        return self.B[i].T @ self.B[i]

    def information(self, sel: Sequence[int]) -> np.ndarray:
        out = self.info0.copy()
        for i in sel:
            out += self.gram(i)
        return out

    # -- keys: a row per candidate, compared lexicographically (larger is better)

    def keys(self, base: np.ndarray, base_sel: Sequence[int], cand: np.ndarray) -> np.ndarray:
        """Criterion key of (base design + each candidate), shape (len(cand), L)."""
        c = self.criterion
        if c in ("o1", "o3"):
            return self._keys_o(base_sel, cand)
        r, q = self.r, self.q
        sig = _sym_inv(base)
        sig_s = _sym_inv(base[r:, r:]) if (c == "d" and q) else None
        out = []
        for k in range(0, cand.size, _CHUNK):
            b = self.B[cand[k:k + _CHUNK]]                    # (m, R, n)
            bs = b @ sig                                      # (m, R, n)
            m = np.eye(b.shape[1]) + bs @ np.swapaxes(b, 1, 2)
            if c == "d":
                g = _slogdet(m)
                if sig_s is not None:
                    bq = b[:, :, r:]
                    g = g - _slogdet(np.eye(b.shape[1]) + bq @ sig_s @ np.swapaxes(bq, 1, 2))
                out.append(g[:, None])
            elif c == "a":
                ue = bs[:, :, :r]
                x = ue @ np.swapaxes(ue, 1, 2)
                gain = np.trace(np.linalg.solve(m, x), axis1=1, axis2=2)
                out.append(gain[:, None])
            else:                                              # e: leximin of eigenvalues
                ue = bs[:, :, :r]
                new = sig[:r, :r][None] - np.swapaxes(ue, 1, 2) @ np.linalg.solve(m, ue)
                mu = np.linalg.eigvalsh(0.5 * (new + np.swapaxes(new, 1, 2)))
                out.append(1.0 / mu[:, ::-1])
        keys = np.concatenate(out) if out else np.zeros((0, 1))
        if c == "d":
            keys = keys + self._logdet(base)
        elif c == "a":
            keys = -(np.trace(sig[:r, :r]) + (self.n_params - r) - keys)
        return keys

    def _logdet(self, info: np.ndarray) -> float:
        val = float(_slogdet(info))
        if self.q:
            val -= float(_slogdet(info[self.r:, self.r:]))
        return val

    def _keys_o(self, base_sel: Sequence[int], cand: np.ndarray) -> np.ndarray:
        rows = np.vstack([self.rows_e[list(base_sel)].reshape(-1, self.r), self.fixed_e])
        out = []
        for k in range(0, cand.size, _CHUNK):
            b = self.rows_e[cand[k:k + _CHUNK]]
            stack = np.concatenate([np.broadcast_to(rows, (b.shape[0],) + rows.shape), b], axis=1)
            s = np.linalg.svd(stack, compute_uv=False)
            out.append(_o_keys(s, stack.shape[1], self.criterion))
        return np.concatenate(out) if out else np.zeros((0, 2))


def _o_keys(s: np.ndarray, m_rows: int, criterion: str) -> np.ndarray:
    """(rank, index) from singular values (M, k), descending."""
    smax = s[:, :1]
    nz = s > _RTOL * np.maximum(smax, 1e-300)
    rank = nz.sum(axis=1)
    if criterion == "o1":
        logs = np.where(nz, np.log(np.where(nz, s, 1.0)), 0.0)
        val = logs.sum(axis=1) / np.maximum(rank, 1) - 0.5 * math.log(max(m_rows, 1))
    else:
        smin = np.take_along_axis(s, np.maximum(rank - 1, 0)[:, None], axis=1)[:, 0]
        val = np.where(rank > 0, smin / np.maximum(s[:, 0], 1e-300), 0.0)
    return np.stack([rank.astype(float), np.where(rank > 0, val, -np.inf)], axis=1)


def _best(keys: np.ndarray, priority: np.ndarray) -> int:
    """Row of the lexicographically largest key; ties (within :data:`_TIE`) by priority."""
    cand = np.argsort(priority, kind="stable")
    for col in range(keys.shape[1]):
        v = keys[cand, col]
        top = v.max()
        if not np.isfinite(top):
            continue
        cand = cand[v >= top - _TIE * max(1.0, abs(top))]
        if cand.size == 1:
            break
    return int(cand[0])


def _better(a: np.ndarray, b: np.ndarray) -> bool:
    """a strictly better than b, lexicographically with tolerance :data:`_TIE`."""
    for x, y in zip(a, b, strict=True):
        tol = _TIE * max(1.0, abs(y) if np.isfinite(y) else 1.0)
        if x > y + tol:
            return True
        if x < y - tol:
            return False
    return False


@dataclass(frozen=True)
class DesignScores:
    """Every criterion of one design (:func:`design_scores`), prior-scaled units.

    Attributes
    ----------
    log_det : float
        log det of the (marginal) posterior information of the machine parameters.
    a_trace : float
        Trace of their posterior covariance (all parameters; the unidentifiable
        ones count 1 each).
    e_min : float
        Smallest eigenvalue of the posterior information over the identifiable
        subspace of the pool.
    o1, o3 : float
        Observability indices of the data Jacobian (machine columns).
    rank : int
        Numerical rank of the data Jacobian (machine columns, 1e-7 relative).
    condition : float
        s_max / s_rank of the data Jacobian.
    n_rows : int
        Scalar measurements.
    """

    log_det: float
    a_trace: float
    e_min: float
    o1: float
    o3: float
    rank: int
    condition: float
    n_rows: int

    def value(self, criterion: str) -> float:
        """The value of ``criterion`` (``a``: the trace, to be minimised)."""
        return {"d": self.log_det, "a": self.a_trace, "e": self.e_min, "o1": self.o1,
                "o3": self.o3}[criterion]


def _scores(engine: _Engine, sel: Sequence[int]) -> DesignScores:
    r = engine.r
    info = engine.information(sel)
    sig = _sym_inv(info)
    mu = np.linalg.eigvalsh(sig[:r, :r]) if r else np.ones(1)
    rows = np.vstack([engine.rows_e[list(sel)].reshape(-1, r), engine.fixed_e])
    live = np.abs(rows).sum(axis=1) > 0
    s = np.linalg.svd(rows, compute_uv=False) if rows.size else np.zeros(1)
    rank = int(np.sum(s > _RTOL * s[0])) if s[0] > 0 else 0
    m = int(live.sum())
    o1 = float(math.exp(np.log(s[:rank]).mean()) / math.sqrt(m)) if rank else 0.0
    return DesignScores(
        log_det=engine._logdet(info),
        a_trace=float(np.trace(sig[:r, :r]) + engine.n_params - r),
        e_min=float(1.0 / mu.max()), o1=o1, o3=float(s[rank - 1] / s[0]) if rank else 0.0,
        rank=rank, condition=float(s[0] / s[rank - 1]) if rank else math.inf, n_rows=m)


def design_scores(info: Information, indices: Sequence[int]) -> DesignScores:
    """All criteria of the design made of pool poses ``indices`` (and the fixed rows)."""
    idx = np.asarray(indices, dtype=int)
    if idx.size and (idx.min() < 0 or idx.max() >= len(info)):
        raise InputError(f"pose indices must be in 0..{len(info) - 1}")
    return _scores(_Engine(info, "d"), idx.tolist())


@dataclass(frozen=True)
class Selection:
    """Result of :func:`select_poses`, in the manner of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    indices : ndarray of int, shape (K,)
        Chosen pool poses, in selection order (exchanges replace in place).
    criterion : str
    value : float
        The criterion value of the final design (``DesignScores.value``).
    greedy_value : float
        After the greedy stage.
    starts : int
        Exchange starts (the greedy design and random ones); the best is kept.
    scores : DesignScores
    swaps : int
        Exchanges made, over all starts.
    passes : int
        Exchange passes run, over all starts.
    converged : bool
        For the kept design, a whole pass found no improving swap.
    seed : int
    time_s : float
    """

    indices: np.ndarray
    criterion: str
    value: float
    greedy_value: float
    scores: DesignScores
    swaps: int
    passes: int
    converged: bool
    seed: int
    time_s: float
    starts: int = 1


def select_poses(info: Information, groups: int, criterion: str = "d", *, seed: int = 0,
                 max_passes: int = 100, restarts: int | None = None,
                 progress: Progress | None = None) -> Selection:
    """Choose ``groups`` pool poses maximising an information criterion.

    Greedy forward selection, then Fedorov exchange passes until no swap of a
    chosen pose for a pool pose improves the criterion (or ``max_passes``); the
    exchange is also run from ``restarts`` seeded random designs and the best
    result is kept (exchange finds local optima). See the module docstring for
    the criteria.

    Parameters
    ----------
    info : Information
    groups : int
        K, 1 <= K <= len(info); every pool pose is used at most once.
    criterion : {"d", "a", "e", "o1", "o3"}
    seed : int
        Seed of the tie-breaking priority.
    max_passes : int
        Exchange passes at most, per start.
    restarts : int, optional
        Random starts besides the greedy one; default 4 for ``d`` and ``a`` (cheap),
        0 for ``e``, ``o1``, ``o3`` (a start costs seconds on 2000 poses).
    progress : callable(stage, done, total), optional

    Raises
    ------
    InputError
        Bad K or criterion.
    """
    t0 = time.perf_counter()
    crit = str(criterion).strip().lower()
    if crit not in CRITERIA:
        raise InputError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    n = len(info)
    if isinstance(groups, bool) or int(groups) != groups or groups < 1:
        raise InputError(f"--groups must be a positive integer, got {groups}")
    groups = int(groups)
    if groups > n:
        raise InputError(f"--groups {groups} exceeds the {n} feasible poses of the pool")
    if restarts is None:
        restarts = _RESTARTS if crit in ("d", "a") else 0
    if isinstance(restarts, bool) or int(restarts) != restarts or restarts < 0:
        raise InputError(f"restarts must be an integer >= 0, got {restarts}")
    eng = _Engine(info, crit)
    rng = np.random.default_rng(seed)
    priority = rng.permutation(n)
    sel: list[int] = []
    base = eng.info0.copy()
    for step in range(groups):
        avail = np.setdiff1d(np.arange(n), sel)
        keys = eng.keys(base, sel, avail)
        c = int(avail[_best(keys, priority[avail])])
        sel.append(c)
        base = base + eng.gram(c)
        _say(progress, "greedy selection", step + 1, groups)
    greedy = _scores(eng, sel).value(crit)
    starts = [sel] + [rng.choice(n, groups, replace=False).tolist()
                      for _ in range(int(restarts) if groups < n else 0)]
    best: tuple[list[int], DesignScores, bool] | None = None
    swaps = passes = 0
    for k, start in enumerate(starts):
        stage = "exchange passes" if k == 0 else f"exchange passes (restart {k})"
        found, nswap, npass, conv = _exchange(eng, list(start), priority, max_passes,
                                              progress, stage)
        swaps, passes = swaps + nswap, passes + npass
        sc = _scores(eng, found)
        if best is None or _better(_design_key(sc, crit), _design_key(best[1], crit)):
            best = (found, sc, conv)
    assert best is not None
    sel, scores, converged = best
    return Selection(indices=np.array(sel, dtype=int), criterion=crit, value=scores.value(crit),
                     greedy_value=greedy, scores=scores, swaps=swaps, passes=passes,
                     converged=converged, seed=int(seed), time_s=time.perf_counter() - t0,
                     starts=len(starts))


def _design_key(sc: DesignScores, crit: str) -> np.ndarray:
    """Comparable key of a whole design (larger is better)."""
    return np.array({"d": (sc.log_det,), "a": (-sc.a_trace,), "e": (sc.e_min,),
                     "o1": (sc.rank, sc.o1), "o3": (sc.rank, sc.o3)}[crit], dtype=float)


def _exchange(eng: _Engine, sel: list[int], priority: np.ndarray, max_passes: int,
              progress: Progress | None, stage: str) -> tuple[list[int], int, int, bool]:
    """Fedorov exchange passes from ``sel``: (design, swaps, passes, converged)."""
    n = priority.size
    swaps = passes = 0
    while passes < max_passes:
        passes += 1
        changed = 0
        info_sel = eng.information(sel)        # from scratch each pass: no update drift
        for p in range(len(sel)):
            i = sel[p]
            rest = sel[:p] + sel[p + 1:]
            base = info_sel - eng.gram(i)
            avail = np.setdiff1d(np.arange(n), rest)
            keys = eng.keys(base, rest, avail)
            k = _best(keys, priority[avail])
            c = int(avail[k])
            if c != i and _better(keys[k], keys[int(np.searchsorted(avail, i))]):
                sel[p] = c
                info_sel = base + eng.gram(c)
                changed += 1
        swaps += changed
        _say(progress, stage, passes, max_passes if changed else passes)
        if not changed:
            return sel, swaps, passes, True
    return sel, swaps, passes, False


# ----------------------------------------------------------------------------------------
# plan


@dataclass(frozen=True, eq=False)
class Plan:
    """A calibration plan (:func:`plan_poses`): the poses to measure and how they were chosen.

    Attributes
    ----------
    attitudes : ndarray, shape (K, 3)
        Target attitudes of platform 1, rad.
    modules : ndarray, shape (K, 3)
        Nominal module displacements to command, mm.
    platform_attitudes : ndarray, shape (K, P, 3)
        Where each platform goes (nominal machine), rad.
    selection : Selection
    pool : Pool
    noise_deg : float
    repeats : int
    sensor : str
    reference : str or None
        ``"home"``: the plan ends with one reference row per platform at home
        (a fixture pins one platform at a time, SPEC §7.7).
    time_s : float
        Wall time of the whole plan (pool, Jacobians, selection).
    """

    attitudes: np.ndarray
    modules: np.ndarray
    platform_attitudes: np.ndarray
    selection: Selection
    pool: Pool
    noise_deg: float
    repeats: int
    sensor: str
    reference: str | None
    time_s: float

    @property
    def groups(self) -> int:
        return int(self.attitudes.shape[0])

    @property
    def criterion(self) -> str:
        return self.selection.criterion

    def table(self, machine: Machine) -> tuple[list[str], list[list[object]]]:
        """CSV header and columns: ``group,alpha_deg,beta_deg,gamma_deg,L1_mm,L2_mm,L3_mm``.

        With reference rows, two more columns: ``reference`` (1 on the rows where a
        fixture pins platform ``reference_platform`` at home) and
        ``reference_platform``.
        """
        deg = np.rad2deg(self.attitudes)
        mod = self.modules
        k = self.groups
        header = ["group", "alpha_deg", "beta_deg", "gamma_deg", "L1_mm", "L2_mm", "L3_mm"]
        group = list(range(1, k + 1))
        ref: list[object] = [0] * k
        refp: list[object] = [""] * k
        if self.reference == "home":
            home = inverse_kinematics(machine, None, np.zeros((1, 3)), platform=1).modules
            for j in range(machine.n_platforms):
                deg = np.vstack([deg, np.zeros((1, 3))])
                mod = np.vstack([mod, home])
                group.append(k + j + 1)
                ref.append(1)
                refp.append(j + 1)
        cols: list[list[object]] = [group] + [list(map(float, deg[:, a])) for a in range(3)] + \
            [list(map(float, mod[:, a])) for a in range(3)]
        if self.reference == "home":
            header += ["reference", "reference_platform"]
            cols += [ref, refp]
        return header, cols


def plan_poses(machine: Machine, groups: int, *, pool: str | Pool = DEFAULT_POOL,
               criterion: str = "d", seed: int = 0, noise_deg: float = DEFAULT_NOISE_DEG,
               repeats: int = 1, sensor: str = "ideal", reference: str | None = None,
               law: str = PAPER_LAW, stroke: tuple[float, float] | None = None,
               min_inv_condition: float | None = None, max_passes: int = 100,
               progress: Progress | None = None) -> Plan:
    """Plan ``groups`` calibration poses: feasible pool, information, selection.

    Parameters
    ----------
    machine : Machine
    groups : int
        K, the number of pose groups to measure.
    pool : str or Pool
        Pose set of the candidates (:func:`candidate_pool`), or a pool.
    criterion : {"d", "a", "e", "o1", "o3"}
    seed : int
        Seed of ``random:N`` pools and of the tie-breaking.
    noise_deg, repeats :
        Attitude std of one row (deg) and rows per group.
    sensor : {"ideal", "imu", "imu+tilt"}
        Sensor model of the calibration (SPEC §7.7): its nuisance parameters are
        accounted for in ``d``, ``a`` and ``e``.
    reference : {"home"}, optional
        Add one reference row per platform at home to the plan.
    law, stroke, min_inv_condition :
        Passed to :func:`candidate_pool`.
    max_passes : int
        Exchange passes at most.
    progress : callable(stage, done, total), optional

    Raises
    ------
    InputError
        Bad K (< 1 or more than the feasible poses), pool, criterion or option.
    """
    t0 = time.perf_counter()
    crit = str(criterion).strip().lower()
    if crit not in CRITERIA:
        raise InputError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if isinstance(groups, bool) or int(groups) != groups or groups < 1:
        raise InputError(f"--groups must be a positive integer, got {groups}")
    _check_noise(noise_deg, repeats)
    _check_sensor(sensor, reference)
    if not isinstance(pool, Pool):
        _say(progress, "candidate pool", 0, 1)
        pool = candidate_pool(machine, pool, seed=seed, law=law, stroke=stroke,
                              min_inv_condition=min_inv_condition)
        _say(progress, "candidate pool", 1, 1)
    if groups > len(pool):
        raise InputError(f"--groups {groups} exceeds the {len(pool)} feasible poses of pool "
                         f"{pool.spec}")
    _say(progress, "information", 0, 1)
    info = pose_information(machine, pool, noise_deg=noise_deg, repeats=repeats, sensor=sensor,
                            reference=reference)
    _say(progress, "information", 1, 1)
    sel = select_poses(info, groups, crit, seed=seed, max_passes=max_passes, progress=progress)
    idx = sel.indices
    return Plan(attitudes=pool.attitudes[idx], modules=pool.modules[idx],
                platform_attitudes=pool.platform_attitudes[idx], selection=sel, pool=pool,
                noise_deg=float(noise_deg), repeats=int(repeats), sensor=sensor,
                reference=reference, time_s=time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------
# predicted accuracy


@dataclass(frozen=True, eq=False)
class PoseSetAccuracy:
    """Predicted (or Monte-Carlo) attitude error after calibration on one pose set, deg.

    Attributes
    ----------
    name : str
        ``workspace random:500``, ``gait gait:100``, a file name, ...
    attitudes : ndarray, shape (N, 3)
        The evaluation poses (platform-1 targets), rad.
    std_deg : ndarray, shape (N, P, 3) or None
        Per pose, the posterior std of each platform's model attitude (prediction
        only).
    rms_deg : ndarray, shape (P, 3)
        RMS over the poses of the error of each platform's model attitude at given
        module displacements (alpha, beta, gamma).
    p95_deg : ndarray, shape (P, 3)
        95th percentile of the absolute error.
    compensated_rms_deg, compensated_p95_deg : ndarray, shape (3,)
        Platform 1 under compensated commands (the identified model's IK): the
        target-attitude error of the true machine. In a prediction, to first
        order the platform-1 row of ``rms_deg`` / ``p95_deg``.
    n : int
        Evaluation poses (feasible ones of the set).
    """

    name: str
    attitudes: np.ndarray
    std_deg: np.ndarray | None
    rms_deg: np.ndarray
    p95_deg: np.ndarray
    compensated_rms_deg: np.ndarray
    compensated_p95_deg: np.ndarray
    n: int


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted accuracy of a calibration design (:func:`predict_accuracy`).

    Attributes
    ----------
    evaluations : tuple of PoseSetAccuracy
        One per evaluation pose set (default: workspace ``random:500``, gait ``gait:100``).
    covariance : ndarray, shape (n_params, n_params)
        Linearised posterior covariance of the machine parameters after ``map``
        (mm, rad): the remaining model error, prior part included.
    posterior_std : ndarray, shape (n_params,)
        Its diagonal's root (mm, rad).
    names : tuple of str
    home_std_deg : ndarray, shape (P, 3)
        Posterior std of each platform's absolute attitude at home, deg (the frame
        uncertainty, SPEC §7.7).
    log_det : float
        log det of the (marginal) posterior information, prior-scaled units.
    rank, condition : int, float
        Of the design, as :func:`hipcal.identify.identifiability` reports them
        (with the sensor model, after projecting out the sensor parameters).
    n_groups : int
        Groups (poses) of the design, reference rows included.
    n_measurements : int
        Scalar attitude measurements.
    noise_deg : float
    repeats : int
    sensor : str
    reference : str or None
    heldout : PoseSetAccuracy or None
        :func:`predicted_for_dataset` only: leave-one-group-out prediction of the
        held-out measurements (model error plus measurement noise), comparable to
        the held-out metrics of ``hipcal calibrate``.
    """

    evaluations: tuple[PoseSetAccuracy, ...]
    covariance: np.ndarray
    posterior_std: np.ndarray
    names: tuple[str, ...]
    home_std_deg: np.ndarray
    log_det: float
    rank: int
    condition: float
    n_groups: int
    n_measurements: int
    noise_deg: float
    repeats: int
    sensor: str
    reference: str | None
    heldout: PoseSetAccuracy | None = None

    def __getitem__(self, name: str) -> PoseSetAccuracy:
        """The evaluation whose name or pose-set spec is ``name``."""
        for e in self.evaluations:
            if name in (e.name, e.name.split(" ", 1)[-1]):
                return e
        raise KeyError(name)

    def summary_lines(self) -> list[str]:
        """Plain-text lines: per evaluation set, platform: RMS and p95 per axis."""
        lines = [f"rank {self.rank}, condition number {self.condition:.3g}, log det "
                 f"{self.log_det:.2f} ({self.n_measurements} scalar measurements, noise "
                 f"{self.noise_deg:g} deg x {self.repeats} repeat(s), sensor {self.sensor})"]
        for e in self.evaluations + ((self.heldout,) if self.heldout is not None else ()):
            for j in range(e.rms_deg.shape[0]):
                lines.append(f"{e.name} ({e.n} poses), platform {j + 1}: RMS "
                             + " / ".join(f"{x:.4f}" for x in e.rms_deg[j]) + ", p95 "
                             + " / ".join(f"{x:.4f}" for x in e.p95_deg[j]) + " deg")
        return lines


def _abs_quantile(std: np.ndarray, q: float = 0.95) -> np.ndarray:
    """q-quantile of |x| for x drawn from the mixture over axis 0 of N(0, std^2)."""
    s = np.maximum(np.asarray(std, dtype=float), 1e-300)
    lo = np.zeros(s.shape[1:])
    hi = 3.0 * s.max(axis=0)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        frac = erf(mid[None] / (s * math.sqrt(2.0))).mean(axis=0)
        below = frac < q
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def _posterior(machine: Machine, ds: Dataset, noise: float, sensor: str
               ) -> tuple[np.ndarray, float, int]:
    """Posterior covariance (mm, rad) of the machine parameters after map, log det, rows."""
    b, bs, rows, _, sprior = _scaled_rows(machine, ds, noise, sensor)
    p = b.shape[2]
    j = np.concatenate([b, bs], axis=2).reshape(-1, p + bs.shape[2])
    info = j.T @ j + np.diag(np.concatenate([np.ones(p), sprior.astype(float)]))
    sig = _sym_inv(info)
    log_det = float(_slogdet(info))
    if bs.shape[2]:
        log_det -= float(_slogdet(info[p:, p:]))
    sp = prior_std(machine, parameter_names(machine.n_platforms))
    return sig[:p, :p] * np.outer(sp, sp), log_det, int(rows.shape[0])


def _g_matrices(machine: Machine, platform_attitudes: np.ndarray) -> list[np.ndarray]:
    """dtheta_j/deps at the nominal machine, per platform (N, 3, n_params), rad per mm/rad."""
    out = []
    for j in range(machine.n_platforms):
        _, dl_dth, dl_deps = ik_jacobians(machine, None, platform_attitudes[:, j],
                                          platform=j + 1)
        out.append(-np.linalg.solve(dl_dth, dl_deps))
    return out


def _std_deg(machine: Machine, cov: np.ndarray, platform_attitudes: np.ndarray) -> np.ndarray:
    """Posterior std of each platform's model attitude, (N, P, 3), deg."""
    n = platform_attitudes.shape[0]
    out = np.zeros((n, machine.n_platforms, 3))
    for j, g in enumerate(_g_matrices(machine, platform_attitudes)):
        out[:, j] = np.sqrt(np.clip(np.einsum("nap,nap->na", g @ cov, g), 0.0, None))
    return np.rad2deg(out)


def _evaluation_pools(machine: Machine, evaluation: str | Sequence[str], seed: int,
                      law: str) -> list[tuple[str, Pool]]:
    specs = (evaluation,) if isinstance(evaluation, str) else tuple(evaluation)
    if not specs:
        raise InputError("no evaluation pose set given")
    out = []
    for spec in specs:
        kind = str(spec).split(":", 1)[0].strip().lower()
        label = {"random": "workspace", "gait": "gait"}.get(kind, "poses")
        out.append((f"{label} {spec}", candidate_pool(machine, spec, seed=seed, law=law)))
    return out


def _accuracy_from_std(name: str, attitudes: np.ndarray, std: np.ndarray) -> PoseSetAccuracy:
    rms = np.sqrt((std**2).mean(axis=0))
    p95 = _abs_quantile(std)
    return PoseSetAccuracy(name=name, attitudes=attitudes, std_deg=std, rms_deg=rms,
                           p95_deg=p95, compensated_rms_deg=rms[0].copy(),
                           compensated_p95_deg=p95[0].copy(), n=int(std.shape[0]))


def _prediction(machine: Machine, ds: Dataset, *, noise_deg: float, repeats: int, sensor: str,
                reference: str | None, evaluation: str | Sequence[str], evaluation_seed: int,
                law: str) -> tuple[Prediction, np.ndarray]:
    noise = math.radians(noise_deg) / math.sqrt(repeats)
    cov, log_det, m = _posterior(machine, ds, noise, sensor)
    idn = identifiability(machine, ds, noise=noise, sensor=sensor)
    evals = []
    for name, pool in _evaluation_pools(machine, evaluation, evaluation_seed, law):
        evals.append(_accuracy_from_std(name, pool.attitudes,
                                        _std_deg(machine, cov, pool.platform_attitudes)))
    home, ok = _platform_attitudes(
        machine, inverse_kinematics(machine, None, np.zeros((1, 3)), platform=1).modules,
        np.zeros((1, 3)))
    home_std = _std_deg(machine, cov, home)[0] if ok.all() else \
        np.full((machine.n_platforms, 3), np.nan)
    pred = Prediction(
        evaluations=tuple(evals), covariance=cov,
        posterior_std=np.sqrt(np.clip(np.diag(cov), 0.0, None)),
        names=parameter_names(machine.n_platforms), home_std_deg=home_std, log_det=log_det,
        rank=idn.rank, condition=idn.condition, n_groups=ds.n_groups, n_measurements=m,
        noise_deg=float(noise_deg), repeats=int(repeats), sensor=sensor, reference=reference)
    return pred, cov


def _design_arrays(machine: Machine, poses_or_modules: object, modules: bool
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(attitudes, modules, platform attitudes) of a design given as a Plan or an array."""
    if isinstance(poses_or_modules, Plan):
        p = poses_or_modules
        return p.attitudes, p.modules, p.platform_attitudes
    arr = np.atleast_2d(np.asarray(poses_or_modules, dtype=float))
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise InputError(f"a design is (K, 3) {'module displacements' if modules else 'attitudes'}"
                         f", got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError("a design must hold finite numbers")
    if modules:
        mod = arr
        fk = forward_kinematics(machine, None, mod, platform=1)
        fk.raise_on_failure("design pose")
        att = fk.attitudes
    else:
        att = arr
        ik = inverse_kinematics(machine, None, att, platform=1)
        ik.raise_on_failure("design pose")
        mod = ik.modules
    plat, ok = _platform_attitudes(machine, mod, att)
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        raise InputError(f"design pose {k + 1}: a platform cannot reach the module "
                         "displacements")
    return att, mod, plat


def _design_settings(poses_or_modules: object, noise_deg: float | None, repeats: int | None,
                     sensor: str | None, reference: str | None
                     ) -> tuple[float, int, str, str | None]:
    """Noise, repeats, sensor and reference: the arguments given, else the plan's, else the
    defaults; checked."""
    plan = poses_or_modules if isinstance(poses_or_modules, Plan) else None
    noise_deg = noise_deg if noise_deg is not None else (
        plan.noise_deg if plan else DEFAULT_NOISE_DEG)
    repeats = repeats if repeats is not None else (plan.repeats if plan else 1)
    sensor = sensor if sensor is not None else (plan.sensor if plan else "ideal")
    if reference is None and plan is not None:
        reference = plan.reference
    noise_deg, repeats = _check_noise(noise_deg, repeats)
    _check_sensor(sensor, reference)
    return noise_deg, repeats, sensor, reference


def predict_accuracy(machine: Machine, poses_or_modules: Plan | np.ndarray, *,
                     modules: bool = False, noise_deg: float | None = None,
                     repeats: int | None = None,
                     evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                     evaluation_seed: int = EVALUATION_SEED, sensor: str | None = None,
                     reference: str | None = None, law: str = PAPER_LAW) -> Prediction:
    """Predicted attitude error after a ``map`` calibration on a design, without any data.

    Linearised at the nominal machine: posterior covariance
    ``Sigma = (J^T J + I)^-1`` (prior-scaled units; marginal over the sensor
    parameters with a sensor model), error covariance ``G Sigma G^T`` at each
    evaluation pose with ``G = dtheta/deps`` (see the module docstring).

    Parameters
    ----------
    machine : Machine
    poses_or_modules : Plan or array-like, shape (K, 3)
        The design: a :class:`Plan`, or target attitudes of platform 1 (rad), or with
        ``modules=True`` module displacements (mm). Both platforms are measured.
    modules : bool
        The array holds module displacements.
    noise_deg, repeats : optional
        Attitude std of one row (deg) and rows per group; default the plan's, else
        0.003 deg and 1.
    evaluation : str or sequence of str
        Evaluation pose sets (:func:`hipcal.motion.poses_from_spec`); infeasible poses
        are left out (:func:`candidate_pool`).
    evaluation_seed : int
        Seed of ``random:N`` evaluation sets.
    sensor : {"ideal", "imu", "imu+tilt"}, optional
        Sensor model of the calibration; default the plan's, else ideal.
    reference : {"home"}, optional
        One reference row per platform at home (a Plan's own reference rows count
        when this is None).
    law : str
        Gait law of ``gait:N`` sets.
    """
    noise_deg, repeats, sensor, reference = _design_settings(poses_or_modules, noise_deg,
                                                             repeats, sensor, reference)
    _, mod, plat = _design_arrays(machine, poses_or_modules, modules)
    ds = _design_dataset(machine, mod, plat, reference, sensor)
    pred, _ = _prediction(machine, ds, noise_deg=noise_deg, repeats=repeats, sensor=sensor,
                          reference=reference, evaluation=evaluation,
                          evaluation_seed=evaluation_seed, law=law)
    return pred


def predicted_for_dataset(machine: Machine, dataset: Dataset, *,
                          noise_deg: float = DEFAULT_NOISE_DEG, sensor: str = "ideal",
                          evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                          evaluation_seed: int = EVALUATION_SEED, law: str = PAPER_LAW,
                          heldout: bool = True) -> Prediction:
    """Predicted accuracy after calibrating (``map``) on ``dataset``.

    Uses the dataset's module displacements, its measured-platform mask, its
    repeats (group counts), ``sigma_deg`` and reference rows, runs and times; its
    measured attitudes are not used (the Jacobian is taken at the nominal machine,
    at the attitudes nominal FK gives for the displacements). Put it next to the
    achieved held-out accuracy of ``hipcal calibrate``.

    Parameters
    ----------
    machine : Machine
    dataset : Dataset
    noise_deg : float
        Attitude std of one row where the dataset gives no ``sigma_deg``, deg.
    sensor : {"ideal", "imu", "imu+drift", "imu+tilt"}
        Sensor model the calibration uses.
    evaluation, evaluation_seed, law :
        As :func:`predict_accuracy`.
    heldout : bool
        Also predict leave-one-group-out errors of the measured attitudes
        (:attr:`Prediction.heldout`; model error plus the noise of the held-out
        group), for datasets of at least 2 groups.

    Returns
    -------
    Prediction
        ``repeats`` is 1: the dataset's own counts are used.
    """
    if not (math.isfinite(noise_deg) and noise_deg > 0):
        raise InputError(f"--noise-deg must be > 0, got {noise_deg}")
    if sensor not in SENSOR_MODELS:
        raise InputError(f"--sensor must be one of {', '.join(SENSOR_MODELS)}, got {sensor!r}")
    if dataset.n_platforms != machine.n_platforms:
        raise InputError(f"the dataset has {dataset.n_platforms} platform(s), the machine "
                         f"{machine.n_platforms}", file=dataset.source)
    att = np.full_like(dataset.attitudes, np.nan)
    for j in range(machine.n_platforms):
        sel = dataset.measured[:, j]
        if sel.any():
            fk = forward_kinematics(machine, None, dataset.modules_mm[sel], platform=j + 1)
            if not fk.success:
                k = int(np.flatnonzero(sel)[np.flatnonzero(fk.status != OK)[0]])
                raise InputError(f"group {dataset.group[k]}: the nominal machine cannot reach "
                                 f"the module displacements (platform {j + 1})",
                                 file=dataset.source)
            att[sel, j] = fk.attitudes
    ds = dataclasses.replace(dataset, attitudes=att)
    reference = "rows" if bool(dataset.reference.any()) else None
    pred, _ = _prediction(machine, ds, noise_deg=noise_deg, repeats=1, sensor=sensor,
                          reference=reference, evaluation=evaluation,
                          evaluation_seed=evaluation_seed, law=law)
    if heldout and ds.n_groups >= 2:
        pred = dataclasses.replace(pred, heldout=_heldout(machine, ds, noise_deg, sensor))
    return pred


def _heldout(machine: Machine, ds: Dataset, noise_deg: float, sensor: str) -> PoseSetAccuracy:
    """Leave-one-group-out predictive error of the measured Euler angles, deg."""
    noise = math.radians(noise_deg)
    b, bs, _, _, sprior = _scaled_rows(machine, ds, noise, sensor)
    K, R, p = b.shape
    a = np.concatenate([b, bs], axis=2)                           # (K, R, n)
    info = np.einsum("kra,krb->ab", a, a) + np.diag(
        np.concatenate([np.ones(p), sprior.astype(float)]))
    sig = _sym_inv(info)
    # Sigma without group k (Sherman-Morrison-Woodbury), all groups at once.
    u = sig @ np.swapaxes(a, 1, 2)                                 # (K, n, R)
    d = np.eye(R) - a @ u                                          # (K, R, R)
    d = d + 1e-12 * np.eye(R)
    sig_k = sig[None] + u @ np.linalg.solve(d, np.swapaxes(u, 1, 2))
    # Predicted whitened residual covariance a Sigma_-k a^T, back to rad by the group std,
    # then to Euler angles through the body-rate matrix (rows are body-frame rotations).
    from hipcal.identify import group_sigma

    sigma = group_sigma(ds, noise)                                 # (K, P)
    var = np.full((K, ds.n_platforms, 3), np.nan)
    for j in range(ds.n_platforms):
        sel = ds.measured[:, j]
        if not sel.any():
            continue
        rows = a[sel][:, 3 * j:3 * j + 3]                          # (k, 3, n)
        cov = rows @ sig_k[sel] @ np.swapaxes(rows, 1, 2) * (sigma[sel, j] ** 2)[:, None, None]
        w_inv = np.linalg.inv(body_rates(ds.attitudes[sel, j]))
        cov = w_inv @ cov @ np.swapaxes(w_inv, 1, 2)
        var[sel, j] = np.diagonal(cov, axis1=1, axis2=2) + (sigma[sel, j] ** 2)[:, None]
    std = np.rad2deg(np.sqrt(var))
    rms = np.full((ds.n_platforms, 3), np.nan)
    p95 = np.full_like(rms, np.nan)
    for j in range(ds.n_platforms):
        # Leave-one-group-out never holds out reference rows (hipcal.validate).
        sel = ds.measured[:, j] & ~ds.reference
        if sel.any():
            rms[j] = np.sqrt((std[sel, j] ** 2).mean(axis=0))
            p95[j] = _abs_quantile(std[sel, j])
    return PoseSetAccuracy(name="leave-one-group-out", attitudes=ds.attitudes[:, 0], std_deg=std,
                           rms_deg=rms, p95_deg=p95, compensated_rms_deg=rms[0].copy(),
                           compensated_p95_deg=p95[0].copy(), n=int(K))


# ----------------------------------------------------------------------------------------
# Monte Carlo check of a prediction


@dataclass(frozen=True, eq=False)
class MonteCarloAccuracy:
    """Attitude errors of simulated calibrations (:func:`monte_carlo_accuracy`).

    Attributes
    ----------
    evaluations : tuple of PoseSetAccuracy
        As in :class:`Prediction` (``std_deg`` None): statistics over machines and
        poses together; ``compensated_*`` from the identified model's commands run
        on the true machine.
    per_machine_compensated_rms_deg : dict of str to ndarray, shape (M, 3)
        Per evaluation set, the compensated RMS of each simulated machine.
    seeds : ndarray of int, shape (M, 2)
        Seeds of each machine's errors and of its measurement noise (all drawn).
    n_machines : int
        Calibrations that entered the statistics.
    failed : tuple of str
        Machines left out, with the reason (a true machine that cannot reach the
        design's commands, an estimate that fails, or a fit stuck in a local minimum:
        whitened residual RMS above 5, where the noise gives about 1); at most half.
    unreached : dict of str to int
        Per evaluation set, (machine, pose) cases left out because a model cannot
        reach the pose.
    time_s : float
    """

    evaluations: tuple[PoseSetAccuracy, ...]
    per_machine_compensated_rms_deg: dict[str, np.ndarray]
    seeds: np.ndarray
    n_machines: int
    failed: tuple[str, ...]
    unreached: dict[str, int]
    time_s: float

    def __getitem__(self, name: str) -> PoseSetAccuracy:
        for e in self.evaluations:
            if name in (e.name, e.name.split(" ", 1)[-1]):
                return e
        raise KeyError(name)


def monte_carlo_accuracy(machine: Machine, poses_or_modules: Plan | np.ndarray, *,
                         modules: bool = False, n_machines: int = 10, seed: int = 0,
                         noise_deg: float | None = None, noise_mm: float = 0.001,
                         repeats: int | None = None, sensor: str | None = None,
                         reference: str | None = None,
                         evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                         evaluation_seed: int = EVALUATION_SEED, law: str = PAPER_LAW,
                         progress: Progress | None = None) -> MonteCarloAccuracy:
    """Simulated calibrations on a design: the check of :func:`predict_accuracy`.

    For each of ``n_machines`` true machines drawn from the priors
    (:func:`hipcal.simulate.random_errors`; with a sensor model also IMU mounts from
    their prior, a random heading and, for ``imu+tilt``, a base tilt): simulate the
    design (:func:`hipcal.simulate.simulate`), estimate by ``map``
    (:func:`hipcal.identify.estimate`), then on each evaluation set compare (a) the
    identified model's FK attitudes with the true machine's at the nominal module
    displacements and (b) the true machine's attitude under the compensated
    commands for platform 1 (:func:`hipcal.compensate.command_modules`) with the
    target.

    Parameters
    ----------
    n_machines : int
    seed : int
        Machine m draws its errors and its noise from independent streams of
        ``numpy.random.SeedSequence([seed, m])``.
    noise_mm : float
        Displacement noise of the simulation, mm (the prediction ignores it).
    progress : callable(stage, done, total), optional
        Called after each machine.
    Other parameters as :func:`predict_accuracy`.
    """
    from hipcal.compensate import command_modules
    from hipcal.simulate import simulate

    t0 = time.perf_counter()
    noise_deg, repeats, sensor, reference = _design_settings(poses_or_modules, noise_deg,
                                                             repeats, sensor, reference)
    if isinstance(n_machines, bool) or int(n_machines) != n_machines or n_machines < 1:
        raise InputError(f"the number of Monte-Carlo machines must be >= 1, got {n_machines}")
    att, _, _ = _design_arrays(machine, poses_or_modules, modules)
    pools = _evaluation_pools(machine, evaluation, evaluation_seed, law)
    names = parameter_names(machine.n_platforms)
    sp = prior_std(machine, names)
    P = machine.n_platforms
    pred_err: dict[str, list[np.ndarray]] = {name: [] for name, _ in pools}
    unreached: dict[str, int] = {}
    comp_err: dict[str, list[np.ndarray]] = {name: [] for name, _ in pools}
    seeds = np.array([np.random.SeedSequence([int(seed), m]).generate_state(2) for m in
                      range(int(n_machines))], dtype=np.int64)
    ident = None
    failed: list[str] = []
    for m in range(int(n_machines)):
        truth = ErrorParameters(names, sp * np.random.default_rng(int(seeds[m, 0]))
                                .standard_normal(len(names)))
        try:
            sim = simulate(machine, truth, att, noise_deg=noise_deg, noise_mm=noise_mm,
                           repeats=repeats, seed=int(seeds[m, 1]),
                           **sensor_model(sensor).simulate_options(),
                           reference=reference, reference_sigma_deg=REFERENCE_SIGMA_DEG)
            if ident is None:
                ident = identifiability(machine, sim.dataset, noise=math.radians(noise_deg),
                                        sensor=sensor)
            est = estimate(machine, sim.dataset, "map", noise_deg=noise_deg, sensor=sensor,
                           ident=ident, covariance=False, tol=1e-10)
            if not est.success:
                raise SolveError(est.message)
        except (InputError, SolveError) as exc:   # e.g. an unreachable command, no convergence
            failed.append(f"machine {m + 1}: {exc.reason}")
            _say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
            continue
        rms = math.sqrt(2.0 * est.cost / max(est.n_residuals, 1))
        if rms > _MC_MAX_FIT_RMS:
            # A local minimum a lab would see in the fit: not what the prediction describes.
            failed.append(f"machine {m + 1}: the fit stopped at a whitened residual RMS of "
                          f"{rms:.3g} (noise level 1): a local minimum")
            _say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
            continue
        for name, pool in pools:
            e = np.zeros((len(pool), P, 3))
            for j in range(1, P + 1):
                guess = pool.platform_attitudes[:, j - 1]
                fk_t = forward_kinematics(machine, truth, pool.modules, platform=j, guess=guess)
                fk_e = forward_kinematics(machine, est.errors, pool.modules, platform=j,
                                          guess=guess)
                e[:, j - 1] = wrap_angle(fk_e.attitudes - fk_t.attitudes)
            pred_err[name].append(e)
            ik = inverse_kinematics(machine, est.errors, pool.attitudes, platform=1)
            cmd = command_modules(machine, est.errors, pool.attitudes[ik.status == OK],
                                  platform=1).modules
            reached = np.full_like(pool.attitudes, np.nan)
            reached[ik.status == OK] = forward_kinematics(
                machine, truth, cmd, platform=1, guess=pool.attitudes[ik.status == OK]).attitudes
            comp_err[name].append(wrap_angle(reached - pool.attitudes))
        _say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
    if len(failed) * 2 > int(n_machines):
        raise SolveError(f"{len(failed)} of {n_machines} simulated calibrations failed; "
                         f"first: {failed[0]}")
    evals = []
    per_machine = {}
    for name, pool in pools:
        pe = np.rad2deg(np.stack(pred_err[name]))                 # (M, N, P, 3)
        ce = np.rad2deg(np.stack(comp_err[name]))                 # (M, N, 3)
        evals.append(PoseSetAccuracy(
            name=name, attitudes=pool.attitudes, std_deg=None,
            rms_deg=np.sqrt(np.nanmean(pe**2, axis=(0, 1))),
            p95_deg=np.nanquantile(np.abs(pe).reshape(-1, P, 3), 0.95, axis=0),
            compensated_rms_deg=np.sqrt(np.nanmean(ce**2, axis=(0, 1))),
            compensated_p95_deg=np.nanquantile(np.abs(ce).reshape(-1, 3), 0.95, axis=0),
            n=len(pool)))
        per_machine[name] = np.sqrt(np.nanmean(ce**2, axis=1))
        unreached[name] = int((~np.isfinite(pe).all(axis=-1)).any(axis=-1).sum()
                              + (~np.isfinite(ce).all(axis=-1)).sum())
    return MonteCarloAccuracy(evaluations=tuple(evals), per_machine_compensated_rms_deg=per_machine,
                              seeds=seeds, n_machines=int(n_machines) - len(failed),
                              failed=tuple(failed), unreached=unreached,
                              time_s=time.perf_counter() - t0)
