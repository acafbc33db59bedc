"""Attitude sensor model (SPEC §7.7): IMU mount, per-run heading, drift, base tilt.

An IMU on platform j reports R_meas = Rz(psi) Lev R_j M_j with

- M_j = Rz(m_z) Ry(m_y) Rx(m_x): the mount rotation (prior std 2 deg per angle);
- psi = psi_rj + w_rj t: the heading of IMU j in run r (flat prior) and, with
  ``imu+drift``, a linear drift per run (needs ``t_s``);
- Lev = Ry(t_y) Rx(t_x): the base tilt against gravity (``imu+tilt``, prior 1 deg).

Reference rows (``reference`` = 1) are absolute attitudes: R_meas = R_j. Sensor
parameters are nuisance parameters: estimated with the machine, reported with
their uncertainty, never used for compensation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hipcal.chain import euler_matrix
from hipcal.data import Dataset
from hipcal.errors import InputError

__all__ = ["SENSOR_MODELS", "SensorLayout", "sensor_layout", "default_sensor", "apply_sensor",
           "MOUNT_PRIOR_DEG", "TILT_PRIOR_DEG"]

SENSOR_MODELS = ("ideal", "imu", "imu+drift", "imu+tilt")
MOUNT_PRIOR_DEG = 2.0
TILT_PRIOR_DEG = 1.0


def default_sensor(dataset: Dataset) -> str:
    """``imu`` when the dataset has a ``run`` column or reference rows, else ``ideal``."""
    has_run = dataset.has_run or len(np.unique(dataset.run)) > 1
    return "imu" if (has_run or bool(dataset.reference.any())) else "ideal"


@dataclass(frozen=True)
class SensorLayout:
    """The nuisance parameters of a sensor model for one dataset.

    Attributes
    ----------
    kind : str
        One of :data:`SENSOR_MODELS`.
    names : tuple of str
        ``mount_x_p1`` ..., ``heading_p1_run1`` ..., ``drift_p1_run1`` ..., ``tilt_x``, ``tilt_y``.
    prior : ndarray, shape (Q,)
        Prior std in rad (rad/s for drift); ``inf`` = flat prior.
    mount : ndarray of int, shape (P, 3)
        Index of each platform's mount angles (x, y, z) in ``names``.
    heading, drift : ndarray of int, shape (K, P)
        Index of the heading (drift) parameter of each (group, platform); -1 where
        none applies (reference rows, unmeasured, or no drift).
    tilt : ndarray of int, shape (2,)
        Index of (tilt_x, tilt_y), or -1.
    t_s : ndarray, shape (K,)
        Group times (0 without drift).
    """

    kind: str
    names: tuple[str, ...]
    prior: np.ndarray
    mount: np.ndarray
    heading: np.ndarray
    drift: np.ndarray
    tilt: np.ndarray
    t_s: np.ndarray

    @property
    def size(self) -> int:
        return len(self.names)


def sensor_layout(kind: str, dataset: Dataset) -> SensorLayout:
    """Parameter layout of sensor model ``kind`` on ``dataset``."""
    if kind not in SENSOR_MODELS:
        raise InputError(f"must be one of {', '.join(SENSOR_MODELS)}, got {kind!r}",
                         option="sensor")
    K, P = dataset.n_groups, dataset.n_platforms
    names: list[str] = []
    prior: list[float] = []
    mount = -np.ones((P, 3), dtype=int)
    heading = -np.ones((K, P), dtype=int)
    drift = -np.ones((K, P), dtype=int)
    tilt = -np.ones(2, dtype=int)
    t_s = np.zeros(K)
    if kind != "ideal":
        imu = dataset.measured & ~dataset.reference[:, None]
        if kind == "imu+drift":
            if dataset.t_s is None:
                raise InputError("imu+drift needs a t_s column (the drift is per "
                                 "second)", file=dataset.source, option="sensor")
            t_s = np.asarray(dataset.t_s, dtype=float)
        for j in range(P):
            if not imu[:, j].any():
                continue
            for a, ax in enumerate("xyz"):
                mount[j, a] = len(names)
                names.append(f"mount_{ax}_p{j + 1}")
                prior.append(math.radians(MOUNT_PRIOR_DEG))
            for r in np.unique(dataset.run[imu[:, j]]):
                rows = imu[:, j] & (dataset.run == r)
                heading[rows, j] = len(names)
                names.append(f"heading_p{j + 1}_run{r}")
                prior.append(math.inf)
                if kind == "imu+drift":
                    drift[rows, j] = len(names)
                    names.append(f"drift_p{j + 1}_run{r}")
                    prior.append(math.inf)
        if kind == "imu+tilt" and imu.any():
            tilt[:] = (len(names), len(names) + 1)
            names += ["tilt_x", "tilt_y"]
            prior += [math.radians(TILT_PRIOR_DEG)] * 2
    return SensorLayout(kind, tuple(names), np.array(prior), mount, heading, drift, tilt, t_s)


def _rz(psi: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    out = np.zeros(psi.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def _matrix(a: np.ndarray) -> np.ndarray:
    r = np.stack(np.broadcast_arrays(*euler_matrix(a[..., 0], a[..., 1], a[..., 2])), -1)
    return r.reshape(a.shape[:-1] + (3, 3))


def apply_sensor(layout: SensorLayout, values: np.ndarray, rot: np.ndarray, groups: np.ndarray,
                 platform: int) -> tuple[np.ndarray, dict]:
    """What IMU ``platform`` (0-based) reports for platform rotations ``rot`` (M, 3, 3).

    Returns the modelled measured rotations (M, 3, 3) and the pieces the Jacobian
    needs: ``mount`` (3, 3) matrix, ``mount_angles`` (3,), ``heading_rot`` (M, 3, 3),
    ``tilt`` (3, 3), ``tilt_angles`` (2,), ``ref`` (M,) bool.
    """
    m = rot.shape[0]
    h_idx = layout.heading[groups, platform]
    ref = h_idx < 0
    mi = layout.mount[platform]
    mount_angles = values[mi] if mi[0] >= 0 else np.zeros(3)
    mnt = _matrix(mount_angles)
    psi = np.where(ref, 0.0, values[np.maximum(h_idx, 0)] if layout.size else 0.0)
    d_idx = layout.drift[groups, platform]
    if (d_idx >= 0).any():
        psi = psi + np.where(d_idx >= 0, values[np.maximum(d_idx, 0)], 0.0) * \
            layout.t_s[groups]
    tilt_angles = values[layout.tilt] if layout.tilt[0] >= 0 else np.zeros(2)
    ct, st = np.cos(tilt_angles), np.sin(tilt_angles)
    rx = np.array([[1, 0, 0], [0, ct[0], -st[0]], [0, st[0], ct[0]]])
    ry = np.array([[ct[1], 0, st[1]], [0, 1, 0], [-st[1], 0, ct[1]]])
    lev = ry @ rx
    hz = _rz(np.broadcast_to(psi, (m,)))
    model = hz @ lev @ rot @ mnt
    model = np.where(ref[:, None, None], rot, model)
    return model, {"mount": mnt, "mount_angles": mount_angles, "heading_rot": hz,
                   "tilt": lev, "tilt_angles": tilt_angles, "ry": ry, "ref": ref,
                   "heading_idx": h_idx, "drift_idx": d_idx}
