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
    from selection.kernels import finite_within

    o = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    return finite_within(np.ascontiguousarray(points, np.float64), o, float(max_reach_m))


#: the percentile of the points that anchors the grid (robust to a few outliers below)
ANCHOR_PERCENTILE = 0.5


#: the anchor's percentile is taken over every n-th point, at most this many (a robust
#: statistic needs no more: at 10,000, 50 points lie below it; 50,000 cost 0.8 ms a cloud)
ANCHOR_SAMPLES = 10_000


def voxel_anchor(points: NDArray[np.float64], voxel_m: float) -> NDArray[np.float64]:
    """The grid's corner for a cloud: half a voxel below its low (0.5th) percentile on
    each axis (see :func:`voxel_cells`), over every n-th point (at most ``ANCHOR_SAMPLES``)."""
    from selection.kernels import percentile_every

    pts = np.ascontiguousarray(points, np.float64)
    if len(pts) == 0:
        raise ValueError("a voxel grid's anchor needs at least one point")
    step = max(1, -(-len(pts) // ANCHOR_SAMPLES))
    # numpy's percentile (linear interpolation), by a compiled quickselect per axis
    return percentile_every(pts, step, ANCHOR_PERCENTILE) - voxel_m / 2


def voxel_cells(
    points: NDArray[np.float64], voxel_m: float, lo: NDArray[np.float64] | None = None
) -> NDArray[np.int64]:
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


def voxel_nearest_to_centroid(
    points: NDArray[np.float64],
    voxel_m: float,
    lo: NDArray[np.float64] | None = None,
    mask: NDArray[np.bool_] | None = None,
) -> NDArray[np.int64]:
    """For each occupied voxel (grid corner ``lo``, see :func:`voxel_cells`), the index of
    the real point nearest the voxel's centroid (ties: the lowest index), in ascending
    order; with ``mask``, of the masked points only (indices still into ``points``). Three
    O(N) compiled passes (:func:`selection.kernels.voxel_winners_masked`)."""
    from selection.kernels import voxel_winners_masked

    if voxel_m <= 0:
        raise ValueError(f"voxel size must be > 0, got {voxel_m}")
    if len(points) == 0:
        return np.zeros(0, np.int64)
    pts = np.ascontiguousarray(points, np.float64)
    m = np.ones(len(pts), bool) if mask is None else np.ascontiguousarray(mask, np.bool_)
    if m.shape != (len(pts),):
        raise ValueError(f"mask must have one entry per point, got {m.shape} for {len(pts)}")
    lo = voxel_anchor(pts, voxel_m) if lo is None else np.asarray(lo, np.float64)
    return voxel_winners_masked(pts, m, lo, float(voxel_m))


def outside_buffer(
    candidates: NDArray[np.float64], obstacles: NDArray[np.float64], buffer_m: float
) -> NDArray[np.int64]:
    """Indices of the candidates at least ``buffer_m`` from every obstacle point
    (the paper removes those closer than v_t)."""
    if len(candidates) == 0:
        return np.zeros(0, np.int64)
    if len(obstacles) == 0:
        return np.arange(len(candidates), dtype=np.int64)
    from selection.kernels import CellGrid, any_within

    # cells of a third of the buffer: the search covers a cube of 7^3 cells, tight around
    # the buffer's sphere; every cell that can hold a closer point is searched (exact)
    near = any_within(CellGrid(obstacles, buffer_m / 3), candidates, buffer_m)
    return np.flatnonzero(~near).astype(np.int64)
