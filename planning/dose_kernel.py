"""The compiled loop of the dose map (numba): the closed-form disc irradiance of
:meth:`planning.dose.LampModel.irradiance_fast`, summed over the poses near each point.

The poses are counting-sorted into cubic cells of the cut-off distance (the shared cell
grid of :mod:`uvd.cellgrid`), so each point visits the 27 cells around it; points run in
parallel (each writes only its own sum). Compiled on first use and cached on disk (see
:mod:`uvd.jitcache`).
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uvd.cellgrid import bounds, grid_build
from uvd.jit import njit  # (first: numba's cache folder and threading layer)


@njit(cache=True, inline="always")
def _disc(
    rx: float,
    ry: float,
    rz: float,
    ex: float,
    ey: float,
    ez: float,
    nx: float,
    ny: float,
    nz: float,
    r2: float,
    cut2: float,
) -> float:
    """The disc's irradiance factor (times pi L: mW/cm^2) at offset r from its centre, the
    disc emitting along e, the surface normal n; 0 beyond the cut-off or behind the disc
    (negative where the surface faces away: the callers keep only e > 0)."""
    d2 = rx * rx + ry * ry + rz * rz
    if d2 > cut2:
        return 0.0
    h = rx * ex + ry * ey + rz * ez
    if h <= 1e-6:
        return 0.0
    rho2 = max(d2 - h * h, 0.0)
    rho = np.sqrt(rho2)
    aa = h * h + rho2
    root = np.sqrt(max((aa + r2) ** 2 - 4.0 * r2 * rho2, 1e-30))
    f_par = 0.5 * (1.0 - (aa - r2) / root)
    n_ax = -(nx * ex + ny * ey + nz * ez)
    e: float = f_par * n_ax
    if rho > 1e-6:
        f_perp = h / (2.0 * max(rho, 1e-9)) * ((aa + r2) / root - 1.0)
        n_dot_rel = nx * rx + ny * ry + nz * rz
        n_in = -(n_dot_rel + n_ax * h) / max(rho, 1e-9)
        e += f_perp * n_in
    return e


@njit(cache=True, nogil=True)
def pose_grid(
    c: NDArray[np.float64], cutoff: float
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The poses' cell grid of both kernels: cubic cells of the cut-off over the poses'
    bounding box (corner, dims, cell starts, pose order). Each kernel then walks the 27 cells
    around a point, column by column (:func:`column`)."""
    lo, hi = bounds(c)
    dims = np.empty(3, np.int64)
    for a in range(3):
        dims[a] = int((hi[a] - lo[a]) / cutoff) + 1
    start, order = grid_build(c, lo, cutoff, dims)
    return lo, dims, start, order


@njit(cache=True, inline="always")
def cell_of(
    px: float, py: float, pz: float, lo: NDArray[np.float64], cutoff: float
) -> tuple[int, int, int]:
    """The pose grid's cell of a point (may lie outside the grid)."""
    return (
        int(np.floor((px - lo[0]) / cutoff)),
        int(np.floor((py - lo[1]) / cutoff)),
        int(np.floor((pz - lo[2]) / cutoff)),
    )


@njit(cache=True, inline="always")
def column(
    ia: int, ib: int, ic: int, col: int, dims: NDArray[np.int64], start: NDArray[np.int64]
) -> tuple[int, int]:
    """Column ``col`` (0..8, a outer, b inner) of the 27 cells around cell (ia, ib, ic): the
    slice of the pose order holding its up to three cells along z (empty outside the grid).
    The walk both kernels share: for col in range(9), then the slice."""
    a, b = ia + col // 3 - 1, ib + col % 3 - 1
    c0, c1 = max(ic - 1, 0), min(ic + 2, dims[2])
    if a < 0 or a >= dims[0] or b < 0 or b >= dims[1] or c1 <= c0:
        return 0, 0
    base = (a * dims[1] + b) * dims[2]
    return start[base + c0], start[base + c1]


@njit(cache=True, inline="always")
def _pose_irradiance(
    k: int,
    c: NDArray[np.float64],
    ez: NDArray[np.float64],
    px: float,
    py: float,
    pz: float,
    nx: float,
    ny: float,
    nz: float,
    r2: float,
    cut2: float,
) -> tuple[int, float]:
    """(k, the irradiance factor of pose k's disc at the point), 0 where it does not reach."""
    return k, _disc(
        px - c[k, 0], py - c[k, 1], pz - c[k, 2], ez[k, 0], ez[k, 1], ez[k, 2], nx, ny, nz, r2, cut2
    )


@njit(cache=True, nogil=True, parallel=True)
def dose_from_poses(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    c: NDArray[np.float64],
    ez: NDArray[np.float64],
    dt: NDArray[np.float64],
    radius: float,
    pi_l: float,
    cutoff: float,
) -> NDArray[np.float64]:
    """mJ/cm^2 at each point: sum over poses k of dt[k] * E_k(point), E_k the irradiance of
    the disc centred at c[k] emitting along ez[k], where the point is in front of the disc
    (h > 1e-6) and within ``cutoff`` of its centre."""
    lo, dims, start, order = pose_grid(c, cutoff)  # the poses counting-sorted by cell

    r2 = radius * radius
    cut2 = cutoff * cutoff
    out = np.zeros(len(points))
    for i in nb.prange(len(points)):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        ia, ib, ic = cell_of(px, py, pz, lo, cutoff)
        acc = 0.0
        for col in range(9):
            j0, j1 = column(ia, ib, ic, col, dims, start)
            for j in range(j0, j1):
                k, e = _pose_irradiance(order[j], c, ez, px, py, pz, nx, ny, nz, r2, cut2)
                if e > 0.0:
                    acc += dt[k] * pi_l * e
        out[i] = acc
    return out


@njit(cache=True, nogil=True, parallel=True)
def dose_matrix(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    c: NDArray[np.float64],
    ez: NDArray[np.float64],
    dt: NDArray[np.float64],
    group: NDArray[np.int64],
    group_b: NDArray[np.int64],
    frac_b: NDArray[np.float64],
    radius: float,
    pi_l: float,
    cutoff: float,
    width: int,
) -> tuple[NDArray[np.int64], NDArray[np.float64], int]:
    """The dose map split by group: each pose k shares its dose between two groups,
    ``1 - frac_b[k]`` of it to ``group[k]`` and ``frac_b[k]`` to ``group_b[k]``; for each
    point, up to ``width`` (group, mJ/cm^2) pairs, summed over the poses within ``cutoff``
    (the same irradiance as :func:`dose_from_poses`). Columns unused are -1. A point with
    more groups than ``width`` keeps the first ones and the rest is counted in the returned
    overflow (its dose is then under-estimated, never over)."""
    lo, dims, start, order = pose_grid(c, cutoff)  # the poses counting-sorted by cell
    r2 = radius * radius
    cut2 = cutoff * cutoff
    n = len(points)
    cols = np.full((n, width), -1, np.int64)
    vals = np.zeros((n, width))
    lost = np.zeros(n, np.int64)
    for i in nb.prange(n):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        ia, ib, ic = cell_of(px, py, pz, lo, cutoff)
        used = 0
        last = 0  # the slot of the last group seen: poses of a cell come in time order
        for col in range(9):
            j0, j1 = column(ia, ib, ic, col, dims, start)
            for j in range(j0, j1):
                k, e = _pose_irradiance(order[j], c, ez, px, py, pz, nx, ny, nz, r2, cut2)
                if e <= 0.0:
                    continue
                for side in range(2):
                    if side == 0:
                        g, share = group[k], 1.0 - frac_b[k]
                    else:
                        g, share = group_b[k], frac_b[k]
                    if share <= 0.0:
                        continue
                    if used > 0 and cols[i, last] == g:
                        slot = last
                    else:
                        slot = -1
                        for u in range(used):
                            if cols[i, u] == g:
                                slot = u
                                break
                        if slot < 0:
                            if used == width:
                                lost[i] += 1
                                continue
                            slot = used
                            cols[i, slot] = g
                            used += 1
                    vals[i, slot] += share * dt[k] * pi_l * e
                    last = slot
    return cols, vals, int(lost.sum())
