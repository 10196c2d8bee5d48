"""A counting-sorted 3-D cell grid (numba): the shared kernel of selection and planning.

Points are sorted into cubic cells over a box, cell by cell in one counting sort: a cell's
points are one contiguous slice ``start[c]:start[c + 1]`` of the order (or of the points
copied in that order), and the cells of a column along z are contiguous too, so a search
reads a few slices. :mod:`selection.kernels` searches the grid of a cloud (k nearest
neighbours, the buffer rule); :mod:`planning.dose_kernel` sorts the lamp poses with it.
Cells are numbered ``(a * dims[1] + b) * dims[2] + c``; points outside the box are clamped
into its border cells.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvd.jit import njit

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def bounds(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-axis (min, max) of an (N, 3) array in one pass (numpy's axis-0 reductions over
    (N, 3) rows are several times slower)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(len(points)):
        for a in range(3):
            v = points[i, a]
            if v < lo[a]:
                lo[a] = v
            if v > hi[a]:
                hi[a] = v
    return lo, hi


@njit(**_JIT)
def grid_keys(
    points: NDArray[np.float64], lo: NDArray[np.float64], cell_m: float, dims: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each point's cell (clamped into the grid) and the cells' starts (n_cells + 1,) of a
    counting sort."""
    n_cells = dims[0] * dims[1] * dims[2]
    start = np.zeros(n_cells + 1, np.int64)
    key = np.empty(len(points), np.int64)
    for i in range(len(points)):
        a = min(max(int((points[i, 0] - lo[0]) / cell_m), 0), dims[0] - 1)
        b = min(max(int((points[i, 1] - lo[1]) / cell_m), 0), dims[1] - 1)
        c = min(max(int((points[i, 2] - lo[2]) / cell_m), 0), dims[2] - 1)
        key[i] = (a * dims[1] + b) * dims[2] + c
        start[key[i] + 1] += 1
    for j in range(n_cells):
        start[j + 1] += start[j]
    return key, start


@njit(**_JIT)
def grid_build(
    points: NDArray[np.float64], lo: NDArray[np.float64], cell_m: float, dims: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Counting sort of the points into cells: (start (n_cells + 1,), the point indices cell
    by cell)."""
    key, start = grid_keys(points, lo, cell_m, dims)
    fill = start[:-1].copy()
    order = np.empty(len(points), np.int64)
    for i in range(len(points)):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return start, order


@njit(**_JIT)
def grid_build_sorted(
    points: NDArray[np.float64], lo: NDArray[np.float64], cell_m: float, dims: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """As :func:`grid_build`, with the points themselves copied cell by cell."""
    key, start = grid_keys(points, lo, cell_m, dims)
    fill = start[:-1].copy()
    out = np.empty((len(points), 3))
    for i in range(len(points)):
        j = fill[key[i]]
        out[j, 0] = points[i, 0]
        out[j, 1] = points[i, 1]
        out[j, 2] = points[i, 2]
        fill[key[i]] = j + 1
    return start, out


class CellGrid:
    """Points counting-sorted into cubic cells of ``cell_m`` over their bounding box.

    Attributes: ``cell_m`` (the cell size used: at least the asked one, larger where the
    box would need more than ``max_cells`` cells), ``lo`` (3,) the box's corner, ``dims``
    (3,) cells per axis, ``start`` (n_cells + 1,) and ``sorted`` (N, 3) the points cell by
    cell."""

    def __init__(self, points: NDArray[np.float64], cell_m: float, max_cells: int = 2_000_000):
        pts = np.ascontiguousarray(points, np.float64)
        lo, hi = bounds(pts)
        ext = np.maximum(hi - lo, 1e-9)
        cell_m = max(cell_m, float(np.cbrt(np.prod(ext) / max_cells)))  # bounded memory
        self.cell_m = cell_m
        self.lo = lo
        self.dims = np.floor(ext / cell_m).astype(np.int64) + 1
        # cell by cell: a search streams through memory
        self.start, self.sorted = grid_build_sorted(pts, lo, cell_m, self.dims)
