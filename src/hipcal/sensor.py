"""Attitude sensor models (SPEC §7.7): one :class:`SensorModel` per kind, in a registry.

A sensor model says what an attitude sensor reports for a platform rotation R_j,
as a function of nuisance parameters that are estimated with the machine and
never used for compensation. Each model holds, in one place: its parameter
layout and names for a dataset, the forward model (used by estimation,
validation and simulation alike), its Jacobian, start values, priors, what the
machine errors can imitate, and the plain statements the report makes.

The built-in kinds (:data:`SENSOR_MODELS`):

- ``ideal``: the reading is R_j (the paper's assumption); no parameters.
- ``imu``: an IMU on platform j reports R_meas = Rz(psi) Lev R_j M_j with
  M_j = Rz(m_z) Ry(m_y) Rx(m_x) the mount rotation (prior std 2 deg per angle) and
  psi = psi_rj the heading of IMU j in run r (flat prior).
- ``imu+drift``: also a linear heading drift per run, psi = psi_rj + w_rj t (needs ``t_s``).
- ``imu+tilt``: also the base tilt Lev = Ry(t_y) Rx(t_x) (prior std 1 deg).
- ``imu+latency`` (``imu+drift+latency``): also a latency tau_j per IMU (SPEC §12): the
  reading is that of R_j(t - tau_j) = R_j exp(-tau_j [omega]x) to first order, omega the
  platform's body angular velocity from the module velocities (flat prior; needs
  velocity columns).

Reference rows (``reference`` = 1) are absolute attitudes: R_meas = R_j.

A new kind is a subclass of :class:`SensorModel` (``layout`` and ``reading``; the
rest has defaults) passed to :func:`register_sensor_model`; ``--sensor`` then
offers it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.data import Dataset
from hipcal.errors import InputError
from hipcal.latency import delay_rotations
from hipcal.registry import Registry
from hipcal.transforms import (
    body_rates,
    euler_from_matrices,
    matrices_from_euler,
    rotations_from_euler,
)

__all__ = ["SensorModel", "SensorLayout", "PlatformRows", "SensorReading", "IdealSensor",
           "ImuSensor", "ImuLayout", "SENSOR_MODELS", "register_sensor_model", "sensor_model",
           "sensor_layout", "default_sensor", "MOUNT_PRIOR_DEG", "TILT_PRIOR_DEG",
           "IDEAL_SENSOR_NOTE"]

MOUNT_PRIOR_DEG = 2.0
TILT_PRIOR_DEG = 1.0
#: Scale of a parameter with a flat prior in the estimation (1 deg, 1 deg/s).
_FLAT_SCALE = math.radians(1.0)
#: File units of sensor parameters and their conversion from the internal units.
_TO_FILE_UNITS = {"deg": np.rad2deg, "deg/s": np.rad2deg, "ms": lambda s: 1e3 * s}


# ----------------------------------------------------------------------------------------
# the pieces every sensor model exchanges with estimation


@dataclass(frozen=True, eq=False)
class SensorLayout:
    """The nuisance parameters of a sensor model on one dataset.

    Attributes
    ----------
    model : SensorModel
        The kind that made the layout (it evaluates readings of this layout).
    names : tuple of str
        Parameter names, e.g. ``mount_x_p1``, ``heading_p1_run1``.
    prior : ndarray, shape (Q,)
        Prior std in internal units (rad, rad/s, s); ``inf`` = flat prior.
    units : tuple of str
        File units of each parameter (``deg``, ``deg/s``, ``ms``); values are held in rad,
        rad/s, s.
    """

    model: SensorModel
    names: tuple[str, ...]
    prior: np.ndarray
    units: tuple[str, ...]

    @property
    def kind(self) -> str:
        return self.model.name

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def scale(self) -> np.ndarray:
        """Scale of each parameter in the estimation: its prior std, or 1 deg (1 deg/s)."""
        return np.where(np.isfinite(self.prior), self.prior, _FLAT_SCALE)

    def in_file_units(self, values: np.ndarray) -> np.ndarray:
        """``values`` (Q,) in internal units -> file units (:attr:`units`)."""
        values = np.asarray(values, dtype=float)
        out = np.empty_like(values)
        for k, unit in enumerate(self.units):
            out[k] = _TO_FILE_UNITS[unit](values[k])
        return out


@dataclass(frozen=True, eq=False)
class PlatformRows:
    """The groups of one platform whose readings are modelled, at the model's FK.

    Attributes
    ----------
    platform : int
        0-based platform index.
    groups : ndarray of int, shape (M,)
        Indices into the dataset's groups.
    attitudes : ndarray, shape (M, 3)
        Platform attitudes (alpha, beta, gamma) the model predicts, rad.
    rotations : ndarray, shape (M, 3, 3)
        The same as rotation matrices R_j.
    rates : ndarray, shape (M, 3) or None
        Euler-angle rates of the platform at the rows, rad/s (SPEC §12), filled when the
        model asks for them (:attr:`SensorModel.needs_rates`); None otherwise.
    """

    platform: int
    groups: np.ndarray
    attitudes: np.ndarray
    rotations: np.ndarray
    rates: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class SensorReading:
    """The modelled readings of :class:`PlatformRows`, with their derivatives.

    Derivatives are right perturbations: a reading R moves to R exp([w]x).

    Attributes
    ----------
    rotations : ndarray, shape (M, 3, 3)
        Modelled measured rotations.
    platform_map : ndarray, shape (M, 3, 3)
        B with R_j exp([d]x) -> R exp([B d]x) (first order): how a platform rotation
        shows in the reading (M_j^T for a mounted IMU, I for an ideal sensor).
    columns : ndarray, shape (M, 3, Q) or None
        dw/d(parameter) (rad per rad, rad per rad/s); None when not asked for.
    """

    rotations: np.ndarray
    platform_map: np.ndarray
    columns: np.ndarray | None

    def residual_jacobian(self, jr: np.ndarray) -> np.ndarray:
        """d(residual)/d(parameters), (M, 3, Q), of the residual log(R_meas^T R) whose
        right-Jacobian inverse at each row is ``jr`` (M, 3, 3): J_r^-1 columns."""
        return jr @ self.columns


class SensorModel:
    """One kind of attitude sensor (SPEC §7.7). Subclasses implement :meth:`layout`
    and :meth:`reading`; every other method has a default.

    Attributes
    ----------
    name : str
        The ``--sensor`` value.
    summary : str
        One clause for ``--sensor`` help ("mount rotation per IMU, heading per run").
    has_parameters : bool
        False only for ideal sensors (then every estimation method applies).
    plannable : bool
        ``hipcal plan`` can assume this model (its parameters need no timing of a real run).
    report_text : str
        What the report says about the model (Markdown, one paragraph).
    frame_warning : str or None
        Shown when a platform has no reference row: what the model leaves undetermined.
    needs_rates : bool
        :meth:`reading` needs :attr:`PlatformRows.rates` (a latency, SPEC §12).
    """

    name: str = ""
    summary: str = ""
    has_parameters: bool = True
    plannable: bool = False
    report_text: str = ""
    frame_warning: str | None = None
    needs_rates: bool = False

    def layout(self, dataset: Dataset) -> SensorLayout:
        """The parameter layout of this model on ``dataset``."""
        raise NotImplementedError

    def reading(self, layout: SensorLayout, values: np.ndarray, rows: PlatformRows, *,
                jacobian: bool = True) -> SensorReading:
        """What the sensor reports for ``rows`` with parameters ``values`` (Q,).

        A NaN parameter makes the readings that use it NaN (a run seen only in
        held-out data).
        """
        raise NotImplementedError

    def initial(self, layout: SensorLayout, dataset: Dataset,
                predicted: np.ndarray) -> np.ndarray:
        """Start values (Q,) of the estimation; ``predicted`` (K, P, 3) rad are the
        attitudes of the starting machine (FK from home). Default zeros."""
        return np.zeros(layout.size)

    def simulate_options(self) -> dict[str, object]:
        """Keyword arguments of :func:`hipcal.simulate.simulate` that draw this model's
        errors from its priors, for one run (a Monte-Carlo calibration)."""
        raise InputError(f"sensor model {self.name} cannot be simulated")

    def blocks(self, layout: SensorLayout) -> dict[str, list[int]]:
        """Groups of parameters whose imitation by machine errors is reported together,
        label -> indices. Default: one block per parameter."""
        return {n: [k] for k, n in enumerate(layout.names)}

    def model_fields(self, layout: SensorLayout, values: np.ndarray,
                     std: np.ndarray) -> dict | None:
        """The ``"sensor"`` object of a calibrated model file (SPEC §12), or None (default):
        estimated parameters the model file keeps."""
        return None

    def summary_lines(self, layout: SensorLayout, values: np.ndarray,
                      std: np.ndarray) -> list[str]:
        """Lines of the console summary on the estimated parameters (default none)."""
        return []

    def confusion_notes(self, layout: SensorLayout, j_eps: np.ndarray, j_sensor: np.ndarray,
                        names: tuple[str, ...], rank_ideal: int,
                        rank: int) -> tuple[str, ...]:
        """Which machine parameters each block of sensor parameters can imitate (computed
        from the prior-scaled machine Jacobian ``j_eps`` (M, n) and the scaled sensor
        Jacobian ``j_sensor`` (M, Q))."""
        notes = [f"the sensor model ({self.name}) lowers the rank of the machine parameters "
                 f"from {rank_ideal} to {rank}: {rank_ideal - rank} machine directions can no "
                 "longer be told apart from sensor errors"]
        partly = []
        for key, cols in self.blocks(layout).items():
            target = j_sensor[:, cols]
            coef, *_ = np.linalg.lstsq(j_eps, target, rcond=None)
            rel = np.linalg.norm(j_eps @ coef - target) / max(np.linalg.norm(target), 1e-300)
            weight = np.linalg.norm(coef, axis=1)
            top = [names[i] for i in np.argsort(-weight)[:6] if weight[i] > 0.05 * weight.max()]
            if rel < 1e-6:
                notes.append(f"{key}: exactly imitated by machine errors (fit residual "
                             f"{rel:.1e}), mainly {', '.join(top)}: the data cannot tell them "
                             "apart")
            else:
                partly.append(f"{key} ({rel:.2g})")
        if partly:
            notes.append("only partly imitated by machine errors, so the data separate them "
                         "(relative fit residual): " + ", ".join(partly))
        return tuple(notes)

    def calibration_notes(self, dataset: Dataset, identifiability: object,
                          frame_deg: np.ndarray | None) -> tuple[list[str], list[str]]:
        """(notes, the severe ones among them) a calibration with this model carries.

        ``identifiability`` is the calibration's :class:`hipcal.identify.Identifiability`;
        ``frame_deg`` (P, 3) the posterior std of each platform's absolute attitude at
        home, deg, or None.
        """
        notes = list(identifiability.sensor_notes)
        severe = []
        if frame_deg is not None:
            for j in range(dataset.n_platforms):
                u = " / ".join(f"{x:.3f}" for x in frame_deg[j])
                if (dataset.reference & dataset.measured[:, j]).any():
                    notes.append(f"platform {j + 1}: reference rows fix the absolute platform "
                                 f"frame to {u} deg (alpha / beta / gamma, 1 sigma)")
                else:
                    notes.append(
                        f"platform {j + 1}: IMU data alone cannot fix the absolute platform "
                        f"frame: it stays uncertain by {u} deg (alpha / beta / gamma, 1 sigma, "
                        "from the posterior), and every compensated command inherits that. One "
                        "reference row for this platform at the home pose (a fixture pins one "
                        "platform at a time; reference = 1, sigma_deg 0.01) would remove it")
                    severe.append(notes[-1])
        return notes, severe


# ----------------------------------------------------------------------------------------
# ideal sensors


IDEAL_SENSOR_NOTE = (
    "attitude sensors are assumed ideal (the paper's assumption): IMU mounting errors are "
    "assumed zero and cannot be seen in the data. A mount rotation is exactly "
    "indistinguishable from a rotation of the platform's S-joint triangle, so a 1 deg mount "
    "error ignored puts about 1 deg of error into every compensated command while the fit "
    "residuals look perfect. Record a run column and reference rows and use --sensor imu to "
    "model the sensors (docs/calibration-guide.md)")


class IdealSensor(SensorModel):
    """The reading is the platform attitude itself (the paper's assumption)."""

    name = "ideal"
    summary = "the paper's assumption"
    has_parameters = False
    plannable = True
    report_text = (
        "Sensor model: **ideal** (the paper's assumption). The IMU readings are taken as "
        "the platforms' true attitudes: mounting errors are assumed zero and cannot be "
        "seen in the data, and any mount rotation goes straight into the compensated "
        "commands. The absolute-frame uncertainty below holds only under that assumption.")

    def layout(self, dataset: Dataset) -> SensorLayout:
        return SensorLayout(self, (), np.zeros(0), ())

    def reading(self, layout: SensorLayout, values: np.ndarray, rows: PlatformRows, *,
                jacobian: bool = True) -> SensorReading:
        m = rows.rotations.shape[0]
        return SensorReading(rows.rotations, np.broadcast_to(np.eye(3), (m, 3, 3)),
                             np.zeros((m, 3, 0)) if jacobian else None)

    def simulate_options(self) -> dict[str, object]:
        return {}

    def calibration_notes(self, dataset: Dataset, identifiability: object,
                          frame_deg: np.ndarray | None) -> tuple[list[str], list[str]]:
        notes = [IDEAL_SENSOR_NOTE]
        if default_sensor(dataset) != "ideal":
            notes.append("the dataset has run and/or reference information but --sensor ideal "
                         "was chosen: per-run IMU headings and mount rotations are being "
                         "explained as machine errors, which corrupts the model")
            return notes, notes[1:]
        return notes, []


# ----------------------------------------------------------------------------------------
# IMUs: mount, heading per run, drift, base tilt


@dataclass(frozen=True, eq=False)
class ImuLayout(SensorLayout):
    """Layout of the IMU models: where each parameter sits in ``names``.

    Attributes
    ----------
    mount : ndarray of int, shape (P, 3)
        Index of each platform's mount angles (x, y, z), -1 for an unmeasured platform.
    heading, drift : ndarray of int, shape (K, P)
        Index of the heading (drift) parameter of each (group, platform); -1 where
        none applies (reference rows, unmeasured, or no drift).
    tilt : ndarray of int, shape (2,)
        Index of (tilt_x, tilt_y), or -1.
    t_s : ndarray, shape (K,)
        Group times, s (0 without drift).
    latency : ndarray of int, shape (P,)
        Index of each IMU's latency (s), -1 for none.
    """

    mount: np.ndarray
    heading: np.ndarray
    drift: np.ndarray
    tilt: np.ndarray
    t_s: np.ndarray
    latency: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class _ImuColumns:
    """The blocks of an IMU reading's derivative (see :meth:`ImuSensor.reading`):
    mount rows share one 3 x 3 block, a heading (drift) is one column per row."""

    size: int
    imu: np.ndarray             # rows read through the IMU (not reference rows)
    mount: np.ndarray           # (3,) parameter indices of the mount, or -1
    mount_rates: np.ndarray     # (3, 3) body rates of the mount angles
    heading: np.ndarray         # (M,) parameter index of each row's heading
    z_body: np.ndarray          # (M, 3) R^T Z
    drift_rows: np.ndarray      # rows with a drift
    drift: np.ndarray           # (M,) parameter index of each row's drift
    t_s: np.ndarray             # (M,) row times, s
    tilt: np.ndarray            # (2,) parameter indices of the tilt, or -1
    tilt_axes: list[np.ndarray]  # (M, 3) R^T Rz w per tilt angle
    latency: int = -1           # parameter index of the latency, or -1
    latency_axis: np.ndarray | None = None  # (M, 3) -M^T omega (0 on reference rows)

    def apply(self, jr: np.ndarray) -> np.ndarray:
        """``jr`` (M, 3, 3) applied block by block: (M, 3, Q)."""
        out = np.zeros((jr.shape[0], 3, self.size))
        imu = self.imu
        if self.mount[0] >= 0:
            out[np.ix_(imu, np.arange(3), self.mount)] = jr[imu] @ self.mount_rates
        col = np.einsum("mab,mb->ma", jr, self.z_body)
        out[imu, :, self.heading[imu]] = col[imu]
        d = self.drift_rows
        if d.size:
            out[d, :, self.drift[d]] = col[d] * self.t_s[d][:, None]
        for k, axis in zip(self.tilt[self.tilt >= 0], self.tilt_axes, strict=True):
            out[imu, :, k] = np.einsum("mab,mb->ma", jr, axis)[imu]
        if self.latency >= 0:
            out[:, :, self.latency] = np.einsum("mab,mb->ma", jr, self.latency_axis)
        return out


@dataclass(frozen=True, eq=False)
class _ImuReading(SensorReading):
    """An IMU reading: J_r^-1 is applied block by block (one 3 x 3 product for a mount)."""

    parts: _ImuColumns

    def residual_jacobian(self, jr: np.ndarray) -> np.ndarray:
        return self.parts.apply(jr)


def _rz(psi: np.ndarray) -> np.ndarray:
    """Rz(psi) of angles psi (M,) rad: (M, 3, 3)."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros(psi.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


class ImuSensor(SensorModel):
    """IMUs with a mount rotation each, a heading per run, optionally a heading drift per
    run and a base tilt: R_meas = Rz(psi_rj + w_rj t) Ry(t_y) Rx(t_x) R_j M_j (SPEC §7.7).

    Parameters
    ----------
    name, summary : str
        See :class:`SensorModel`.
    drift, tilt : bool
        Estimate a heading drift per run (rad/s; needs ``t_s``) and the base tilt.
    latency : bool
        Estimate a latency per IMU (s; needs module velocities, SPEC §12).
    """

    frame_warning = (
        "IMU data alone cannot fix the absolute platform frame (a mount rotation is "
        "indistinguishable from a rotation of the S-joint triangle, a per-run heading "
        "from a common rotation about Z). One reference row per platform at the home "
        "pose (a fixture pins one platform at a time; reference = 1, sigma_deg 0.01) "
        "removes this uncertainty.")

    def __init__(self, name: str, summary: str, *, drift: bool = False,
                 tilt: bool = False, latency: bool = False) -> None:
        self.name, self.summary, self.drift, self.tilt = name, summary, drift, tilt
        self.latency = self.needs_rates = latency
        # A drift needs the timing of a real run, a latency its velocities: a plan has neither.
        self.plannable = not (drift or latency)
        self.report_text = (
            f"Sensor model: **{name}**. Per IMU a mount rotation (prior std "
            f"{MOUNT_PRIOR_DEG:g} deg per angle) and a heading per run (flat prior) are "
            "estimated with the machine as nuisance parameters; they are reported here and "
            "never used for compensation. Reference rows enter as absolute attitudes with "
            "their own sigma."
            + (" Each IMU also has a latency (ms, flat prior): it reads the platform attitude "
               "of t - latency, the attitude rate coming from the module velocities through "
               "the kinematics." if latency else ""))

    def layout(self, dataset: Dataset) -> ImuLayout:
        K, P = dataset.n_groups, dataset.n_platforms
        names: list[str] = []
        prior: list[float] = []
        units: list[str] = []
        mount = -np.ones((P, 3), dtype=int)
        heading = -np.ones((K, P), dtype=int)
        drift = -np.ones((K, P), dtype=int)
        tilt = -np.ones(2, dtype=int)
        latency = -np.ones(P, dtype=int)
        t_s = np.zeros(K)

        def add(name: str, std: float, unit: str = "deg") -> int:
            names.append(name)
            prior.append(std)
            units.append(unit)
            return len(names) - 1

        imu = dataset.measured & ~dataset.reference[:, None]
        if self.drift:
            if dataset.t_s is None:
                raise InputError(f"{self.name} needs a t_s column (the drift is per "
                                 "second)", file=dataset.source, option="sensor")
            t_s = np.asarray(dataset.t_s, dtype=float)
        if self.latency and not np.any(imu & np.any(dataset.velocities_mm_s != 0.0,
                                                    axis=1)[:, None]):
            raise InputError("no module velocities in the dataset: latency undetermined; "
                             "measure while moving with v columns (v1_mm_s, v2_mm_s, "
                             "v3_mm_s), or use --sensor imu", file=dataset.source,
                             option="sensor")
        for j in range(P):
            if not imu[:, j].any():
                continue
            for a, ax in enumerate("xyz"):
                mount[j, a] = add(f"mount_{ax}_p{j + 1}", math.radians(MOUNT_PRIOR_DEG))
            if self.latency:
                latency[j] = add(f"latency_p{j + 1}", math.inf, "ms")
            for r in np.unique(dataset.run[imu[:, j]]):
                rows = imu[:, j] & (dataset.run == r)
                heading[rows, j] = add(f"heading_p{j + 1}_run{r}", math.inf)
                if self.drift:
                    drift[rows, j] = add(f"drift_p{j + 1}_run{r}", math.inf, "deg/s")
        if self.tilt and imu.any():
            tilt[0] = add("tilt_x", math.radians(TILT_PRIOR_DEG))
            tilt[1] = add("tilt_y", math.radians(TILT_PRIOR_DEG))
        return ImuLayout(self, tuple(names), np.array(prior), tuple(units), mount, heading,
                         drift, tilt, t_s, latency)

    def values(self, layout: ImuLayout, run: np.ndarray, *, mount: np.ndarray | None = None,
               heading: np.ndarray | None = None, drift: np.ndarray | None = None,
               tilt: np.ndarray | None = None,
               latency: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The parameter vector (Q,) of given sensor errors, and the mask of those given.

        Parameters
        ----------
        layout : ImuLayout
        run : ndarray of int, shape (K,)
            Run of each group of the layout's dataset.
        mount : ndarray, shape (P, 3), optional
            Mount angles (x, y, z) per IMU, rad.
        heading, drift : ndarray, shape (R, P), optional
            Heading (rad) and drift (rad/s) of run r in row r - 1, per IMU.
        tilt : ndarray, shape (2,), optional
            (tilt_x, tilt_y), rad.
        latency : ndarray, shape (P,), optional
            Latency per IMU, s.
        """
        values = np.zeros(layout.size)
        given = np.zeros(layout.size, dtype=bool)
        for j in range(layout.mount.shape[0]):
            if mount is not None and layout.mount[j, 0] >= 0:
                values[layout.mount[j]] = mount[j]
                given[layout.mount[j]] = True
            for index, block in ((layout.heading, heading), (layout.drift, drift)):
                rows = index[:, j] >= 0
                if block is not None and rows.any():
                    values[index[rows, j]] = block[run[rows] - 1, j]
                    given[index[rows, j]] = True
        if tilt is not None and layout.tilt[0] >= 0:
            values[layout.tilt] = tilt
            given[layout.tilt] = True
        lat = _latency_index(layout)
        if latency is not None and (lat >= 0).any():
            values[lat[lat >= 0]] = np.asarray(latency)[lat >= 0]
            given[lat[lat >= 0]] = True
        return values, given

    def reading(self, layout: ImuLayout, values: np.ndarray, rows: PlatformRows, *,
                jacobian: bool = True) -> SensorReading:
        rot, groups, j = rows.rotations, rows.groups, rows.platform
        m = rot.shape[0]
        h_idx = layout.heading[groups, j]
        ref = h_idx < 0
        mi = layout.mount[j]
        mount_angles = values[mi] if mi[0] >= 0 else np.zeros(3)
        mnt = matrices_from_euler(mount_angles)
        psi = np.where(ref, 0.0, values[np.maximum(h_idx, 0)] if layout.size else 0.0)
        d_idx = layout.drift[groups, j]
        if (d_idx >= 0).any():
            psi = psi + np.where(d_idx >= 0, values[np.maximum(d_idx, 0)], 0.0) * \
                layout.t_s[groups]
        tilt_angles = values[layout.tilt] if layout.tilt[0] >= 0 else np.zeros(2)
        ct, st = np.cos(tilt_angles), np.sin(tilt_angles)
        rx = np.array([[1, 0, 0], [0, ct[0], -st[0]], [0, st[0], ct[0]]])
        ry = np.array([[ct[1], 0, st[1]], [0, 1, 0], [-st[1], 0, ct[1]]])
        hz = _rz(np.broadcast_to(psi, (m,)))
        # Latency (SPEC §12): the IMU reads R_j(t - tau) = R_j exp(-tau [omega]x) to first
        # order, omega the body angular velocity; reference rows are not IMU readings.
        lat = int(_latency_index(layout)[j])
        delay, omega = np.broadcast_to(np.eye(3), (m, 3, 3)), np.zeros((m, 3))
        if lat >= 0:
            if rows.rates is None:
                raise ValueError(f"sensor model {self.name} needs the platform rates")
            omega = np.where(ref[:, None], 0.0, np.einsum("mab,mb->ma",
                                                          body_rates(rows.attitudes),
                                                          rows.rates))
            delay = delay_rotations(values[lat], omega)
        model = np.where(ref[:, None, None], rot, hz @ (ry @ rx) @ rot @ delay @ mnt)
        # The IMU sees the platform through its latency and mount (reference rows: neither):
        # R_j exp([d]x) E M = R_j E M exp([M^T E^T d]x).
        platform_map = np.where(ref[:, None, None], np.eye(3),
                                mnt.T @ np.swapaxes(delay, 1, 2))
        if not jacobian:
            return SensorReading(model, platform_map, None)
        # Right perturbations of R = Rz Lev R_j M: mount M exp(B_M dm); heading
        # exp(Z dpsi) R = R exp(R^T Z dpsi); tilt Lev -> exp(w) Lev with
        # w = Ry X dt_x + Y dt_y, so R exp(R^T Rz w).
        axes = [np.einsum("mba,mb->ma", model, hz @ w) for w in
                (ry @ np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))] \
            if layout.tilt[0] >= 0 else []
        parts = _ImuColumns(layout.size, np.flatnonzero(~ref), mi,
                            body_rates(mount_angles[None, :])[0], h_idx, model[:, 2, :],
                            np.flatnonzero(~ref & (d_idx >= 0)), d_idx, layout.t_s[groups],
                            layout.tilt, axes, lat, -omega @ mnt)
        return _ImuReading(model, platform_map, parts.apply(np.broadcast_to(np.eye(3),
                                                                            (m, 3, 3))), parts)

    def initial(self, layout: ImuLayout, dataset: Dataset,
                predicted: np.ndarray) -> np.ndarray:
        """Start values by rotation averaging against the starting machine.

        With the starting machine's platform rotations R_k, each IMU reads
        R_meas,k = Rz(psi_r) R_k M. Alternate: the heading of each run is the planar
        rotation that best maps R_k M onto R_meas,k; the mount is the chordal mean of
        R_k^T Rz(psi_r)^T R_meas,k. A few rounds put mounts of several degrees and any
        heading within reach of the least-squares solve, which a zero start does not.
        Tilt and drift start at zero.
        """
        values = np.zeros(layout.size)
        for j in range(dataset.n_platforms):
            rows = np.flatnonzero((layout.heading[:, j] >= 0)
                                  & np.isfinite(predicted[:, j]).all(axis=1))
            if rows.size == 0:
                continue
            rp = rotations_from_euler(predicted[rows, j]).as_matrix()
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
                rz_t = np.swapaxes(_rz(psi), 1, 2)
                u, _, vt = np.linalg.svd((np.swapaxes(rp, 1, 2) @ rz_t @ rm).sum(axis=0))
                mount = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
            if layout.mount[j, 0] >= 0:
                values[layout.mount[j]] = euler_from_matrices(mount)
        return values

    def simulate_options(self) -> dict[str, object]:
        if self.drift or self.latency:
            raise InputError(f"sensor model {self.name} cannot be simulated from its priors: "
                             f"the {'drift' if self.drift else 'latency'} has none")
        return {"imu_mount_deg": MOUNT_PRIOR_DEG, "runs": 1,
                "base_tilt_deg": TILT_PRIOR_DEG if self.tilt else 0.0}

    def blocks(self, layout: ImuLayout) -> dict[str, list[int]]:
        """The three mount angles of an IMU together, the two tilt angles together,
        every heading and drift on its own."""
        label = list(layout.names)
        for j, idx in enumerate(layout.mount):
            for k in idx[idx >= 0]:
                label[k] = f"mount of the IMU on platform {j + 1}"
        for k in layout.tilt[layout.tilt >= 0]:
            label[k] = "base tilt"
        for j, k in enumerate(_latency_index(layout)):
            if k >= 0:
                label[k] = f"latency of the IMU on platform {j + 1}"
        out: dict[str, list[int]] = {}
        for k, key in enumerate(label):
            out.setdefault(key, []).append(k)
        return out

    def model_fields(self, layout: ImuLayout, values: np.ndarray,
                     std: np.ndarray) -> dict | None:
        """With a latency: ``{"latency_ms": {"1": tau_1, ...}, "latency_std_ms": {...}}``."""
        lat = _latency_index(layout)
        if not (lat >= 0).any():
            return None
        ms = {str(j + 1): k for j, k in enumerate(lat) if k >= 0}
        return {"latency_ms": {j: float(1e3 * values[k]) for j, k in ms.items()},
                "latency_std_ms": {j: float(1e3 * std[k]) for j, k in ms.items()}}

    def summary_lines(self, layout: ImuLayout, values: np.ndarray,
                      std: np.ndarray) -> list[str]:
        return [f"IMU {j + 1} latency: {1e3 * values[k]:.3f} \u00b1 {1e3 * std[k]:.3f} ms"
                for j, k in enumerate(_latency_index(layout)) if k >= 0]


def _latency_index(layout: ImuLayout) -> np.ndarray:
    """Index of each IMU's latency (P,), -1 for none."""
    lat = layout.latency
    return lat if lat is not None else -np.ones(layout.mount.shape[0], dtype=int)


# ----------------------------------------------------------------------------------------
# the registry


#: The sensor models by name (a read-only mapping): what ``--sensor`` offers.
SENSOR_MODELS: Registry[SensorModel] = Registry("sensor model", "sensor")


def register_sensor_model(model: SensorModel) -> SensorModel:
    """Add ``model`` to :data:`SENSOR_MODELS` under ``model.name`` (a new name only)."""
    if not isinstance(model, SensorModel):
        raise TypeError(f"expected a SensorModel, got {type(model).__name__}")
    return SENSOR_MODELS.add(model.name, model)


def sensor_model(kind: str | SensorModel) -> SensorModel:
    """The registered sensor model ``kind`` (a model object is returned as is)."""
    return kind if isinstance(kind, SensorModel) else SENSOR_MODELS.lookup(kind)


def sensor_layout(kind: str | SensorModel, dataset: Dataset) -> SensorLayout:
    """Parameter layout of sensor model ``kind`` on ``dataset``."""
    return sensor_model(kind).layout(dataset)


def default_sensor(dataset: Dataset) -> str:
    """``imu`` when the dataset has a ``run`` column or reference rows, else ``ideal``."""
    has_run = dataset.has_run or len(np.unique(dataset.run)) > 1
    return "imu" if (has_run or bool(dataset.reference.any())) else "ideal"


register_sensor_model(IdealSensor())
register_sensor_model(ImuSensor("imu", "mount rotation per IMU, heading per run"))
register_sensor_model(ImuSensor("imu+drift", "also a heading drift per run, needs t_s",
                                drift=True))
register_sensor_model(ImuSensor("imu+tilt", "also a base tilt", tilt=True))
register_sensor_model(ImuSensor("imu+latency", "also a latency per IMU, needs v columns",
                                latency=True))
register_sensor_model(ImuSensor("imu+drift+latency", "heading drift and latency, needs t_s "
                                "and v columns", drift=True, latency=True))
