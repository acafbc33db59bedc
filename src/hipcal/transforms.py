"""Batched rotation maths: the one place for Euler angles, rotation errors and wrapping.

Attitudes are (alpha, beta, gamma) in rad with R = Rz(gamma) Ry(beta) Rx(alpha)
(SPEC §2, Eq. 14); arrays are batched over a leading pose axis. scipy's
:class:`~scipy.spatial.transform.Rotation` does the conversions that it does
fast (imported by the functions that use it: ``scipy.spatial`` costs ~0.3 s of
start-up, issue 13); the Euler-rate matrix and the closed-form matrix come from
the chain kernels, in numpy, so that every path agrees to the last bit.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from hipcal.chain import euler_matrix, euler_rates

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = ["matrices_from_euler", "euler_from_matrices", "rotation_log", "body_rates",
           "euler_rate_matrices", "wrap_angle", "rotations_from_euler"]

_TWO_PI = 2.0 * math.pi


def rotations_from_euler(att: np.ndarray) -> Rotation:
    """scipy Rotations of attitudes ``att`` (..., 3) rad (alpha, beta, gamma)."""
    from scipy.spatial.transform import Rotation

    att = np.asarray(att, dtype=float)
    return Rotation.from_euler("ZYX", att[..., ::-1])


def matrices_from_euler(att: np.ndarray) -> np.ndarray:
    """R = Rz(gamma) Ry(beta) Rx(alpha) of attitudes ``att`` (..., 3) rad: (..., 3, 3)."""
    att = np.asarray(att, dtype=float)
    r = np.stack(np.broadcast_arrays(*euler_matrix(att[..., 0], att[..., 1], att[..., 2])),
                 axis=-1)
    return r.reshape(*att.shape[:-1], 3, 3)


def euler_from_matrices(rot: np.ndarray) -> np.ndarray:
    """Attitudes (alpha, beta, gamma) rad, (..., 3), of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    rot = np.asarray(rot, dtype=float)
    shape = rot.shape[:-2]
    att = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_euler("ZYX")[:, ::-1]
    return att.reshape(*shape, 3)


def rotation_log(measured: np.ndarray, model: np.ndarray) -> np.ndarray:
    """log(R_measured^T R_model) as rotation vectors, (M, 3), rad; inputs Euler (M, 3) rad.

    The attitude error of SPEC §7.2 (its norm is the geodesic angle).
    """
    return (rotations_from_euler(measured).inv() * rotations_from_euler(model)).as_rotvec()


def euler_rate_matrices(att: np.ndarray) -> np.ndarray:
    """E(theta): base-frame angular velocity per Euler-angle rate, (M, 3 xyz, 3 angle).

    omega = E(theta) dtheta for attitudes ``att`` (M, 3) rad.
    """
    att = np.asarray(att, dtype=float)
    return np.stack([np.stack(c, axis=-1) for c in euler_rates(att[:, 0], att[:, 1], att[:, 2])],
                    axis=-1)


def body_rates(att: np.ndarray) -> np.ndarray:
    """R(theta)^T E(theta): body angular velocity per Euler-angle rate, (M, 3, 3).

    R(theta + d) = R(theta) exp([B d]x) to first order, B = body_rates(theta).
    """
    att = np.asarray(att, dtype=float)
    return np.einsum("mba,mbc->mac", matrices_from_euler(att), euler_rate_matrices(att))


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi)."""
    return (np.asarray(x, dtype=float) + math.pi) % _TWO_PI - math.pi
