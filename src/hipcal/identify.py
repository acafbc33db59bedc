"""Attitude residuals and identifiability of the error parameters (SPEC §7.2, §7.3).

The measurement model: for each group k and each platform j that carries a
sensor, the measured attitude is the model's FK attitude at the measured module
displacements. The residual is the rotation vector
``e = log(R_measured^T R(FK(L; eps)))`` divided by the attitude noise of the
group mean (SPEC §7.2). Its Jacobian is exact: the right-Jacobian inverse of
the rotation log, the body-rate matrix of the Euler angles and dtheta/deps of
:func:`hipcal.kinematics.fk_jacobian`. With a sensor model (SPEC §7.7) the modelled
measurement is the model's reading (:mod:`hipcal.sensor`). Estimation is in
:mod:`hipcal.estimators`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.spatial.transform import Rotation

from hipcal.data import Dataset
from hipcal.errors import InputError, check_noise_deg
from hipcal.kinematics import STATUS_MESSAGES, forward_kinematics, ik_jacobians
from hipcal.latency import euler_rates
from hipcal.machine import Machine
from hipcal.params import ErrorParameters, prior_std
from hipcal.sensor import PlatformRows, SensorLayout, SensorModel, sensor_layout
from hipcal.transforms import body_rates, rotation_log, rotations_from_euler

__all__ = ["DEFAULT_NOISE_DEG", "Residuals", "attitude_residuals", "Identifiability",
           "identifiability", "identifiability_from_jacobian", "group_sigma",
           "structural_rank", "IDENTIFIABLE", "COMBINED", "NOT_OBSERVABLE"]

DEFAULT_NOISE_DEG = 0.003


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
        Attitude sensor model on this dataset (:meth:`hipcal.sensor.SensorModel.layout`);
        None = ideal sensors (the paper's assumption).
    sensor_values : ndarray, shape (Q,), optional
        Sensor parameter values (rad, rad/s); default zeros.

    Raises
    ------
    InputError
        The model cannot reach the measured module displacements of a group (wrong
        units or machine file), or nothing is measured.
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
        # A least-squares trial vector may step beyond an error's size, and FK from a
        # reading far off (IMU heading) may close in another assembly: the fit judges.
        fk = forward_kinematics(machine, errors, dataset.modules_mm[sel], platform=j + 1,
                                guess=start, check_sizes=False, working_assembly=False)
        if not fk.success:
            failed = sel[np.flatnonzero(fk.status != 0)]
            more = f" (and {failed.size - 1} more groups)" if failed.size > 1 else ""
            raise InputError(
                f"group {dataset.group[failed[0]]}{more}: the model cannot reach the measured "
                f"module displacements {np.round(dataset.modules_mm[failed[0]], 3).tolist()} "
                f"mm (platform {j + 1}: {STATUS_MESSAGES[int(fk.status[failed[0] == sel][0])]}"
                "); module displacements in mm and the right machine file?",
                file=dataset.source)
        th = fk.attitudes
        if jacobian:
            # dtheta/deps = -(dL/dtheta)^-1 dL/deps at the FK solution (SPEC §5)
            _, dl_dth, dl_de = ik_jacobians(machine, errors, th, platform=j + 1,
                                            check_sizes=False, working_assembly=False)
            dth = -np.linalg.solve(dl_dth, dl_de)
        predicted[sel, j] = th
        rm = rotations_from_euler(meas)
        if use_sensor:
            # A latency model reads theta - tau theta_dot (SPEC §12). Its Jacobian leaves out
            # d(theta_dot)/d(eps): that term is tau times the change of the rate with the
            # machine errors, second order (tau |omega| ~ 0.01 rad times a relative change
            # of the kinematics of ~1e-2 per mm), so it only slows Gauss-Newton slightly.
            rates = euler_rates(machine, errors, th, fk.q, dataset.velocities_mm_s[sel],
                                platform=j + 1) if sensor.model.needs_rates else None
            reading = sensor.model.reading(
                sensor, sv, PlatformRows(j, sel, th, rotations_from_euler(th).as_matrix(),
                                         rates), jacobian=jacobian)
            e = (rm.inv() * Rotation.from_matrix(reading.rotations)).as_rotvec()
        else:
            e = rotation_log(meas, th)
        s = sig[sel, j][:, None]
        r_parts.append((e / s).ravel())
        if jacobian:
            jr = _right_jacobian_inverse(e)
            body = body_rates(th)
            if use_sensor:
                # The sensor sees the platform's rotation through its own (an IMU's mount).
                body = reading.platform_map @ body
                js_parts.append((reading.residual_jacobian(jr) / s[:, :, None])
                                .reshape(-1, sensor.size))
            d = jr @ body @ dth
            j_parts.append((d / s[:, :, None]).reshape(-1, len(names)))
        row_parts.append(np.stack(np.broadcast_arrays(sel[:, None], j, np.arange(3)), axis=-1)
                         .reshape(-1, 3))
    if not r_parts:
        raise InputError("the dataset has no measured attitude", file=dataset.source)
    return Residuals(np.concatenate(r_parts), np.concatenate(j_parts) if jacobian else None,
                     predicted, np.concatenate(row_parts),
                     np.concatenate(js_parts) if (jacobian and use_sensor) else None)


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
    # One pivoted QR without Q (memory O(M P), never M x M), then the SVD of the small
    # R: J = Q R P^T has the singular values and right vectors of R P^T.
    r_fac, piv = scipy.linalg.qr(jac_scaled, mode="r", pivoting=True)
    r_unpiv = np.empty_like(r_fac)
    r_unpiv[:, piv] = r_fac
    _, s, vt = np.linalg.svd(r_unpiv, full_matrices=True)
    s_full = np.zeros(p)
    s_full[: s.size] = s
    smax = s_full[0] if s_full.size else 0.0
    rank = int(np.sum(s_full > rtol * smax)) if smax > 0 else 0
    cond = float(smax / s_full[rank - 1]) if rank else math.inf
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
                    sensor: str | SensorModel = "ideal") -> Identifiability:
    """Identifiability of the error parameters from ``dataset`` at ``errors`` (default nominal).

    Stacks d e/d eps over the dataset with columns scaled by the prior std
    (SPEC §7.3): SVD rank, condition number, spectrum, QR-pivoted base set and
    a class for every parameter. With a sensor model (SPEC §7.7) the sensor
    parameters are free in the data, so the machine Jacobian is projected on the
    complement of their columns first, and what they make indistinguishable is
    stated in ``sensor_notes``.
    """
    if np.ndim(noise) == 0:     # refused: non-positive, non-finite or denormal noise
        check_noise_deg(math.degrees(float(noise)))
    errors = errors or ErrorParameters.zeros(machine.n_platforms)
    layout = sensor_layout(sensor, dataset)
    res = attitude_residuals(machine, errors, dataset, noise=noise, sensor=layout)
    j_eps = res.jac * prior_std(machine, errors.names)
    if res.jac_sensor is None:
        return identifiability_from_jacobian(j_eps, errors.names, rtol)
    j_n = res.jac_sensor * layout.scale
    u, sv, _ = np.linalg.svd(j_n, full_matrices=False)
    basis = u[:, sv > rtol * sv[0]]
    projected = j_eps - basis @ (basis.T @ j_eps)
    ideal = identifiability_from_jacobian(j_eps, errors.names, rtol)
    out = identifiability_from_jacobian(projected, errors.names, rtol)
    notes = layout.model.confusion_notes(layout, j_eps, j_n, errors.names, ideal.rank, out.rank)
    return dataclasses.replace(out, sensor=layout.kind, rank_ideal=ideal.rank,
                               sensor_notes=notes)
