"""Reach filter, voxel-grid down-sampling to real points, and the non-target buffer.

All pure functions over (N, 3) float arrays in metres; each returns indices into its input,
so a result is always a subset of the observed points (the paper's point about precision).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def within_reach(
    points: NDArray[np.float64], max_reach_m: float, origin: NDArray[np.float64] | None = None
) -> NDArray[np.int64]:
    """Indices of the finite points at most ``max_reach_m`` from ``origin`` (default 0)."""
    o = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    finite = np.isfinite(points).all(axis=1)
    d2 = np.where(finite, ((points - o) ** 2).sum(axis=1), np.inf)
    return np.flatnonzero(d2 <= max_reach_m * max_reach_m).astype(np.int64)


#: the percentile of the points that anchors the grid (robust to a few outliers below)
ANCHOR_PERCENTILE = 0.5


def voxel_anchor(points: NDArray[np.float64], voxel_m: float) -> NDArray[np.float64]:
    """The grid's corner for a cloud: half a voxel below its low (0.5th) percentile on
    each axis (see :func:`voxel_cells`)."""
    return np.percentile(points, ANCHOR_PERCENTILE, axis=0) - voxel_m / 2


def voxel_cells(points: NDArray[np.float64], voxel_m: float, lo: NDArray[np.float64] | None = None) -> NDArray[np.int64]:
    """Integer voxel coordinates (N, 3): voxel (i, j, k) holds [lo + i v, lo + (i + 1) v) x ...

    The corner ``lo`` comes from the cloud (default :func:`voxel_anchor`): half a voxel below
    its low percentile, so a surface facing an axis sits mid-layer, 35 mm from either
    boundary at v_t = 70 mm. A grid fixed to the frame would split a surface lying on one
    of its planes (a table top at the arm base's height, z = 0) into two layers of voxels,
    with pairs of cleaning points millimetres apart. A percentile rather than the minimum
    (Open3D's choice): one stray point must not shift the whole grid. The pipeline takes
    the anchor before outlier removal, so the fast and the exact paths share one grid.
    """
    lo = voxel_anchor(points, voxel_m) if lo is None else np.asarray(lo, np.float64)
    return np.floor((points - lo) / voxel_m).astype(np.int64)


def voxel_nearest_to_centroid(points: NDArray[np.float64], voxel_m: float,
                              lo: NDArray[np.float64] | None = None) -> NDArray[np.int64]:
    """For each occupied voxel (grid corner ``lo``, see :func:`voxel_cells`), the index of
    the real point nearest the voxel's centroid (ties: the lowest index), ordered by voxel."""
    if voxel_m <= 0:
        raise ValueError(f"voxel size must be > 0, got {voxel_m}")
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    cell = voxel_cells(points, voxel_m, lo)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    if int(np.prod(dims)) <= 4 * n + 1024:
        # a small dense grid: label voxels by bincount, no sort
        occupied = np.bincount(key, minlength=int(np.prod(dims))) > 0
        label = np.cumsum(occupied) - 1
        inv = label[key]
        m = int(occupied.sum())
    else:
        _, inv = np.unique(key, return_inverse=True)
        m = int(inv.max()) + 1
    counts = np.bincount(inv, minlength=m).astype(np.float64)
    centroid = np.stack([np.bincount(inv, points[:, c], minlength=m) for c in range(3)], axis=1)
    centroid /= counts[:, None]
    d2 = ((points - centroid[inv]) ** 2).sum(axis=1)
    best = np.full(m, np.inf)
    np.minimum.at(best, inv, d2)
    winner = np.full(m, n, np.int64)
    hit = np.flatnonzero(d2 == best[inv])
    np.minimum.at(winner, inv[hit], hit)
    return winner


def outside_buffer(
    candidates: NDArray[np.float64], obstacles: NDArray[np.float64], buffer_m: float
) -> NDArray[np.int64]:
    """Indices of the candidates at least ``buffer_m`` from every obstacle point
    (the paper removes those closer than v_t)."""
    if len(candidates) == 0:
        return np.zeros(0, np.int64)
    if len(obstacles) == 0:
        return np.arange(len(candidates), dtype=np.int64)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(obstacles).query(candidates, k=1, distance_upper_bound=buffer_m)
    return np.flatnonzero(~(d < buffer_m)).astype(np.int64)
