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
           "structural_rank", "attitude_sensitivity", "IDENTIFIABLE", "COMBINED",
           "NOT_OBSERVABLE", "BLOCK_ROWS", "identifiability_from_r", "MEMORY_LIMIT_BYTES",
           "CALIBRATION_COPIES", "check_memory", "residuals_match"]

DEFAULT_NOISE_DEG = 0.003
#: Memory bound of one analysis or calibration, bytes (4 GiB, issue 10): a request whose
#: estimated peak (:func:`check_memory`) exceeds it is refused before it starts.
MEMORY_LIMIT_BYTES = 4 * 2**30
#: Jacobian-sized arrays alive at once in a calibration, with a margin (measured: a
#: 20,000-group, 2-platform ``hipcal calibrate`` peaks at 1.39 GB, ~10 times its 118 MB
#: Jacobian plus the interpreter): the 4 GiB bound then admits ~60,000 such groups.
CALIBRATION_COPIES = 12

#: Jacobian rows above which :func:`identifiability` stacks the data in blocks of about
#: this many rows (QR of [R; J_block]): memory O(BLOCK_ROWS x P), never O(M x P) at once.
BLOCK_ROWS = 60_000


def group_sigma(dataset: Dataset, noise: float) -> np.ndarray:
    """Std of each group-mean attitude, shape (K, P), rad (row std / sqrt(rows))."""
    row = np.where(np.isnan(dataset.sigma), noise, dataset.sigma)
    return row[:, None] / np.sqrt(np.maximum(dataset.counts, 1))


def check_memory(dataset: Dataset, n_params: int, *, copies: int = CALIBRATION_COPIES,
                 what: str = "calibrating", limit: int | None = None) -> int:
    """Refuse a request whose Jacobians would not fit in memory, before it starts.

    Parameters
    ----------
    dataset : Dataset
    n_params : int
        Columns of the Jacobian (machine and sensor parameters).
    copies : int
        Jacobian-sized arrays the computation keeps alive at once.
    what : str
        The request, for the message.
    limit : int, optional
        Bound, bytes (default :data:`MEMORY_LIMIT_BYTES`, read at the call).

    Returns
    -------
    int
        The estimated peak, bytes: rows x params x 8 bytes x copies.

    Raises
    ------
    InputError
        The estimate exceeds ``limit`` (names the limit and the largest dataset that fits).
    """
    limit = MEMORY_LIMIT_BYTES if limit is None else int(limit)
    rows = 3 * int(dataset.measured.sum())
    need = rows * n_params * 8 * copies
    if need > limit:
        per_group = 3 * max(dataset.n_platforms, 1) * n_params * 8 * copies
        raise InputError(
            f"{what} {dataset.n_groups} groups x {dataset.n_platforms} platform(s) "
            f"({rows} scalar measurements x {n_params} parameters) needs about "
            f"{need / 2**30:.1f} GiB, more than hipcal's limit of {limit / 2**30:.0f} GiB; "
            f"split the data into parts of at most {max(limit // per_group, 1)} groups",
            file=dataset.source)
    return need


def attitude_sensitivity(dl_dtheta: np.ndarray, dl_deps: np.ndarray) -> np.ndarray:
    """dtheta/deps = -(dL/dtheta)^-1 dL/deps (SPEC §5), closed-form 3 x 3 inverse.

    Parameters
    ----------
    dl_dtheta : ndarray, shape (N, 3, 3)
        Module displacements by attitude, mm/rad.
    dl_deps : ndarray, shape (N, 3, n)
        Module displacements by error parameter (per mm, per rad).

    Returns
    -------
    ndarray, shape (N, 3, n)
        Attitude by error parameter. The same numbers as ``-np.linalg.solve`` (to
        rounding) at a fraction of its per-matrix call cost; a singular pose gives inf/NaN
        rows as the solve's would be meaningless there too.
    """
    m = dl_dtheta
    a, b, c = m[:, 0, 0], m[:, 0, 1], m[:, 0, 2]
    d, e, f = m[:, 1, 0], m[:, 1, 1], m[:, 1, 2]
    g, h, i = m[:, 2, 0], m[:, 2, 1], m[:, 2, 2]
    adj = np.empty_like(m)             # adjugate: inverse times the determinant
    adj[:, 0, 0], adj[:, 0, 1], adj[:, 0, 2] = e * i - f * h, c * h - b * i, b * f - c * e
    adj[:, 1, 0], adj[:, 1, 1], adj[:, 1, 2] = f * g - d * i, a * i - c * g, c * d - a * f
    adj[:, 2, 0], adj[:, 2, 1], adj[:, 2, 2] = d * h - e * g, b * g - a * h, a * e - b * d
    det = a * adj[:, 0, 0] + b * adj[:, 1, 0] + c * adj[:, 2, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = adj / -det[:, None, None]
    return np.einsum("nij,njp->nip", inv, dl_deps)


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
            dth = attitude_sensitivity(dl_dth, dl_de)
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
            from scipy.spatial.transform import Rotation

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
            d = np.einsum("nij,njp->nip", jr @ body, dth)
            j_parts.append((d / s[:, :, None]).reshape(-1, len(names)))
        row_parts.append(np.stack(np.broadcast_arrays(sel[:, None], j, np.arange(3)), axis=-1)
                         .reshape(-1, 3))
    if not r_parts:
        raise InputError("the dataset has no measured attitude", file=dataset.source)
    return Residuals(np.concatenate(r_parts), np.concatenate(j_parts) if jacobian else None,
                     predicted, np.concatenate(row_parts),
                     np.concatenate(js_parts) if (jacobian and use_sensor) else None)


def residuals_match(res: Residuals, dataset: Dataset, noise: float) -> bool:
    """Whether ideal-sensor residuals ``res`` belong to ``dataset`` at attitude noise
    ``noise`` (rad): the same rows, and r = log(R_measured^T R_predicted) / sigma again
    from its predictions (O(M), no FK), so a Jacobian can be reused safely."""
    expect = np.argwhere(dataset.measured)
    rows = res.rows[::3, :2]
    if rows.shape != expect.shape:
        return False
    order = np.lexsort((rows[:, 0], rows[:, 1]))          # platform-major, as built
    if not np.array_equal(rows[order], expect[np.lexsort((expect[:, 0], expect[:, 1]))]):
        return False
    g, j = rows[:, 0], rows[:, 1]
    e = rotation_log(dataset.attitudes[g, j], res.predicted[g, j])
    r = (e / group_sigma(dataset, noise)[g, j][:, None]).ravel()
    return bool(np.allclose(r, res.r, rtol=1e-9, atol=1e-9))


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
    m = jac_scaled.shape[0]
    # One pivoted QR without Q (memory O(M P), never M x M), then the SVD of the small
    # R: J = Q R P^T has the singular values and right vectors of R P^T. scipy is
    # imported here: importing this module stays cheap (hipcal.cli.calibrate, issue 13).
    import scipy.linalg

    r_fac, piv = scipy.linalg.qr(jac_scaled, mode="r", pivoting=True)
    return _classes(r_fac, piv, np.linalg.norm(jac_scaled, axis=0), names, rtol, m)


def identifiability_from_r(r_factor: np.ndarray, col_norm: np.ndarray, names: tuple[str, ...],
                           n_residuals: int, rtol: float = 1e-7) -> Identifiability:
    """Identifiability classes from the R factor of a prior-scaled Jacobian J = Q R.

    Parameters
    ----------
    r_factor : ndarray, shape (k, P)
        Any R with R^T R = J^T J (e.g. of a QR of J built in blocks, unpivoted).
    col_norm : ndarray, shape (P,)
        Column norms of J (those of R, passed to keep the caller's exact values).
    n_residuals : int
        Rows M of J.

    Notes
    -----
    J and R have the same singular values and right singular vectors, and column
    pivoting on R picks the columns it picks on J (it depends only on the norms of
    the projected columns, which Q does not change), so the result is that of
    :func:`identifiability_from_jacobian` up to rounding.
    """
    import scipy.linalg

    r_fac, piv = scipy.linalg.qr(r_factor, mode="r", pivoting=True)
    return _classes(r_fac, piv, col_norm, names, rtol, n_residuals)


def _classes(r_fac: np.ndarray, piv: np.ndarray, col_norm: np.ndarray, names: tuple[str, ...],
             rtol: float, m: int) -> Identifiability:
    """Rank, spectrum, base set and classes from a pivoted R factor (SPEC §7.3)."""
    p = r_fac.shape[1]
    r_fac = r_fac[: min(r_fac.shape[0], p)]         # the rows below P are zeros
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
                    sensor: str | SensorModel = "ideal",
                    block_groups: int | None = None,
                    residuals: Residuals | None = None) -> Identifiability:
    """Identifiability of the error parameters from ``dataset`` at ``errors`` (default nominal).

    Stacks d e/d eps over the dataset with columns scaled by the prior std
    (SPEC §7.3): SVD rank, condition number, spectrum, QR-pivoted base set and
    a class for every parameter. With a sensor model (SPEC §7.7) the sensor
    parameters are free in the data, so the machine Jacobian is projected on the
    complement of their columns first, and what they make indistinguishable is
    stated in ``sensor_notes``.

    ``block_groups``: with ideal sensors, stack the Jacobian this many groups at a
    time into the R factor of its QR (memory of one block, the same rank, spectrum,
    base set and classes to rounding); default: blocks of about :data:`BLOCK_ROWS`
    rows once the data have more rows than that, else one piece.
    """
    if np.ndim(noise) == 0:     # refused: non-positive, non-finite or denormal noise
        check_noise_deg(math.degrees(float(noise)))
    errors = errors or ErrorParameters.zeros(machine.n_platforms)
    layout = sensor_layout(sensor, dataset)
    rows = 3 * int(dataset.measured.sum())
    if layout.size == 0 and residuals is not None:
        return identifiability_from_jacobian(residuals.jac * prior_std(machine, errors.names),
                                             errors.names, rtol)
    if layout.size == 0 and np.ndim(noise) == 0 and (
            block_groups is not None or rows > BLOCK_ROWS):
        per = block_groups or max(1, BLOCK_ROWS // (3 * dataset.n_platforms))
        return _blocked(machine, errors, dataset, float(noise), rtol, int(per))
    check_memory(dataset, len(errors.names) + layout.size, copies=8, what="analysing")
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


def _blocked(machine: Machine, errors: ErrorParameters, dataset: Dataset, noise: float,
             rtol: float, per: int) -> Identifiability:
    """:func:`identifiability` with ideal sensors, ``per`` groups of rows at a time:
    R <- R of the QR of [R; J_block] (SPEC §7.3; J^T J = R^T R throughout)."""
    import scipy.linalg

    sp = prior_std(machine, errors.names)
    p = sp.size
    r_acc = np.zeros((0, p))
    sq = np.zeros(p)
    m = 0
    for start in range(0, dataset.n_groups, per):
        part = dataset.subset(np.arange(start, min(start + per, dataset.n_groups)))
        if not part.measured.any():
            continue
        jb = attitude_residuals(machine, errors, part, noise=noise).jac * sp
        m += jb.shape[0]
        sq += np.einsum("ij,ij->j", jb, jb)
        r_acc = scipy.linalg.qr(np.vstack([r_acc, jb]), mode="r", overwrite_a=True)[0][:p]
    if m == 0:
        raise InputError("the dataset has no measured attitude", file=dataset.source)
    return identifiability_from_r(r_acc, np.sqrt(sq), errors.names, m, rtol)
