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
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import Machine
from hipcal.motion import gait_attitudes
from hipcal.params import ErrorParameters

__all__ = ["euler_rates", "attitude_rates", "delay_rotations", "gait_commands",
           "gait_velocities"]


def gait_commands(machine: Machine, t_s: np.ndarray, law: str,
                  frequency_hz: float) -> np.ndarray:
    """Module displacements (N, 3) mm the controller commands along a gait law at times
    ``t_s``: the nominal IK of platform 1."""
    ik = inverse_kinematics(machine, None, gait_attitudes(t_s, law, frequency_hz), platform=1)
    ik.raise_on_failure("gait pose")
    return ik.modules


def gait_velocities(machine: Machine, t_s: np.ndarray, law: str,
                    frequency_hz: float) -> np.ndarray:
    """Commanded module velocities (N, 3) mm/s along a gait law at times ``t_s``: a central
    difference of :func:`gait_commands` (relative error ~(2 pi f h)^2 / 6 ~ 1e-7)."""
    h = 1e-4 / frequency_hz
    t = np.asarray(t_s, dtype=float)
    return (gait_commands(machine, t + h, law, frequency_hz)
            - gait_commands(machine, t - h, law, frequency_hz)) / (2.0 * h)


def delay_rotations(tau_s: float, omega: np.ndarray) -> np.ndarray:
    """exp(-tau [omega]x): R(t - tau) = R(t) exp(-tau [omega]x) to first order (SPEC §12).

    Parameters
    ----------
    tau_s : float
        Latency, s (NaN gives NaN rotations).
    omega : ndarray, shape (M, 3)
        Body angular velocities, rad/s.

    Returns
    -------
    ndarray, shape (M, 3, 3)
        Rodrigues' formula, with the series near zero.
    """
    w = -tau_s * np.asarray(omega, dtype=float)
    t = np.linalg.norm(w, axis=1)[:, None, None]
    k = np.zeros(w.shape[:1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    k -= np.swapaxes(k, 1, 2)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 1.0 - t**2 / 6.0, np.sin(ts) / ts)
    b = np.where(small, 0.5 - t**2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    return np.eye(3) + a * k + b * (k @ k)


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
        fk = forward_kinematics(machine, errors, dataset.modules_mm[sel], platform=j + 1,
                                check_sizes=False)     # errors may be an estimate
        ok = fk.status == 0
        rates = np.full((sel.size, 3), np.nan)
        rates[ok] = euler_rates(machine, errors, fk.attitudes[ok], fk.q[ok],
                                dataset.velocities_mm_s[sel[ok]], platform=j + 1)
        out[sel, j] = rates
    return out
