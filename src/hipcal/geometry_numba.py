"""Compiled twin of the leg-geometry pass of :mod:`hipcal.geometry` (numba).

The U- and S-joint centres and the slider wrench of every (pose, leg), from the
same :mod:`hipcal.chain` kernels as the numpy pass, in one loop without
temporaries. Imported only when a large batch asks for it
(``leg_geometry(..., backend="numba")``), so that small commands never load numba.
numba keys its cache on this file only: after editing chain.py alone, touch this
file (as kinematics.py).
"""

from __future__ import annotations

import numba

from hipcal.chain import joint_blocks, leg_frames, slider_wrench

__all__ = ["leg_points"]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def leg_points(K3, q, u, s, yp, yo):  # pragma: no cover - compiled
    """Fill u, s, yp, yo (N, 3, 3) for joint values q (N, 3, 6) and constants K3 (3, ·).

    NaN joint values (a failed leg) give NaN rows.
    """
    for n in range(q.shape[0]):
        for i in range(3):
            k = K3[i]
            origins, rots, p_end, _ = leg_frames(k, q[n, i, 0], q[n, i, 1], q[n, i, 2],
                                                 q[n, i, 3], q[n, i, 4], q[n, i, 5])
            a, b, c, d = joint_blocks(origins, rots, p_end)
            wp, wo = slider_wrench(a, b, c, d)
            o0 = origins[0]
            o6 = origins[6]
            for m in range(3):
                u[n, i, m] = o0[m]
                s[n, i, m] = o6[m]
                yp[n, i, m] = wp[m]
                yo[n, i, m] = wo[m]
