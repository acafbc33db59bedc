"""Identifiability analysis and estimation of the error parameters (SPEC §7.2–§7.4).

The measurement model: for each group k and each platform j that carries a
sensor, the measured attitude is the model's FK attitude at the measured module
displacements. The residual is the rotation vector
``e = log(R_measured^T R(FK(L; eps)))`` divided by the attitude noise of the
group mean (SPEC §7.2). Its Jacobian is exact: the right-Jacobian inverse of
the rotation log, the body-rate matrix of the Euler angles and dtheta/deps of
:func:`hipcal.kinematics.fk_jacobian`.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from hipcal.data import Dataset
from hipcal.errors import InputError, SolveError
from hipcal.kinematics import (
    STATUS_MESSAGES,
    fk_jacobian,
    forward_kinematics,
    ik_jacobians,
)
from hipcal.machine import Machine
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import SensorLayout, apply_sensor, sensor_layout
from hipcal.transforms import (
    body_rates,
    euler_from_matrices,
    rotation_log,
    rotations_from_euler,
)

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_NOISE_DEG", "METHODS", "Residuals", "attitude_residuals", "Identifiability",
           "identifiability", "identifiability_from_jacobian", "Estimate", "estimate",
           "group_sigma", "frame_uncertainty", "sensor_scale"]

DEFAULT_NOISE_DEG = 0.003
METHODS = ("map", "base", "paper")
#: Condition number of the identifiable part above which `base` amplifies noise.
BASE_CONDITION_WARNING = 1e5


def group_sigma(dataset: Dataset, noise: float) -> np.ndarray:
    """Std of each group-mean attitude, shape (K, P), rad (row std / sqrt(rows))."""
    row = np.where(np.isnan(dataset.sigma), noise, dataset.sigma)
    return row[:, None] / np.sqrt(np.maximum(dataset.counts, 1))


def _right_jacobian_inverse(phi: np.ndarray) -> np.ndarray:
    """J_r^-1 of SO(3) at rotation vectors phi (M, 3): log(exp(phi) exp(d)) ~ phi + J_r^-1 d."""
    t = np.linalg.norm(phi, axis=1)
    k = np.zeros((phi.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    k -= k.transpose(0, 2, 1)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c = np.where(small, 1.0 / 12.0 + t**2 / 720.0,
                 1.0 / ts**2 - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(ts)))
    return np.eye(3) + 0.5 * k + c[:, None, None] * (k @ k)


@dataclass(frozen=True)
class Residuals:
    """Whitened attitude residuals of a dataset under a model (SPEC §7.2).

    Attributes
    ----------
    r : ndarray, shape (M,)
        Rotation-vector residuals divided by their std; M = 3 x measured (group, platform).
    jac : ndarray, shape (M, P) or None
        dr/deps (per mm, per rad).
    predicted : ndarray, shape (K, P, 3)
        Model attitudes (FK) at the measured module displacements, rad; NaN where
        the platform is not measured.
    rows : ndarray, shape (M, 3)
        (group index, platform index, rotation-vector axis) of every residual.
    jac_sensor : ndarray, shape (M, Q) or None
        dr/d(sensor parameters) (per rad, per rad/s), SPEC §7.7.
    """

    r: np.ndarray
    jac: np.ndarray | None
    predicted: np.ndarray
    rows: np.ndarray
    jac_sensor: np.ndarray | None = None


def attitude_residuals(machine: Machine, errors: ErrorParameters, dataset: Dataset, *,
                       noise: float = math.radians(DEFAULT_NOISE_DEG), jacobian: bool = True,
                       guess: np.ndarray | None = None, sensor: SensorLayout | None = None,
                       sensor_values: np.ndarray | None = None) -> Residuals:
    """Residuals and exact Jacobian of the attitude measurements (SPEC §7.2, §7.7).

    Parameters
    ----------
    machine, errors :
        The model under test.
    dataset : Dataset
    noise : float
        Attitude std of one row where the dataset gives none, rad.
    guess : ndarray, shape (K, P, 3), optional
        FK starting attitudes (e.g. the previous prediction); default the measurements.
    sensor : SensorLayout, optional
        Attitude sensor model; None = ideal sensors (the paper's assumption).
    sensor_values : ndarray, shape (Q,), optional
        Sensor parameter values (rad, rad/s); default zeros.
    """
    sig = group_sigma(dataset, noise)
    K, P = dataset.n_groups, dataset.n_platforms
    names = errors.names
    use_sensor = sensor is not None and sensor.size > 0
    if use_sensor:
        sv = np.zeros(sensor.size) if sensor_values is None else np.asarray(sensor_values)
    predicted = np.full((K, P, 3), np.nan)
    r_parts, j_parts, js_parts, row_parts = [], [], [], []
    for j in range(P):
        sel = np.flatnonzero(dataset.measured[:, j])
        if sel.size == 0:
            continue
        meas = dataset.attitudes[sel, j]
        # IMU readings can be far from the platform attitude (a heading per run), so
        # with a sensor model FK starts from home unless a previous prediction is given.
        fallback = np.zeros_like(meas) if use_sensor else meas
        start = fallback if guess is None else np.where(np.isfinite(guess[sel, j]),
                                                        guess[sel, j], fallback)
        fk = forward_kinematics(machine, errors, dataset.modules_mm[sel], platform=j + 1,
                                guess=start)
        if not fk.success:
            failed = sel[np.flatnonzero(fk.status != 0)]
            more = f" (and {failed.size - 1} more groups)" if failed.size > 1 else ""
            raise SolveError(
                f"group {dataset.group[failed[0]]}{more}: the model cannot reach the measured "
                f"module displacements {np.round(dataset.modules_mm[failed[0]], 3).tolist()} "
                f"mm (platform {j + 1}: {STATUS_MESSAGES[int(fk.status[failed[0] == sel][0])]}"
                "); module displacements in mm and the right machine file?",
                file=dataset.source)
        th = fk.attitudes
        if jacobian:
            # dtheta/deps = -(dL/dtheta)^-1 dL/deps at the FK solution (SPEC §5)
            _, dl_dth, dl_de = ik_jacobians(machine, errors, th, platform=j + 1)
            dth = -np.linalg.solve(dl_dth, dl_de)
        predicted[sel, j] = th
        rm = rotations_from_euler(meas)
        if use_sensor:
            model, parts = apply_sensor(sensor, sv, rotations_from_euler(th).as_matrix(),
                                        sel, j)
            e = (rm.inv() * Rotation.from_matrix(model)).as_rotvec()
        else:
            e = rotation_log(meas, th)
        s = sig[sel, j][:, None]
        r_parts.append((e / s).ravel())
        if jacobian:
            jr = _right_jacobian_inverse(e)
            body = body_rates(th)
            if use_sensor:
                # The IMU sees the platform through its mount: body rates map by M^T
                # (reference rows have no mount).
                mt = np.where(parts["ref"][:, None, None], np.eye(3), parts["mount"].T)
                body = mt @ body
                js_parts.append((_sensor_columns(sensor, parts, jr, model, sel, j)
                                 / s[:, :, None]).reshape(-1, sensor.size))
            d = jr @ body @ dth
            j_parts.append((d / s[:, :, None]).reshape(-1, len(names)))
        row_parts.append(np.stack(np.broadcast_arrays(sel[:, None], j, np.arange(3)), axis=-1)
                         .reshape(-1, 3))
    if not r_parts:
        raise InputError("the dataset has no measured attitude", file=dataset.source)
    return Residuals(np.concatenate(r_parts), np.concatenate(j_parts) if jacobian else None,
                     predicted, np.concatenate(row_parts),
                     np.concatenate(js_parts) if (jacobian and use_sensor) else None)


def _sensor_columns(layout: SensorLayout, parts: dict, jr: np.ndarray, model: np.ndarray,
                    groups: np.ndarray, platform: int) -> np.ndarray:
    """d(rotation-vector residual)/d(sensor parameters), (M, 3, Q) (SPEC §7.7).

    Perturbations are taken on the right of the modelled measurement R = Rz Lev R_j M:
    mount: M exp(B_M dm); heading: exp(Z dpsi) R = R exp(R^T Z dpsi);
    tilt: Lev -> exp(w) Lev with w = Ry X dt_x + Y dt_y, so R exp(R^T Rz w).
    """
    m = model.shape[0]
    out = np.zeros((m, 3, layout.size))
    imu = ~parts["ref"]
    mi = layout.mount[platform]
    if mi[0] >= 0:
        bm = body_rates(parts["mount_angles"][None, :])[0]
        out[np.ix_(np.flatnonzero(imu), np.arange(3), mi)] = (jr[imu] @ bm)
    z_body = np.einsum("mba,b->ma", model, np.array([0.0, 0.0, 1.0]))     # R^T Z
    col = np.einsum("mab,mb->ma", jr, z_body)
    rows = np.flatnonzero(imu)
    out[rows, :, parts["heading_idx"][imu]] = col[imu]
    d_idx = parts["drift_idx"]
    has_d = imu & (d_idx >= 0)
    if has_d.any():
        out[np.flatnonzero(has_d), :, d_idx[has_d]] = col[has_d] * \
            layout.t_s[groups][has_d][:, None]
    if layout.tilt[0] >= 0:
        ry = parts["ry"]
        for k, w in enumerate((ry @ np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))):
            hw = parts["heading_rot"] @ w                                    # Rz w
            c = np.einsum("mab,mb->ma", jr, np.einsum("mba,mb->ma", model, hw))
            out[rows, :, layout.tilt[k]] = c[imu]
    return out


# ----------------------------------------------------------------------------------------
# identifiability (SPEC §7.3)

IDENTIFIABLE, COMBINED, NOT_OBSERVABLE = "identifiable", "combined with", "not observable"


@dataclass(frozen=True)
class Identifiability:
    """What the data can determine (SPEC §7.3).

    Attributes
    ----------
    names : tuple of str
        Parameter names.
    singular_values : ndarray
        Spectrum of the prior-scaled Jacobian, descending.
    rank : int
        Numerical rank at ``rtol`` of the largest singular value.
    condition : float
        Condition number of the identifiable part, s_max / s_rank.
    base : tuple of str
        Base parameter set (QR with column pivoting), ``rank`` names.
    classes : tuple of str
        Per parameter: "identifiable", "combined with" or "not observable".
    combined_with : tuple of tuple of str
        For "combined with": the parameters it cannot be told apart from.
    n_residuals : int
        Scalar measurements (rows of the Jacobian).
    rtol : float
    sensor : str
        Sensor model the analysis assumed (SPEC §7.7).
    rank_ideal : int or None
        With a sensor model: the rank the same data would have with ideal sensors.
    sensor_notes : tuple of str
        What the sensor parameters make indistinguishable (computed).
    """

    names: tuple[str, ...]
    singular_values: np.ndarray
    rank: int
    condition: float
    base: tuple[str, ...]
    classes: tuple[str, ...]
    combined_with: tuple[tuple[str, ...], ...]
    n_residuals: int
    rtol: float
    sensor: str = "ideal"
    rank_ideal: int | None = None
    sensor_notes: tuple[str, ...] = ()

    def count(self, cls: str) -> int:
        return sum(c == cls for c in self.classes)

    def summary(self) -> str:
        """A plain statement of what the data determine."""
        n = len(self.names)
        return (f"{self.n_residuals} scalar measurements determine {self.rank} independent "
                f"combinations of the {n} error parameters (condition number "
                f"{self.condition:.3g}): {self.count(IDENTIFIABLE)} parameters individually, "
                f"{self.count(COMBINED)} only in combination with others, "
                f"{self.count(NOT_OBSERVABLE)} not at all.")


def identifiability_from_jacobian(jac_scaled: np.ndarray, names: tuple[str, ...],
                                  rtol: float = 1e-7) -> Identifiability:
    """Identifiability classes from a prior-scaled Jacobian, shape (M, P)."""
    m, p = jac_scaled.shape
    _, s, vt = np.linalg.svd(jac_scaled, full_matrices=True)
    s_full = np.zeros(p)
    s_full[: s.size] = s
    smax = s_full[0] if s_full.size else 0.0
    rank = int(np.sum(s_full > rtol * smax)) if smax > 0 else 0
    cond = float(smax / s_full[rank - 1]) if rank else math.inf
    _, _, piv = scipy.linalg.qr(jac_scaled, mode="economic", pivoting=True)
    base = tuple(names[k] for k in piv[:rank])
    null = vt[rank:].T                                    # (P, P - rank)
    col_norm = np.linalg.norm(jac_scaled, axis=0)
    proj = null @ null.T                                   # projector on the null space
    tol = 1e-6
    classes, combined = [], []
    for k in range(p):
        if col_norm[k] <= rtol * max(smax, 1e-300):
            classes.append(NOT_OBSERVABLE)
            combined.append(())
        elif proj[k, k] < tol:
            classes.append(IDENTIFIABLE)
            combined.append(())
        else:
            partners = [names[i] for i in np.argsort(-np.abs(proj[k]))
                        if i != k and abs(proj[k, i]) > 1e-3 * proj[k, k]
                        and col_norm[i] > rtol * smax]
            classes.append(COMBINED)
            combined.append(tuple(partners))
    return Identifiability(tuple(names), s_full, rank, cond, base, tuple(classes),
                           tuple(combined), m, rtol)


@functools.lru_cache(maxsize=8)
def structural_rank(machine: Machine) -> int:
    """Number of base parameters of ``machine``: the rank of its attitude Jacobian on a rich
    pose set (60 random workspace poses, every platform measured, nominal machine)."""
    from hipcal.design import design_dataset, design_from_poses
    from hipcal.motion import random_attitudes

    design = design_from_poses(machine, random_attitudes(60, 7), noise_deg=DEFAULT_NOISE_DEG)
    return identifiability(machine, design_dataset(machine, design)).rank


def identifiability(machine: Machine, dataset: Dataset, errors: ErrorParameters | None = None,
                    *, noise: float = math.radians(DEFAULT_NOISE_DEG), rtol: float = 1e-7,
                    sensor: str = "ideal") -> Identifiability:
    """Identifiability of the error parameters from ``dataset`` at ``errors`` (default nominal).

    Stacks d e/d eps over the dataset with columns scaled by the prior std
    (SPEC §7.3): SVD rank, condition number, spectrum, QR-pivoted base set and
    a class for every parameter. With a sensor model (SPEC §7.7) the sensor
    parameters are free in the data, so the machine Jacobian is projected on the
    complement of their columns first, and what they make indistinguishable is
    stated in ``sensor_notes``.
    """
    errors = errors or ErrorParameters.zeros(machine.n_platforms)
    layout = sensor_layout(sensor, dataset)
    res = attitude_residuals(machine, errors, dataset, noise=noise, sensor=layout)
    j_eps = res.jac * prior_std(machine, errors.names)
    if res.jac_sensor is None:
        return identifiability_from_jacobian(j_eps, errors.names, rtol)
    j_n = res.jac_sensor * sensor_scale(layout)
    u, sv, _ = np.linalg.svd(j_n, full_matrices=False)
    basis = u[:, sv > rtol * sv[0]]
    projected = j_eps - basis @ (basis.T @ j_eps)
    ideal = identifiability_from_jacobian(j_eps, errors.names, rtol)
    out = identifiability_from_jacobian(projected, errors.names, rtol)
    notes = _sensor_confusions(j_eps, j_n, layout, errors.names, ideal.rank, out.rank)
    return dataclasses.replace(out, sensor=sensor, rank_ideal=ideal.rank, sensor_notes=notes)


def sensor_scale(layout: SensorLayout) -> np.ndarray:
    """Scale of the sensor parameters in the estimation: the prior std, or 1 deg (1 deg/s)."""
    return np.where(np.isfinite(layout.prior), layout.prior, math.radians(1.0))


def _sensor_confusions(j_eps: np.ndarray, j_n: np.ndarray, layout: SensorLayout,
                       names: tuple[str, ...], rank_ideal: int, rank: int) -> tuple[str, ...]:
    """Which machine parameters each block of sensor parameters can imitate (computed)."""
    blocks: dict[str, list[int]] = {}
    for k, n in enumerate(layout.names):
        key = n.rsplit("_", 1)[0] if n.startswith(("mount", "tilt")) else n
        key = key.replace("mount_x", "mount").replace("mount_y", "mount").replace(
            "mount_z", "mount")
        if n.startswith("mount"):
            key = f"mount of the IMU on platform {n[-1]}"
        elif n.startswith("tilt"):
            key = "base tilt"
        blocks.setdefault(key, []).append(k)
    notes = [f"the sensor model ({layout.kind}) lowers the rank of the machine parameters from "
             f"{rank_ideal} to {rank}: {rank_ideal - rank} machine directions can no longer be "
             "told apart from sensor errors"]
    partly = []
    for key, cols in blocks.items():
        target = j_n[:, cols]
        coef, *_ = np.linalg.lstsq(j_eps, target, rcond=None)
        rel = np.linalg.norm(j_eps @ coef - target) / max(np.linalg.norm(target), 1e-300)
        weight = np.linalg.norm(coef, axis=1)
        top = [names[i] for i in np.argsort(-weight)[:6] if weight[i] > 0.05 * weight.max()]
        if rel < 1e-6:
            notes.append(f"{key}: exactly imitated by machine errors (fit residual {rel:.1e}), "
                         f"mainly {', '.join(top)}: the data cannot tell them apart")
        else:
            partly.append(f"{key} ({rel:.2g})")
    if partly:
        notes.append("only partly imitated by machine errors, so the data separate them "
                     "(relative fit residual): " + ", ".join(partly))
    return tuple(notes)


# ----------------------------------------------------------------------------------------
# estimation (SPEC §7.4)


@dataclass(frozen=True)
class Estimate:
    """Result of :func:`estimate`, in the manner of ``scipy.optimize.OptimizeResult``.

    Attributes
    ----------
    errors : ErrorParameters
        Estimated error vector (mm, rad); parameters a method does not estimate are 0.
    std : ndarray, shape (P,)
        Posterior std (Gauss-Newton covariance), mm / rad; 0 for fixed parameters.
    method : str
    estimated : ndarray of bool, shape (P,)
        Parameters the method adjusted.
    identifiability : Identifiability
        At the nominal machine, on this dataset.
    success : bool
    status : int
        ``scipy.optimize.least_squares`` status (the paper method: 1 = ran its iterations).
    message : str
    iterations : int
        Jacobian evaluations (Gauss-Newton iterations).
    nfev : int
    cost : float
        Half the sum of squared whitened residuals (data part only).
    prior_cost : float
        Half the sum of squared prior residuals (map only, else 0).
    n_residuals : int
    noise : float
        Attitude std of one row used for whitening, rad.
    warnings : tuple of str
    sensor : SensorLayout or None
        The sensor model's parameter layout (SPEC §7.7).
    sensor_values, sensor_std : ndarray, shape (Q,) or None
        Estimated sensor parameters and their posterior std (rad, rad/s); nuisance
        parameters, never used for compensation.
    covariance : ndarray, shape (P, P) or None
        Posterior covariance of the machine parameters (mm, rad).
    """

    errors: ErrorParameters
    std: np.ndarray
    method: str
    estimated: np.ndarray
    identifiability: Identifiability
    success: bool
    status: int
    message: str
    iterations: int
    nfev: int
    cost: float
    prior_cost: float
    n_residuals: int
    noise: float
    warnings: tuple[str, ...] = ()
    sensor: SensorLayout | None = None
    sensor_values: np.ndarray | None = None
    sensor_std: np.ndarray | None = None
    covariance: np.ndarray | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return self.errors.names

    def sensor_dict(self) -> dict[str, float]:
        """Estimated sensor parameters by name (rad, rad/s); empty for ideal sensors."""
        if self.sensor is None or self.sensor_values is None:
            return {}
        return dict(zip(self.sensor.names, map(float, self.sensor_values), strict=True))

    @property
    def sensor_kind(self) -> str:
        return self.sensor.kind if self.sensor is not None else "ideal"


class _Problem:
    """Residuals in scaled variables, one FK per distinct x.

    x = [eps_free / sigma_prior, sensor / sensor_scale]; prior residuals are x
    itself (map) and the sensor parameters that have a finite prior.
    """

    def __init__(self, machine: Machine, dataset: Dataset, free: np.ndarray, noise: float,
                 prior: bool, x_fixed: np.ndarray, layout: SensorLayout | None = None) -> None:
        self.machine, self.dataset, self.free, self.noise = machine, dataset, free, noise
        self.prior = prior
        self.names = parameter_names(machine.n_platforms)
        self.sp = prior_std(machine, self.names)
        self.x_full = x_fixed.copy()
        self.layout = layout if (layout is not None and layout.size) else None
        self.nq = self.layout.size if self.layout else 0
        self.sn = sensor_scale(self.layout) if self.layout else np.zeros(0)
        self.sensor_prior = np.isfinite(self.layout.prior) if self.layout else np.zeros(0, bool)
        self.nf = int(free.sum())
        self._key: bytes | None = None
        self._guess: np.ndarray | None = None
        self._failure: InputError | None = None
        self.njev = 0

    def errors(self, x: np.ndarray) -> ErrorParameters:
        full = self.x_full.copy()
        full[self.free] = x[: self.nf]
        return ErrorParameters(self.names, full * self.sp)

    def sensor_values(self, x: np.ndarray) -> np.ndarray:
        return x[self.nf:] * self.sn

    def _eval(self, x: np.ndarray) -> Residuals:
        key = x.tobytes()
        if key != self._key:
            try:
                self._res = attitude_residuals(
                    self.machine, self.errors(x), self.dataset, noise=self.noise,
                    guess=self._guess, sensor=self.layout, sensor_values=self.sensor_values(x))
                self._guess = self._res.predicted
            except InputError as exc:
                # A trial step so large that the model cannot be assembled: a huge
                # residual makes the trust-region solver reject the step and shrink.
                m = 3 * int(self.dataset.measured.sum())
                self._res = Residuals(np.full(m, 1e6), None, np.full_like(
                    self.dataset.attitudes, np.nan), np.zeros((m, 3), dtype=int))
                self._failure = exc
            self._key = key
        return self._res

    def fun(self, x: np.ndarray) -> np.ndarray:
        parts = [self._eval(x).r]
        if self.prior:
            parts.append(x[: self.nf])
        if self.nq:
            parts.append(x[self.nf:][self.sensor_prior])
        return np.concatenate(parts)

    def jac(self, x: np.ndarray) -> np.ndarray:
        self.njev += 1
        res = self._eval(x)
        if res.jac is None:
            raise SolveError(f"the model cannot be evaluated at the estimate: "
                             f"{self._failure.reason}", file=self.dataset.source)
        blocks = [res.jac[:, self.free] * self.sp[self.free]]
        if self.nq:
            blocks.append(res.jac_sensor * self.sn)
        rows = [np.hstack(blocks)]
        n = x.size
        if self.prior:
            rows.append(np.eye(self.nf, n))
        if self.nq:
            rows.append(np.eye(n)[self.nf:][self.sensor_prior])
        return np.vstack(rows)


def _initial_sensor(machine: Machine, dataset: Dataset, layout: SensorLayout,
                    start: ErrorParameters) -> np.ndarray:
    """Start values of the sensor parameters by rotation averaging (SPEC §7.7).

    With the starting machine's platform rotations R_k, each IMU reads
    R_meas,k = Rz(psi_r) R_k M. Alternate: the heading of each run is the planar
    rotation that best maps R_k M onto R_meas,k; the mount is the chordal mean of
    R_k^T Rz(psi_r)^T R_meas,k. A few rounds put mounts of several degrees and any
    heading within reach of the least-squares solve, which a zero start does not.
    Tilt and drift start at zero.
    """
    values = np.zeros(layout.size)
    if not layout.size:
        return values
    # FK from home, not from the IMU readings: a reading with a heading offset is a
    # guess from which Newton can land on another assembly of the machine.
    pred = np.full(dataset.attitudes.shape, np.nan)
    for j in range(dataset.n_platforms):
        sel = dataset.measured[:, j]
        if sel.any():
            pred[sel, j] = forward_kinematics(machine, start, dataset.modules_mm[sel],
                                              platform=j + 1).attitudes
    for j in range(dataset.n_platforms):
        rows = np.flatnonzero((layout.heading[:, j] >= 0) & np.isfinite(pred[:, j]).all(axis=1))
        if rows.size == 0:
            continue
        rp = rotations_from_euler(pred[rows, j]).as_matrix()
        rm = rotations_from_euler(dataset.attitudes[rows, j]).as_matrix()
        h_idx = layout.heading[rows, j]
        mount = np.eye(3)
        psi = np.zeros(rows.size)
        for _ in range(8):
            a = rm @ mount.T @ np.swapaxes(rp, 1, 2)             # ~ Rz(psi)
            for k in np.unique(h_idx):
                sel = h_idx == k
                values[k] = math.atan2(float(np.sum(a[sel, 1, 0] - a[sel, 0, 1])),
                                       float(np.sum(a[sel, 0, 0] + a[sel, 1, 1])))
                psi[sel] = values[k]
            c, s_ = np.cos(psi), np.sin(psi)
            rz_t = np.zeros((rows.size, 3, 3))
            rz_t[:, 0, 0], rz_t[:, 0, 1], rz_t[:, 1, 0], rz_t[:, 1, 1] = c, s_, -s_, c
            rz_t[:, 2, 2] = 1.0
            u, _, vt = np.linalg.svd((np.swapaxes(rp, 1, 2) @ rz_t @ rm).sum(axis=0))
            mount = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
        if layout.mount[j, 0] >= 0:
            values[layout.mount[j]] = euler_from_matrices(mount)
    return values


def estimate(machine: Machine, dataset: Dataset, method: str = "map", *,
             noise_deg: float = DEFAULT_NOISE_DEG, start: ErrorParameters | None = None,
             paper_iterations: int = 7, paper_lambda: float = 1.0, max_nfev: int = 200,
             ident: Identifiability | None = None, tol: float = 1e-10,
             covariance: bool = True, sensor: str = "ideal",
             fix_machine: bool = False) -> Estimate:
    """Estimate the error parameters from attitude measurements (SPEC §7.4).

    Parameters
    ----------
    machine : Machine
        Nominal geometry and priors.
    dataset : Dataset
    method : {"map", "base", "paper"}
        ``map``: all parameters with Gaussian priors appended as residuals
        eps / sigma_p. ``base``: only the base parameter set, others held at 0,
        no prior. ``paper``: the paper's damped Gauss-Newton (Eq. 20) over all
        parameters, ``paper_iterations`` steps with damping ``paper_lambda``
        (in prior-scaled variables and whitened residuals, so lambda = 1 weighs
        each step like one prior variance; the paper does not give its lambda).
    noise_deg : float
        Attitude std of one measurement row, deg, where the dataset gives none.
    start : ErrorParameters, optional
        Starting point (default nominal, as the paper's eps_0 = 0).
    ident : Identifiability, optional
        A precomputed analysis of this dataset at the nominal machine.
    tol : float
        ``xtol``, ``ftol`` and ``gtol`` of ``least_squares`` (map and base).
    covariance : bool
        Compute the posterior std (one more Jacobian); False leaves ``std`` NaN.
    sensor : {"ideal", "imu", "imu+drift", "imu+tilt"}
        Attitude sensor model (SPEC §7.7); other than ideal needs ``method="map"``.
        The sensor parameters are estimated with the machine and returned in
        ``sensor_values``; they are never part of ``errors``.
    fix_machine : bool
        Hold the machine at ``start`` and estimate the sensor parameters only (what
        the nominal machine looks like once the sensors' unknowns are accounted for).

    Raises
    ------
    InputError
        Unknown method, a degenerate request (``base`` with fewer residuals than
        base parameters, or a rank of 0), or a solve that does not converge.
    """
    if method not in METHODS:
        raise InputError(f"must be one of {', '.join(METHODS)}, got {method!r}", option="method")
    if not (math.isfinite(noise_deg) and noise_deg > 0):
        raise InputError(f"must be > 0, got {noise_deg}", option="noise_deg")
    if paper_iterations < 1 or not paper_lambda >= 0:
        raise InputError("the paper method needs iterations >= 1 and lambda >= 0")
    if dataset.n_platforms != machine.n_platforms:
        raise InputError(f"the dataset has {dataset.n_platforms} platform(s), the machine "
                         f"{machine.n_platforms}", file=dataset.source)
    noise = math.radians(noise_deg)
    names = parameter_names(machine.n_platforms)
    sp = prior_std(machine, names)
    layout = sensor_layout(sensor, dataset)
    if layout.size and method != "map":
        raise InputError(f"{sensor} needs the map method: the sensor parameters are "
                         "only determined together with the priors", option="sensor")
    ident = ident or identifiability(machine, dataset, noise=noise, sensor=sensor)
    if ident.rank == 0:
        raise InputError("the data determine none of the parameters (rank 0)",
                         file=dataset.source)
    x0 = np.zeros(len(names)) if start is None else start.values / sp
    warnings: list[str] = []
    if method == "base":
        free = np.isin(names, ident.base)
        n_base = structural_rank(machine)
        if ident.n_residuals < n_base:
            raise InputError(f"base needs at least {n_base} scalar measurements, one "
                             f"per base parameter of this machine; the data have "
                             f"{ident.n_residuals}", file=dataset.source, option="method")
        if ident.rank < n_base:
            raise InputError(f"base: the data determine only {ident.rank} of the "
                             f"machine's {n_base} base parameters (the others would be fixed "
                             "at 0 silently); measure more varied poses or use the map method",
                             file=dataset.source, option="method")
        x0 = np.where(free, x0, 0.0)
        if ident.condition > BASE_CONDITION_WARNING:
            warnings.append(
                f"the base parameter set is badly conditioned on this data (condition number "
                f"{ident.condition:.2g}): measurement noise is amplified by up to that factor "
                "in the estimate; prefer --method map, or measure better-spread poses")
    else:
        free = np.full(len(names), not fix_machine)
    prob = _Problem(machine, dataset, free, noise, prior=(method == "map"), x_fixed=x0,
                    layout=layout)
    s0 = (_initial_sensor(machine, dataset, layout, ErrorParameters(names, x0 * sp))
          / sensor_scale(layout)) if layout.size else np.zeros(0)
    if method == "paper":
        x = x0[free].copy()
        try:
            for _ in range(paper_iterations):
                r = prob.fun(x)
                e = prob.jac(x)
                x = x - np.linalg.solve(e.T @ e + paper_lambda * np.eye(x.size), e.T @ r)
        except SolveError as exc:
            raise SolveError(f"paper method diverged: {exc.reason}", file=dataset.source) \
                from None
        status, message, nfev, success = 1, f"ran {paper_iterations} iterations", \
            paper_iterations, True
        e = prob.jac(x)
        prob.njev -= 1          # the covariance Jacobian is not an iteration
        a = np.linalg.inv(e.T @ e + paper_lambda * np.eye(x.size))
        cov = a @ (e.T @ e) @ a
    else:
        try:
            # `base` has no prior: on ill-conditioned data the cost keeps creeping down
            # along nearly-null directions by fitting noise through the model's curvature
            # while the parameters run off. Stop once a step changes the cost by less than
            # 1 % (the fit matches the data to within the noise); `map` converges tightly.
            ftol = 1e-2 if method == "base" else tol
            sol = least_squares(prob.fun, np.concatenate([x0[free], s0]), jac=prob.jac,
                                method="lm", xtol=tol,
                                ftol=ftol, gtol=tol, max_nfev=max_nfev)
        except SolveError as exc:
            raise SolveError(f"estimation failed: {exc.reason}", file=dataset.source) from None
        if sol.status <= 0:
            raise SolveError(f"estimation ({method}) did not converge: {sol.message}",
                             file=dataset.source)
        x, status, message, nfev, success = sol.x, sol.status, sol.message, sol.nfev, True
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) if covariance else None
    r = prob._eval(x).r
    std = np.zeros(len(names))
    nf = int(free.sum())
    scale = np.concatenate([sp[free], sensor_scale(layout) if layout.size else np.zeros(0)])
    if cov is not None:
        full_std = np.sqrt(np.clip(np.diag(cov), 0.0, None)) * scale
        std[free] = full_std[:nf]
        cov_eps = np.zeros((len(names), len(names)))
        cov_eps[np.ix_(free, free)] = cov[:nf, :nf] * np.outer(sp[free], sp[free])
    else:
        full_std = np.full(scale.size, np.nan)
        std[free] = np.nan
        cov_eps = None
    return Estimate(
        errors=prob.errors(x), std=std, method=method, estimated=free, identifiability=ident,
        success=success, status=int(status), message=str(message), iterations=prob.njev,
        nfev=int(nfev), cost=float(0.5 * r @ r),
        prior_cost=float(0.5 * x[:nf] @ x[:nf]) if method == "map" else 0.0,
        n_residuals=int(r.size), noise=noise, warnings=tuple(warnings),
        sensor=layout, sensor_values=prob.sensor_values(x), sensor_std=full_std[nf:],
        covariance=cov_eps)


def frame_uncertainty(machine: Machine, est: Estimate,
                      attitude: np.ndarray | None = None) -> np.ndarray:
    """Posterior std of each platform's attitude as the model predicts it, (P, 3) rad.

    Evaluated at the module displacements of the nominal IK of ``attitude``
    (default home): the uncertainty of the absolute platform frame that remains
    after calibration (SPEC §7.7), propagated from the posterior covariance.
    """
    if est.covariance is None:
        raise ValueError("the estimate has no covariance (estimate(..., covariance=True))")
    att = np.zeros((1, 3)) if attitude is None else np.atleast_2d(attitude)
    from hipcal.kinematics import inverse_kinematics

    modules = inverse_kinematics(machine, None, att, platform=1).modules
    out = np.zeros((machine.n_platforms, 3))
    for j in range(machine.n_platforms):
        try:
            _, g = fk_jacobian(machine, est.errors, modules, platform=j + 1)
        except InputError:      # an estimate so far off that FK fails: nothing to say
            out[j] = np.nan
            continue
        out[j] = np.sqrt(np.clip(np.diag(g[0] @ est.covariance @ g[0].T), 0.0, None))
    return out
