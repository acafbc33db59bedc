"""Leg chains of SPEC §3: constants, forward chain, joint Jacobian, loop residual.

The functions marked *kernel* are written once in plain arithmetic on scalars
or equal-shape arrays: numpy runs them vectorised over all (pose, leg) pairs,
and numba compiles the same source for its per-leg loops
(:mod:`hipcal.kinematics`). Rotations are 9-tuples in row-major order,
vectors 3-tuples. Lengths in mm, angles in rad.

A leg is described by a row of :data:`N_CONST` constants (see
:func:`leg_constants`), computed once from the machine and the error vector.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from hipcal.jit import kernel  # registered with numba at its first use, if installed
from hipcal.machine import Machine
from hipcal.names import LEG_PARAMETERS
from hipcal.params import ErrorParameters

__all__ = ["N_CONST", "leg_constants", "leg_constants_batch", "platform_centres", "leg_frames",
           "leg_frames_cs",
           "loop_residual", "joint_blocks", "solve_newton_step", "slider_wrench", "ideal_start",
           "factor_joint_jacobian", "solve_factored", "wrench_factored",
           "ideal_start_cs", "add_angle", "atan2", "dl_row", "lever_direction",
           "euler_matrix", "euler_rates", "euler_matrix_cs", "euler_rates_cs", "LEG_INDEX",
           "K_FRAME0_ORIGIN", "K_FRAME0_ROTATION",
           "K_COS_TWIST", "K_SIN_TWIST", "K_DH_OFFSETS", "K_LEVER", "K_END_ROTATION",
           "K_END_TRANSLATION", "K_PLATFORM_CENTRE", "K_S_JOINT", "K_SIGN", "K_START_OFFSET",
           "K_START_CS", "with_start_offsets"]

_P = {p: k for k, p in enumerate(LEG_PARAMETERS)}

# Layout of a row of leg constants: offset of each block. The kernels index single
# entries from these offsets; array code takes the public slices below.
_B0 = 0        # 3: frame-0 origin at zero slider reading (includes dL and drb)
_R0 = 3        # 9: frame-0 rotation, Rz(beta_o + dd - pi/2) Rx(pi/2) Rz(pi/2) Ry(-pi/6)
_CA = 12       # 6: cos of the D-H twists alpha_1..alpha_6
_SA = 18       # 6: sin of the twists
_A = 24        # 5: D-H offsets a_1..a_5
_D3 = 29       # 1: lever length l + dl
_RE = 30       # 9: rotation of T_6o (frame 6 -> platform frame)
_TE = 39       # 3: translation of T_6o in platform-frame coordinates
_OP = 42       # 3: platform centre o_j in the base frame
_SL = 45       # 3: S-joint centre in platform coordinates (for the closed-form start)
_SIGN = 48     # 1: -1 when the slider is below its S joint, +1 when above
_DQ = 49       # 6: offsets added to the closed-form start (L, t1, t2, t4, t5, t6)
_DCS = 55      # 10: cos and sin of the five angle offsets, in pairs
N_CONST = 65

#: Blocks of a row of leg constants (index the last axis of :func:`leg_constants`).
#: Frame-0 origin (the U-joint centre) at zero slider reading, base frame, mm (3).
K_FRAME0_ORIGIN = slice(_B0, _B0 + 3)
#: Frame-0 rotation, row-major (9).
K_FRAME0_ROTATION = slice(_R0, _R0 + 9)
#: cos and sin of the D-H twists alpha_1..alpha_6 (6 each).
K_COS_TWIST = slice(_CA, _CA + 6)
K_SIN_TWIST = slice(_SA, _SA + 6)
#: D-H offsets a_1..a_5, mm (5).
K_DH_OFFSETS = slice(_A, _A + 5)
#: Lever length l + dl, mm (a single entry).
K_LEVER = _D3
#: Rotation (row-major, 9) and translation (platform frame, mm, 3) of T_6o.
K_END_ROTATION = slice(_RE, _RE + 9)
K_END_TRANSLATION = slice(_TE, _TE + 3)
#: Platform centre o_j with its errors, base frame, mm (3).
K_PLATFORM_CENTRE = slice(_OP, _OP + 3)
#: S-joint centre in platform coordinates, mm (3).
K_S_JOINT = slice(_SL, _SL + 3)
#: -1 when the slider is below its S joint, +1 when above (a single entry).
K_SIGN = _SIGN
#: Offsets added to the closed-form start of :func:`ideal_start` (6: mm, rad; zero from
#: :func:`leg_constants`, set by :func:`with_start_offsets`) and the cos and sin of the
#: five angle offsets (10, in pairs).
K_START_OFFSET = slice(_DQ, _DQ + 6)
K_START_CS = slice(_DCS, _DCS + 10)

#: Leg order within a platform-pose row: (module index 0..2).
LEG_INDEX = (0, 1, 2)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def platform_centres(machine: Machine, errors: ErrorParameters) -> np.ndarray:
    """Platform centres with errors (SPEC §3, Eq. 14), shape (n_platforms, 3), mm.

    Platform 2's centre error is carried into platform 1 through the ball spline shaft.
    """
    off = errors.platform_offsets()
    cen = np.array([[0.0, 0.0, h] for h in machine.h])
    if machine.n_platforms == 2:
        cen[0] += off[0] + off[1]
        cen[1] += off[1]
    else:
        cen[0] += off[0]
    return cen


def leg_constants(machine: Machine, errors: ErrorParameters, platform: int) -> np.ndarray:
    """Constants of the three legs of ``platform`` (1-based), shape (3, N_CONST), read-only.

    Implements the constant factors of the chain of SPEC §3:
    T_Om (Eq. 10), T_h0 (Eq. 12), the D-H table (Table I) and T_6o (Eq. 13).
    Cached per machine, error vector and platform: a command in blocks asks for the
    same constants several times a block (IK, FK, the check; ~0.2 ms each).
    """
    return _leg_constants_cached(machine, errors.names, errors.values.tobytes(), platform)


@functools.lru_cache(maxsize=64)
def _leg_constants_cached(machine: Machine, names: tuple[str, ...], values: bytes,
                          platform: int) -> np.ndarray:
    out = _leg_constants(machine, ErrorParameters(names, np.frombuffer(values)), platform)
    out.setflags(write=False)
    return out


def _leg_constants(machine: Machine, errors: ErrorParameters, platform: int) -> np.ndarray:
    blocks = errors.leg_blocks()[platform - 1]
    dd = errors.module_angles()
    centre = platform_centres(machine, errors)[platform - 1]
    t_h0 = _rot_x(math.pi / 2) @ _rot_z(math.pi / 2) @ _rot_y(-math.pi / 6)
    out = np.zeros((3, N_CONST))
    for i in range(3):
        e = blocks[i]
        beta = machine.beta_o[i] + dd[i]
        alpha = machine.alpha_o[i] + e[_P["db"]]
        k = out[i]
        k[K_FRAME0_ORIGIN] = (machine.rb * math.cos(beta) + e[_P["drb_x"]],
                          machine.rb * math.sin(beta) + e[_P["drb_y"]],
                          e[_P["drb_z"]] + e[_P["dL"]])
        k[K_FRAME0_ROTATION] = (_rot_z(beta - math.pi / 2) @ t_h0).ravel()
        twists = (-math.pi / 2 + e[_P["dal1"]], -math.pi / 2 + e[_P["dal2"]], e[_P["dal3"]],
                  math.pi / 2 + e[_P["dal4"]], math.pi / 2 + e[_P["dal5"]], -7 * math.pi / 18)
        k[K_COS_TWIST] = np.cos(twists)
        k[K_SIN_TWIST] = np.sin(twists)
        k[K_DH_OFFSETS] = [e[_P[f"da{n}"]] for n in range(1, 6)]
        k[K_LEVER] = machine.l + e[_P["dl"]]
        k[K_END_ROTATION] = (_rot_y(math.pi) @ _rot_z(math.pi / 2 - alpha)).ravel()
        k[K_END_TRANSLATION] = (-machine.ra * math.cos(alpha) - e[_P["dra_x"]],
                          -machine.ra * math.sin(alpha) - e[_P["dra_y"]],
                          -e[_P["dra_z"]])
        k[K_PLATFORM_CENTRE] = centre
        k[K_S_JOINT] = -k[K_END_TRANSLATION]
        k[K_SIGN] = -1.0 if machine.slider_below else 1.0
        k[_DCS:_DCS + 10:2] = 1.0                 # zero start offsets: cos 1, sin 0
    return out


def with_start_offsets(K3: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Leg constants ``K3`` (3, N_CONST) whose closed-form start is shifted by
    ``offsets`` (3, 6): (L mm, t1, t2, t4, t5, t6 rad) per leg.

    The closed-form start ignores the D-H offset and twist errors (SPEC §2 centres
    only): ~1 mm off with the default priors. The kinematics shift it by the error at
    home (:mod:`hipcal.kinematics`), which is nearly constant over the workspace: one
    Newton step fewer for most poses, the same solution.
    """
    out = np.array(K3, dtype=float)
    d = np.asarray(offsets, dtype=float)
    out[:, K_START_OFFSET] = d
    out[:, _DCS:_DCS + 10:2] = np.cos(d[:, 1:])
    out[:, _DCS + 1:_DCS + 10:2] = np.sin(d[:, 1:])
    return out


def leg_constants_batch(K3: np.ndarray, n: int) -> np.ndarray:
    """The constants of three legs repeated for ``n`` poses, shape (N_CONST, 3 n).

    Column ``3 k + i`` is leg ``i`` at pose ``k``: the layout in which the numpy
    backend runs the kernels over all (pose, leg) pairs at once (``K[k]`` is one
    constant of every column).
    """
    return np.tile(np.asarray(K3, dtype=float).T, (1, n))


# ----------------------------------------------------------------------------------------
# kernels: small 3-D algebra on tuples


@kernel
def _rz_right(r, c, s):
    # R @ Rz(theta)
    return (r[0] * c + r[1] * s, r[1] * c - r[0] * s, r[2],
            r[3] * c + r[4] * s, r[4] * c - r[3] * s, r[5],
            r[6] * c + r[7] * s, r[7] * c - r[6] * s, r[8])


@kernel
def _rx_right(r, c, s):
    # R @ Rx(alpha)
    return (r[0], r[1] * c + r[2] * s, r[2] * c - r[1] * s,
            r[3], r[4] * c + r[5] * s, r[5] * c - r[4] * s,
            r[6], r[7] * c + r[8] * s, r[8] * c - r[7] * s)


@kernel
def _matmul(a, b):
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


@kernel
def _matvec(a, v):
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
            a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


@kernel
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def _axpy(s, x, y):
    # s * x + y
    return (s * x[0] + y[0], s * x[1] + y[1], s * x[2] + y[2])


@kernel
def _col(r, k):
    return (r[k], r[3 + k], r[6 + k])


@kernel
def _vec3(K, o):
    # entries o..o+2 of a leg-constant row
    return (K[o], K[o + 1], K[o + 2])


@kernel
def _mat9(K, o):
    # row-major 3x3 block at entries o..o+8 of a leg-constant row
    return (K[o], K[o + 1], K[o + 2], K[o + 3], K[o + 4], K[o + 5], K[o + 6], K[o + 7],
            K[o + 8])


@kernel
def _inv_rows(c1, c2, c3):
    """Rows of the inverse of the matrix with columns c1, c2, c3 (cross-product form)."""
    n1 = _cross(c2, c3)
    n2 = _cross(c3, c1)
    n3 = _cross(c1, c2)
    inv_det = 1.0 / _dot(c1, n1)
    return ((n1[0] * inv_det, n1[1] * inv_det, n1[2] * inv_det),
            (n2[0] * inv_det, n2[1] * inv_det, n2[2] * inv_det),
            (n3[0] * inv_det, n3[1] * inv_det, n3[2] * inv_det))


# Cephes' atan (S. L. Moshier; the coefficients of Go's math.Atan): atan t = t + t z P/Q,
# z = t^2, for |t| <= 0.66; here |t| <= tan(pi/8) after the reductions below.
_ATAN_P = (-8.750608600031904122785e-01, -1.615753718733365076637e+01,
           -7.500855792314704667340e+01, -1.228866684490136173410e+02,
           -6.485021904942025371773e+01)
_ATAN_Q = (2.485846490142306297962e+01, 1.650270098316988542046e+02,
           4.328810604912902668951e+02, 4.853903996359136964868e+02,
           1.945506571482613964425e+02)
_TAN_PI_8 = 0.41421356237309503
_PI_2_LOW = 6.123233995736765886130e-17        # pi/2 - float(pi/2)


def _atan2_compiled(y, x):
    # atan2 for the compiled kernels (atan2's twin): reduced to t = min/max of |x|, |y|
    # in [0, 1], then to [-tan(pi/8), tan(pi/8)] by atan t = pi/4 + atan((t-1)/(t+1)),
    # with one division for the reduction and one for the rational function
    p0, p1, p2, p3, p4 = _ATAN_P
    q0, q1, q2, q3, q4 = _ATAN_Q
    ax, ay = abs(x), abs(y)
    swap = ay > ax
    num = ax if swap else ay
    den = ay if swap else ax
    big = num > _TAN_PI_8 * den
    a = num - den if big else num
    b = num + den if big else den
    t = a / b if b != 0.0 else a                  # b = 0: a is 0 (x = y = 0) or NaN
    z = t * t
    r = t + t * (z * ((((p0 * z + p1) * z + p2) * z + p3) * z + p4)
                 / (((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4))
    if big:
        r = 0.25 * math.pi + (r + 0.5 * _PI_2_LOW)
    if swap:
        r = 0.5 * math.pi - r + _PI_2_LOW
    if x < 0.0:
        r = math.pi - r + 2.0 * _PI_2_LOW
    return r if y >= 0.0 else -r


@kernel(compiled=_atan2_compiled)
def atan2(y, x):
    """Angle of (x, y), rad: ``np.arctan2`` in numpy. *kernel*

    The compiled kernels run a rational approximation instead (Cephes' atan after two
    argument reductions): within 2 ulp of ``np.arctan2`` and ~3x faster than libm's
    (7.6 against 21 ns here; the IK's closed-form start takes 15 a pose, issue 13).
    Signed zeros are not told apart (the kernels are compiled with ``nsz``), two
    infinite arguments give NaN, and the arguments must stay below 8.9e307 in magnitude
    (the reduction adds them; geometry in mm is far inside).
    """
    return np.arctan2(y, x)


@kernel
def euler_matrix(a, b, g):
    """R = Rz(g) Ry(b) Rx(a) (SPEC §2, Eq. 14) as a row-major 9-tuple. *kernel*"""
    return euler_matrix_cs(np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g))


@kernel
def euler_matrix_cs(ca, sa, cb, sb, cg, sg):
    """:func:`euler_matrix` from the cosines and sines of (a, b, g). *kernel*

    For compiled loops that have them already (:func:`euler_rates_cs` takes four of
    them; FK updates them by angle addition).
    """
    return (cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa,
            sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa,
            -sb, cb * sa, cb * ca)


@kernel
def euler_rates(a, b, g):
    """Angular-velocity columns of (alpha, beta, gamma): omega = E @ dtheta. *kernel*

    Returns the three columns Rz(g) Ry(b) X, Rz(g) Y, Z as 3-tuples (base frame).
    """
    return euler_rates_cs(np.cos(b), np.sin(b), np.cos(g), np.sin(g))


@kernel
def euler_rates_cs(cb, sb, cg, sg):
    """:func:`euler_rates` from the cosines and sines of b and g. *kernel*"""
    zero = 0.0 * cb
    return ((cg * cb, sg * cb, -sb), (-sg, cg, zero), (zero, zero, zero + 1.0))


@kernel
def dl_row(yo, e):
    """A leg's row of dL/dtheta (mm/rad): its wrench's orientation part y_o against the
    columns e of :func:`euler_rates` (SPEC §5). *kernel*"""
    return (yo[0] * e[0][0] + yo[1] * e[0][1] + yo[2] * e[0][2],
            yo[0] * e[1][0] + yo[1] * e[1][1] + yo[2] * e[1][2],
            yo[0] * e[2][0] + yo[1] * e[2][1] + yo[2] * e[2][2])


@kernel
def lever_direction(u, s):
    """Unit vector from the U-joint centre u to the S-joint centre s (frames 0 and 6 of
    :func:`leg_frames`), base frame. *kernel*"""
    d0, d1, d2 = s[0] - u[0], s[1] - u[1], s[2] - u[2]
    norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / norm, d1 / norm, d2 / norm


# ----------------------------------------------------------------------------------------
# kernels: the leg chain


@kernel
def leg_frames(K, L, t1, t2, t4, t5, t6):
    """Frames of the leg chain of SPEC §3 at joint values q. *kernel*

    Parameters
    ----------
    K : leg constants (rows of :func:`leg_constants`, indexed ``K[k]``)
    L : slider displacement of this leg, mm
    t1, t2, t4, t5, t6 : passive joint angles, rad

    Returns
    -------
    origins : tuple of 7 3-tuples
        Origins of frames 0..6 in the base frame (frame 6 = S-joint centre).
    rots : tuple of 7 9-tuples
        Rotations of frames 0..6.
    p_end, r_end :
        Position and rotation of the chain end (the platform frame, after T_6o).
    """
    return leg_frames_cs(K, L, np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2), np.cos(t4),
                         np.sin(t4), np.cos(t5), np.sin(t5), np.cos(t6), np.sin(t6))


@kernel(inline=True)
def leg_frames_cs(K, L, c1, s1, c2, s2, c4, s4, c5, s5, c6, s6):
    """:func:`leg_frames` with each passive angle given by its cosine and sine. *kernel*

    For Newton loops that update cos and sin of small steps without the
    transcendental calls (:mod:`hipcal.kinematics`).
    """
    o0 = (K[_B0], K[_B0 + 1], K[_B0 + 2] + L)
    r0 = _mat9(K, _R0)
    # D(theta, d, a, alpha) = Rz(theta) Tz(d) Tx(a) Rx(alpha); x_k is unchanged by Rx.
    rt = _rz_right(r0, c1, s1)
    o1 = _axpy(K[_A], _col(rt, 0), o0)
    r1 = _rx_right(rt, K[_CA], K[_SA])
    rt = _rz_right(r1, c2, s2)
    o2 = _axpy(K[_A + 1], _col(rt, 0), o1)
    r2 = _rx_right(rt, K[_CA + 1], K[_SA + 1])
    o3 = _axpy(K[_A + 2], _col(r2, 0), _axpy(K[_D3], _col(r2, 2), o2))
    r3 = _rx_right(r2, K[_CA + 2], K[_SA + 2])
    rt = _rz_right(r3, c4, s4)
    o4 = _axpy(K[_A + 3], _col(rt, 0), o3)
    r4 = _rx_right(rt, K[_CA + 3], K[_SA + 3])
    rt = _rz_right(r4, c5, s5)
    o5 = _axpy(K[_A + 4], _col(rt, 0), o4)
    r5 = _rx_right(rt, K[_CA + 4], K[_SA + 4])
    rt = _rz_right(r5, c6, s6)
    r6 = _rx_right(rt, K[_CA + 5], K[_SA + 5])
    r_end = _matmul(r6, _mat9(K, _RE))
    p_end = _axpy(1.0, _matvec(r_end, _vec3(K, _TE)), o5)
    return (o0, o1, o2, o3, o4, o5, o5), (r0, r1, r2, r3, r4, r5, r6), p_end, r_end


@kernel
def loop_residual(K, p_end, r_end, rp):
    """Loop-closure residual of SPEC §3 (Eq. 15). *kernel*

    Position error of the chain end against the platform centre, and the
    skew part of R_chain R_platform^T (vanishes exactly at closure).
    """
    dp = _sub(p_end, _vec3(K, _OP))
    # M = R_end @ Rp^T; only the skew part is needed.
    m01 = r_end[0] * rp[3] + r_end[1] * rp[4] + r_end[2] * rp[5]
    m02 = r_end[0] * rp[6] + r_end[1] * rp[7] + r_end[2] * rp[8]
    m10 = r_end[3] * rp[0] + r_end[4] * rp[1] + r_end[5] * rp[2]
    m12 = r_end[3] * rp[6] + r_end[4] * rp[7] + r_end[5] * rp[8]
    m20 = r_end[6] * rp[0] + r_end[7] * rp[1] + r_end[8] * rp[2]
    m21 = r_end[6] * rp[3] + r_end[7] * rp[4] + r_end[8] * rp[5]
    do = (0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01))
    return dp, do


@kernel(inline=True)
def joint_blocks(origins, rots, p_end):
    """Blocks of the 6x6 joint Jacobian dr/dq, q = (L, t1, t2, t4, t5, t6). *kernel*

    J = [[A, B], [C, D]]: rows (position, orientation), columns (L, t1, t2 | t4, t5, t6).
    Each block is returned as three column 3-tuples. The L column is the base Z axis;
    a revolute joint about axis z at point o contributes (z x (p_end - o), z).
    """
    z0 = _col(rots[0], 2)
    z1 = _col(rots[1], 2)
    z3 = _col(rots[3], 2)
    z4 = _col(rots[4], 2)
    z5 = _col(rots[5], 2)
    zero = 0.0 * z0[0]
    ez = (zero, zero, zero + 1.0)
    a = (ez, _cross(z0, _sub(p_end, origins[0])), _cross(z1, _sub(p_end, origins[1])))
    b = (_cross(z3, _sub(p_end, origins[3])), _cross(z4, _sub(p_end, origins[4])),
         _cross(z5, _sub(p_end, origins[5])))
    c = ((zero, zero, zero), z0, z1)
    d = (z3, z4, z5)
    return a, b, c, d


@kernel
def _apply_rows(rows, v):
    return (_dot(rows[0], v), _dot(rows[1], v), _dot(rows[2], v))


@kernel(inline=True)
def factor_joint_jacobian(a, b, c, d):
    """Block elimination of the joint Jacobian J = [[A, B], [C, D]]. *kernel*

    D holds the three S-joint axes, which stay far from coplanar on the working
    branch, so D^-1 is safe; the Schur complement S = A - B D^-1 C is the position
    problem of (L, t1, t2). A's first column is the slider axis e_z and C's is zero
    (:func:`joint_blocks`), so S's first column is e_z and only G's columns 1, 2 are
    formed: the same numbers as the general elimination, without its products by 0.

    Returns
    -------
    (dinv, g1, g2, srows) : rows of D^-1, columns 1 and 2 of G = D^-1 C, rows of S^-1.
        Consumed by :func:`solve_factored` and :func:`wrench_factored`, which share
        one factorisation when a loop needs both (FK).
    """
    dinv = _inv_rows(d[0], d[1], d[2])
    g1 = _apply_rows(dinv, c[1])
    g2 = _apply_rows(dinv, c[2])
    s1 = _sub(a[1], _bmul(b, g1))
    s2 = _sub(a[2], _bmul(b, g2))
    # rows of [e_z, s1, s2]^-1 in the cross-product form of _inv_rows, zeros dropped
    n1 = _cross(s1, s2)
    inv_det = 1.0 / n1[2]
    srows = ((n1[0] * inv_det, n1[1] * inv_det, n1[2] * inv_det),
             (s2[1] * inv_det, -s2[0] * inv_det), (-s1[1] * inv_det, s1[0] * inv_det))
    return dinv, g1, g2, srows


@kernel
def solve_factored(f, b, dp, do):
    """Newton step dq solving J dq = -(dp, do) from :func:`factor_joint_jacobian`'s
    ``f`` and the block B. *kernel*  Returns dq as a 6-tuple."""
    dinv, g1, g2, srows = f
    h = _apply_rows(dinv, do)
    rhs = _sub(dp, _bmul(b, h))
    r1, r2, r3 = srows
    u = (_dot(r1, rhs), r2[0] * rhs[0] + r2[1] * rhs[1], r3[0] * rhs[0] + r3[1] * rhs[1])
    w = (h[0] - g1[0] * u[1] - g2[0] * u[2],
         h[1] - g1[1] * u[1] - g2[1] * u[2],
         h[2] - g1[2] * u[1] - g2[2] * u[2])
    return (-u[0], -u[1], -u[2], -w[0], -w[1], -w[2])


@kernel
def wrench_factored(f, b):
    """:func:`slider_wrench` from :func:`factor_joint_jacobian`'s ``f`` and B. *kernel*"""
    dinv = f[0]
    yp = f[3][0]
    # y_o = -D^-T B^T y_p
    beta = (_dot(b[0], yp), _dot(b[1], yp), _dot(b[2], yp))
    yo = (-(dinv[0][0] * beta[0] + dinv[1][0] * beta[1] + dinv[2][0] * beta[2]),
          -(dinv[0][1] * beta[0] + dinv[1][1] * beta[1] + dinv[2][1] * beta[2]),
          -(dinv[0][2] * beta[0] + dinv[1][2] * beta[1] + dinv[2][2] * beta[2]))
    return yp, yo


@kernel
def solve_newton_step(a, b, c, d, dp, do):
    """Solve J dq = -r by block elimination on the orientation block D. *kernel*

    Returns dq as a 6-tuple (:func:`factor_joint_jacobian`, :func:`solve_factored`).
    """
    return solve_factored(factor_joint_jacobian(a, b, c, d), b, dp, do)


@kernel
def _bmul(b, g):
    # B @ g for B given by columns
    return (b[0][0] * g[0] + b[1][0] * g[1] + b[2][0] * g[2],
            b[0][1] * g[0] + b[1][1] * g[1] + b[2][1] * g[2],
            b[0][2] * g[0] + b[1][2] * g[1] + b[2][2] * g[2])


@kernel
def slider_wrench(a, b, c, d):
    """First row of J^-1 as y = (y_p, y_o): the solution of J^T y = e_1. *kernel*

    For any residual column (v_p, v_o) = dr/dx, the slider moves by
    dL/dx = -(y_p . v_p + y_o . v_o) (SPEC §5, implicit function theorem).
    """
    return wrench_factored(factor_joint_jacobian(a, b, c, d), b)


@kernel
def ideal_start(K, rp):
    """Closed-form start of SPEC §2 with the perturbed joint centres. *kernel*

    Returns (L, t1, t2, t4, t5, t6, disc): the slider reading and passive angles
    on the working branch (sin t2 < 0, sin t5 > 0) of the ideal chain, shifted by the
    leg's start offsets (:data:`K_START_OFFSET`), and the reach discriminant ``disc``
    (< 0: the S joint is out of the lever's reach).
    """
    q, cs, disc = ideal_start_cs(K, rp)
    return q[0], q[1], q[2], q[3], q[4], q[5], disc


@kernel
def add_angle(c, s, cd, sd):
    """cos and sin of t + d from (c, s) of t and (cd, sd) of d. *kernel*"""
    return c * cd - s * sd, s * cd + c * sd


@kernel
def _polar(x, y):
    # cos and sin of atan2(y, x) as x / r, y / r (cos 0, sin 0 where x = y = 0)
    r = np.sqrt(x * x + y * y)
    z = 1.0 * (r == 0.0)
    return (x + z) / (r + z), y / (r + z), r


@kernel
def ideal_start_cs(K, rp):
    """:func:`ideal_start` with the cos and sin of its angles. *kernel*

    Returns ``((L, t1, t2, t4, t5, t6), (c1, s1, c2, s2, c4, s4, c5, s5, c6, s6), disc)``.
    The cosines and sines are those of the atan2 arguments (equal to the cos and sin
    of the angles to a few ulp), so a Newton loop starts without ten trig calls a leg.
    """
    s = _axpy(1.0, _matvec(rp, _vec3(K, _SL)), _vec3(K, _OP))
    dx = s[0] - K[_B0]
    dy = s[1] - K[_B0 + 1]
    lever = K[_D3]
    disc = lever * lever - dx * dx - dy * dy
    bz = s[2] + K[_SIGN] * np.sqrt(np.abs(disc))
    L = bz - K[_B0 + 2]
    # Lever direction in frame-0 coordinates: (-s2 c1, -s2 s1, -c2), SPEC §3 twists.
    u = ((s[0] - K[_B0]) / lever, (s[1] - K[_B0 + 1]) / lever, (s[2] - bz) / lever)
    r0 = _mat9(K, _R0)
    v = (r0[0] * u[0] + r0[3] * u[1] + r0[6] * u[2],
         r0[1] * u[0] + r0[4] * u[1] + r0[7] * u[2],
         r0[2] * u[0] + r0[5] * u[1] + r0[8] * u[2])
    c1, s1, rho = _polar(v[0], v[1])
    c2, s2, _ = _polar(-v[2], -rho)
    t1 = atan2(v[1], v[0])
    t2 = atan2(-rho, -v[2])
    r2 = _rz_right(_rx_right(_rz_right(r0, c1, s1), K[_CA], K[_SA]), c2, s2)
    r3 = _rx_right(_rx_right(r2, K[_CA + 1], K[_SA + 1]), K[_CA + 2], K[_SA + 2])
    # Frame 6 = platform frame @ RE^T; V = R3^T R6 Rx(-alpha_6) = Rz(t4)Rx(90)Rz(t5)Rx(90)Rz(t6)
    re = _mat9(K, _RE)
    re_t = (re[0], re[3], re[6], re[1], re[4], re[7], re[2], re[5], re[8])
    r6 = _matmul(rp, re_t)
    r3_t = (r3[0], r3[3], r3[6], r3[1], r3[4], r3[7], r3[2], r3[5], r3[8])
    v6 = _rx_right(_matmul(r3_t, r6), K[_CA + 5], -K[_SA + 5])
    c4, s4, rho4 = _polar(v6[2], v6[5])
    c5, s5, _ = _polar(-v6[8], rho4)
    c6, s6, _ = _polar(v6[6], -v6[7])
    t4 = atan2(v6[5], v6[2])
    t5 = atan2(rho4, -v6[8])
    t6 = atan2(-v6[7], v6[6])
    # shifted by the start offsets, cos and sin by angle addition (exact for zero offsets)
    o = _DQ
    c = _DCS
    c1, s1 = add_angle(c1, s1, K[c], K[c + 1])
    c2, s2 = add_angle(c2, s2, K[c + 2], K[c + 3])
    c4, s4 = add_angle(c4, s4, K[c + 4], K[c + 5])
    c5, s5 = add_angle(c5, s5, K[c + 6], K[c + 7])
    c6, s6 = add_angle(c6, s6, K[c + 8], K[c + 9])
    return ((L + K[o], t1 + K[o + 1], t2 + K[o + 2], t4 + K[o + 3], t5 + K[o + 4],
             t6 + K[o + 5]), (c1, s1, c2, s2, c4, s4, c5, s5, c6, s6), disc)
