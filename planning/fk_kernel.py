"""The compiled forward kinematics of many configurations (numba): the DH chain of
:func:`planning.robot.dh_forward_batch`, one configuration per parallel iteration, with no
(N, 4, 4) temporaries per joint. The planner calls it on every 500 Hz sample of a plan
(about 80,000 on the benchmark table) several times; tested equal to the numpy chain."""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uvd.jit import njit  # (first: numba's cache folder and threading layer)


@njit(cache=True, nogil=True, parallel=True)
def dh_chain(
    q: NDArray[np.float64],
    a: NDArray[np.float64],
    d: NDArray[np.float64],
    alpha: NDArray[np.float64],
    tail: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N, 6) -> (N, 4, 4): base -> flange by the DH parameters, times ``tail`` (4x4)."""
    n = q.shape[0]
    out = np.empty((n, 4, 4))
    ca, sa = np.cos(alpha), np.sin(alpha)
    for k in nb.prange(n):
        # T = [R p; 0 1] as scalars (no arrays inside the parallel loop), times each joint's
        # [Rm pm]: R <- R Rm, p <- R pm + p
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        px, py, pz = 0.0, 0.0, 0.0
        for i in range(6):
            ct, st = np.cos(q[k, i]), np.sin(q[k, i])
            m00, m01, m02 = ct, -st * ca[i], st * sa[i]
            m10, m11, m12 = st, ct * ca[i], -ct * sa[i]
            m20, m21, m22 = 0.0, sa[i], ca[i]
            tx, ty, tz = a[i] * ct, a[i] * st, d[i]
            px, py, pz = (
                r00 * tx + r01 * ty + r02 * tz + px,
                r10 * tx + r11 * ty + r12 * tz + py,
                r20 * tx + r21 * ty + r22 * tz + pz,
            )
            r00, r01, r02 = (
                r00 * m00 + r01 * m10 + r02 * m20,
                r00 * m01 + r01 * m11 + r02 * m21,
                r00 * m02 + r01 * m12 + r02 * m22,
            )
            r10, r11, r12 = (
                r10 * m00 + r11 * m10 + r12 * m20,
                r10 * m01 + r11 * m11 + r12 * m21,
                r10 * m02 + r11 * m12 + r12 * m22,
            )
            r20, r21, r22 = (
                r20 * m00 + r21 * m10 + r22 * m20,
                r20 * m01 + r21 * m11 + r22 * m21,
                r20 * m02 + r21 * m12 + r22 * m22,
            )
        for v in range(4):  # times the tail
            tx, ty, tz, tw = tail[0, v], tail[1, v], tail[2, v], tail[3, v]
            out[k, 0, v] = r00 * tx + r01 * ty + r02 * tz + px * tw
            out[k, 1, v] = r10 * tx + r11 * ty + r12 * tz + py * tw
            out[k, 2, v] = r20 * tx + r21 * ty + r22 * tz + pz * tw
            out[k, 3, v] = tail[3, v]
    return out
