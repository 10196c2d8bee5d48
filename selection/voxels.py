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


def voxel_nearest_to_centroid(points: NDArray[np.float64], voxel_m: float) -> NDArray[np.int64]:
    """For each occupied voxel of a grid anchored at the cloud's minimum corner, the index of
    the real point nearest the voxel's centroid (ties: the lowest index). Sorted by voxel."""
    if voxel_m <= 0:
        raise ValueError(f"voxel size must be > 0, got {voxel_m}")
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    cell = np.floor((points - points.min(axis=0)) / voxel_m).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    uniq, inv = np.unique(key, return_inverse=True)
    m = len(uniq)
    counts = np.bincount(inv, minlength=m).astype(np.float64)
    centroid = np.stack([np.bincount(inv, points[:, c], minlength=m) for c in range(3)], axis=1) / counts[:, None]
    d2 = ((points - centroid[inv]) ** 2).sum(axis=1)
    # per voxel argmin: order by (voxel, distance, index) and take each voxel's first
    order = np.lexsort((np.arange(n), d2, inv))
    first = np.ones(n, bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    return order[first].astype(np.int64)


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
