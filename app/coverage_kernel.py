"""The compiled loop of the coverage model's dose (numba): :func:`app.coverage.disc_dose`'s
midpoint rule over the lamp's disc, summed over the poses near each point.

The poses are found through the planner's cell grid of them (:mod:`planning.dose_kernel`:
cubic cells of the cut-off, each point visits the 27 around it); the physics is
:mod:`app.coverage`'s own (its nodes, its cut-offs), not the planner's closed form. Points
run in parallel, each writing only its own sum. Compiled on first use and cached on disk
(:mod:`uvd.jitcache`, which lists this file).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from planning.dose_kernel import cell_of, column, pose_grid
from uvd.jit import njit


@njit(cache=True, nogil=True)
def _pair(
    dx: float,
    dy: float,
    dz: float,
    nx: float,
    ny: float,
    nz: float,
    k: int,
    ex: NDArray[np.float64],
    ey: NDArray[np.float64],
    ez: NDArray[np.float64],
    near_nodes: NDArray[np.float64],
    far_nodes: NDArray[np.float64],
    cut2: float,
    near2: float,
) -> float:
    """One point (``d``: from pose ``k``'s disc centre; ``n`` its unit normal) and one pose:
    0 past the cut-off (``cut2``: its square), else the sum over the disc's nodes (the near
    set within ``near2``'s distance, the far one beyond) of cos(emission) cos(incidence) /
    d^2 dA."""
    d2c = dx * dx + dy * dy + dz * dz
    if d2c > cut2:
        return 0.0
    nodes = near_nodes if d2c <= near2 else far_nodes
    acc = 0.0
    for m in range(len(nodes)):
        u, v, wgt = nodes[m, 0], nodes[m, 1], nodes[m, 2]
        wx = dx - u * ex[k, 0] - v * ey[k, 0]  # node -> point
        wy = dy - u * ex[k, 1] - v * ey[k, 1]
        wz = dz - u * ex[k, 2] - v * ey[k, 2]
        cs = wx * ez[k, 0] + wy * ez[k, 1] + wz * ez[k, 2]
        cr = -(wx * nx + wy * ny + wz * nz)
        if cs <= 0.0 or cr <= 0.0:
            continue
        d2 = wx * wx + wy * wy + wz * wz
        acc += cs * cr / (d2 * d2) * wgt
    return acc


@njit(cache=True, nogil=True, parallel=True)
def disc_dose_sums(
    p: NDArray[np.float64],
    n: NDArray[np.float64],
    c: NDArray[np.float64],
    ex: NDArray[np.float64],
    ey: NDArray[np.float64],
    ez: NDArray[np.float64],
    near_nodes: NDArray[np.float64],
    far_nodes: NDArray[np.float64],
    cutoff: float,
    near_m: float,
) -> NDArray[np.float64]:
    """Per point: the sum over poses within ``cutoff`` of the disc centre (the near node set
    within ``near_m``, the far one beyond) of sum over nodes of cos(emission) cos(incidence) /
    d^2 dA, as ``app.coverage._pairs``."""
    lo, dims, start, order = pose_grid(c, cutoff)
    cut2, near2 = cutoff * cutoff, near_m * near_m
    out = np.zeros(len(p))
    for i in nb.prange(len(p)):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        ia, ib, ic = cell_of(px, py, pz, lo, cutoff)
        acc = 0.0
        for col in range(9):
            j0, j1 = column(ia, ib, ic, col, dims, start)
            for j in range(j0, j1):
                k = order[j]
                acc += _pair(
                    px - c[k, 0], py - c[k, 1], pz - c[k, 2], n[i, 0], n[i, 1], n[i, 2],
                    k, ex, ey, ez, near_nodes, far_nodes, cut2, near2,
                )  # fmt: skip
        out[i] = acc
    return out


@njit(cache=True, nogil=True, parallel=True)
def disc_dose_matrix(
    p: NDArray[np.float64],
    n: NDArray[np.float64],
    c: NDArray[np.float64],
    ex: NDArray[np.float64],
    ey: NDArray[np.float64],
    ez: NDArray[np.float64],
    near_nodes: NDArray[np.float64],
    far_nodes: NDArray[np.float64],
    cutoff: float,
    near_m: float,
) -> NDArray[np.float32]:
    """(points, poses): each pair's term of :func:`disc_dose_sums` apart (every pose visited:
    the coverage bound's poses are a few thousand), for :mod:`app.coverage_bound`'s linear
    programme."""
    out = np.zeros((len(p), len(c)), np.float32)
    cut2, near2 = cutoff * cutoff, near_m * near_m
    for i in nb.prange(len(p)):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        for k in range(len(c)):
            out[i, k] = _pair(
                px - c[k, 0], py - c[k, 1], pz - c[k, 2], n[i, 0], n[i, 1], n[i, 2],
                k, ex, ey, ez, near_nodes, far_nodes, cut2, near2,
            )  # fmt: skip
    return out
