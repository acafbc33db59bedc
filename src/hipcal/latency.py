"""Platform attitude rates from the module velocities (SPEC §12), for IMU latency.

An IMU read while the machine moves reports the attitude of time t - tau. To first
order that is theta(t) - tau theta_dot(t), with the attitude rate from the
kinematics: theta_dot = (dL/dtheta)^-1 v, v the module velocities (mm/s of the
platform-1 sliders; the platform-2 sliders move with them, at L - s). The sensor
models with a latency (:mod:`hipcal.sensor`, ``imu+latency``) take these rates;
the verdict's latency diagnostic regresses residuals on them.
"""

from __future__ import annotations

import numpy as np

from hipcal.data import Dataset
from hipcal.geometry import leg_geometry
from hipcal.kinematics import forward_kinematics
from hipcal.machine import Machine
from hipcal.params import ErrorParameters

__all__ = ["euler_rates", "attitude_rates"]


def euler_rates(machine: Machine, errors: ErrorParameters | None, attitudes: np.ndarray,
                q: np.ndarray, velocities_mm_s: np.ndarray, *, platform: int = 1) -> np.ndarray:
    """Euler-angle rates theta_dot = (dL/dtheta)^-1 v at FK solutions (SPEC §12).

    Parameters
    ----------
    machine, errors :
        The model (errors None = nominal).
    attitudes : ndarray, shape (N, 3)
        Attitudes of ``platform`` at the rows, rad (FK solutions).
    q : ndarray, shape (N, 3, 6)
        Their joint values (:attr:`hipcal.kinematics.FKResult.q`).
    velocities_mm_s : ndarray, shape (N, 3)
        Module velocities, mm/s.

    Returns
    -------
    ndarray, shape (N, 3)
        (alpha_dot, beta_dot, gamma_dot), rad/s; zeros where v = 0.
    """
    v = np.asarray(velocities_mm_s, dtype=float)
    out = np.zeros(v.shape)
    moving = np.flatnonzero(np.any(v != 0.0, axis=1))
    if moving.size:
        geo = leg_geometry(machine, errors, attitudes[moving], q[moving], platform=platform)
        out[moving] = np.linalg.solve(geo.dl_dtheta, v[moving][:, :, None])[:, :, 0]
    return out


def attitude_rates(machine: Machine, errors: ErrorParameters | None,
                   dataset: Dataset) -> np.ndarray:
    """The attitude rate of every measured (group, platform), (K, P, 3) rad/s (SPEC §12).

    Euler-angle rates (alpha_dot, beta_dot, gamma_dot) of the model ``(machine,
    errors)`` at the groups' module displacements and velocities: NaN where the
    platform is not measured (or the model cannot reach the displacements), zeros
    where the dataset has no velocities (at rest). Residuals of a sensor with latency
    tau follow -tau times these rates (:func:`hipcal.verdict.latency_fit`).
    """
    K, P = dataset.n_groups, dataset.n_platforms
    out = np.full((K, P, 3), np.nan)
    for j in range(P):
        sel = np.flatnonzero(dataset.measured[:, j])
        if sel.size == 0:
            continue
        fk = forward_kinematics(machine, errors, dataset.modules_mm[sel], platform=j + 1)
        ok = fk.status == 0
        rates = np.full((sel.size, 3), np.nan)
        rates[ok] = euler_rates(machine, errors, fk.attitudes[ok], fk.q[ok],
                                dataset.velocities_mm_s[sel[ok]], platform=j + 1)
        out[sel, j] = rates
    return out
