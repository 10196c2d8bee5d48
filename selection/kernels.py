"""Compiled loops of cleaning-point selection (numba): one pass over the points where numpy
would sort or scatter with ``ufunc.at``.

Each kernel is exact (no approximation here; the only approximate step of the fast path is
the SOR estimate in :mod:`selection.outliers`, which these kernels make cheap to refine).
They are compiled on first use and cached on disk next to this file (``cache=True``): the
first run of a fresh install takes a few seconds more.

* :func:`voxel_winners`: for each occupied voxel, the real point nearest its centroid
  (lowest index on ties), two O(N) passes with a hash of the occupied voxels.
* :func:`window_sums` / :func:`window_estimate`: integral images of (x, y, z, |p|^2, count)
  over the pixel grid and the (2R+1)^2 window sums at each point, or straight the SOR
  estimate from them, O(H W + N).
* :class:`CellGrid` / :func:`knn_mean`: a counting-sorted 3-D cell grid and the exact mean
  distance to the k nearest neighbours of chosen points, by rings of cells grown until the
  k-th distance is provably inside the searched cube.
* :func:`min_dist_below`: for each candidate, whether any obstacle point is closer than a
  distance (the buffer rule), with the same grid.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

# OpenMP first: thread-safe (selection may run in a worker thread) and no warning about an
# old TBB another package ships
nb.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]
_JIT = {"cache": True, "nogil": True}


@nb.njit(**_JIT)
def finite_within(points: NDArray[np.float64], origin: NDArray[np.float64], reach_m: float) -> NDArray[np.int64]:
    """Indices of the finite points at most ``reach_m`` from ``origin``, ascending."""
    out = np.empty(len(points), np.int64)
    m = 0
    r2 = reach_m * reach_m
    for i in range(len(points)):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        dx, dy, dz = x - origin[0], y - origin[1], z - origin[2]
        if dx * dx + dy * dy + dz * dz <= r2:
            out[m] = i
            m += 1
    return out[:m]


@nb.njit(**_JIT)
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


@nb.njit(**_JIT)
def _labels(key: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """Dense labels 0..m-1 of the distinct keys, in the order of first appearance (an
    open-addressing hash table of twice the points: O(N) whatever the grid's extent)."""
    size = 1
    while size < 2 * len(key):
        size *= 2
    slot_key = np.full(size, -1, np.int64)
    slot_label = np.empty(size, np.int64)
    inv = np.empty(len(key), np.int64)
    m = 0
    for i in range(len(key)):
        k = key[i]
        h = (k * 0x9E3779B97F4A7C15) & (size - 1)
        while slot_key[h] != -1 and slot_key[h] != k:
            h = (h + 1) & (size - 1)
        if slot_key[h] == -1:
            slot_key[h] = k
            slot_label[h] = m
            m += 1
        inv[i] = slot_label[h]
    return inv, m


@nb.njit(**_JIT)
def voxel_winners(points: NDArray[np.float64], lo: NDArray[np.float64], voxel_m: float) -> NDArray[np.int64]:
    """Indices of the point nearest each occupied voxel's centroid (ties: the lowest index),
    in ascending order; voxel (i, j, k) holds [lo + i v, lo + (i + 1) v) x ..."""
    n = len(points)
    cell = np.empty((n, 3), np.int64)
    cmin = np.full(3, np.iinfo(np.int64).max)
    cmax = np.full(3, np.iinfo(np.int64).min)
    for i in range(n):
        for a in range(3):
            c = int(np.floor((points[i, a] - lo[a]) / voxel_m))
            cell[i, a] = c
            cmin[a] = min(cmin[a], c)
            cmax[a] = max(cmax[a], c)
    d1, d2 = cmax[1] - cmin[1] + 1, cmax[2] - cmin[2] + 1
    key = np.empty(n, np.int64)
    for i in range(n):
        key[i] = ((cell[i, 0] - cmin[0]) * d1 + (cell[i, 1] - cmin[1])) * d2 + (cell[i, 2] - cmin[2])
    inv, m = _labels(key)
    acc = np.zeros((m, 3))
    cnt = np.zeros(m)
    for i in range(n):
        v = inv[i]
        acc[v, 0] += points[i, 0]
        acc[v, 1] += points[i, 1]
        acc[v, 2] += points[i, 2]
        cnt[v] += 1.0
    for v in range(m):
        acc[v, 0] /= cnt[v]
        acc[v, 1] /= cnt[v]
        acc[v, 2] /= cnt[v]
    best = np.full(m, np.inf)
    win = np.full(m, n, np.int64)
    for i in range(n):
        v = inv[i]
        dx = points[i, 0] - acc[v, 0]
        dy = points[i, 1] - acc[v, 1]
        dz = points[i, 2] - acc[v, 2]
        d = dx * dx + dy * dy + dz * dz
        if d < best[v]:
            best[v] = d
            win[v] = i
    return np.sort(win)


@nb.njit(parallel=True, **_JIT)
def _integral(points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int) -> NDArray[np.float64]:
    """Integral images of (x, y, z, |p|^2, count), channel last: (h + 1, w + 1, 5). Rows are
    summed in parallel, then columns in parallel blocks; every element is written once by
    the row pass (no separate zeroing of the 12 MB a 640x480 frame takes)."""
    lut = np.full(h * w, -1, np.int64)
    for i in range(len(pixel_index)):
        lut[pixel_index[i]] = i
    s = np.empty((h + 1, w + 1, 5))
    s[0, :, :] = 0.0
    for v in nb.prange(h):
        acc0 = acc1 = acc2 = acc3 = acc4 = 0.0
        s[v + 1, 0, :] = 0.0
        for u in range(w):
            j = lut[v * w + u]
            if j >= 0:
                x, y, z = points[j, 0], points[j, 1], points[j, 2]
                acc0 += x
                acc1 += y
                acc2 += z
                acc3 += x * x + y * y + z * z
                acc4 += 1.0
            s[v + 1, u + 1, 0] = acc0
            s[v + 1, u + 1, 1] = acc1
            s[v + 1, u + 1, 2] = acc2
            s[v + 1, u + 1, 3] = acc3
            s[v + 1, u + 1, 4] = acc4
    blocks = 16
    per = (w + 1 + blocks - 1) // blocks
    for bl in nb.prange(blocks):
        u0, u1 = bl * per, min((bl + 1) * per, w + 1)
        for v in range(1, h + 1):
            for u in range(u0, u1):
                for c in range(5):
                    s[v, u, c] += s[v - 1, u, c]
    return s


@nb.njit(**_JIT)
def window_sums(points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int,
                r: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per point, the sums of (x, y, z, |p|^2) (N, 4) and the count (N,) of the points whose
    pixels lie in the (2r+1)^2 window around its pixel (clipped at the image border)."""
    s = _integral(points, pixel_index, h, w)
    sums = np.empty((len(points), 4))
    cnt = np.empty(len(points))
    for i in range(len(points)):
        v, u = pixel_index[i] // w, pixel_index[i] % w
        v0, v1 = max(v - r, 0), min(v + r + 1, h)
        u0, u1 = max(u - r, 0), min(u + r + 1, w)
        for c in range(4):
            sums[i, c] = s[v1, u1, c] - s[v0, u1, c] - s[v1, u0, c] + s[v0, u0, c]
        cnt[i] = s[v1, u1, 4] - s[v0, u1, 4] - s[v1, u0, 4] + s[v0, u0, 4]
    return sums, cnt


@nb.njit(parallel=True, **_JIT)
def window_estimate(points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int, r: int,
                    k: int) -> NDArray[np.float64]:
    """The SOR estimate of every point in one pass over the window sums: the RMS distance
    to the n target points of its (2r+1)^2 window, times sqrt(k / n) (the radius that would
    hold k points at that density; ``selection.outliers``)."""
    s = _integral(points, pixel_index, h, w)
    out = np.empty(len(points))
    for i in nb.prange(len(points)):
        v, u = pixel_index[i] // w, pixel_index[i] % w
        v0, v1 = max(v - r, 0), min(v + r + 1, h)
        u0, u1 = max(u - r, 0), min(u + r + 1, w)
        sx = s[v1, u1, 0] - s[v0, u1, 0] - s[v1, u0, 0] + s[v0, u0, 0]
        sy = s[v1, u1, 1] - s[v0, u1, 1] - s[v1, u0, 1] + s[v0, u0, 1]
        sz = s[v1, u1, 2] - s[v0, u1, 2] - s[v1, u0, 2] + s[v0, u0, 2]
        sq = s[v1, u1, 3] - s[v0, u1, 3] - s[v1, u0, 3] + s[v0, u0, 3]
        n = max(s[v1, u1, 4] - s[v0, u1, 4] - s[v1, u0, 4] + s[v0, u0, 4], 1.0)
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        msd = (sq - 2.0 * (x * sx + y * sy + z * sz) + n * (x * x + y * y + z * z)) / n
        out[i] = np.sqrt(max(msd, 0.0) * (k / n))
    return out


@nb.njit(**_JIT)
def _grid_build(points: NDArray[np.float64], lo: NDArray[np.float64], cell_m: float,
                dims: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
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
    fill = start[:-1].copy()
    order = np.empty(len(points), np.int64)
    for i in range(len(points)):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return start, order


class CellGrid:
    """Points counting-sorted into cubic cells of ``cell_m`` over their bounding box."""

    def __init__(self, points: NDArray[np.float64], cell_m: float, max_cells: int = 2_000_000):
        self.points = np.ascontiguousarray(points, np.float64)
        lo, hi = bounds(self.points)
        ext = np.maximum(hi - lo, 1e-9)
        cell_m = max(cell_m, float(np.cbrt(np.prod(ext) / max_cells)))  # bounded memory
        self.cell_m = cell_m
        self.lo = lo
        self.dims = (np.floor(ext / cell_m).astype(np.int64) + 1)
        self.start, self.order = _grid_build(self.points, lo, cell_m, self.dims)
        self.sorted = np.ascontiguousarray(self.points[self.order])  # cell by cell: the searches stream


@nb.njit(**_JIT)
def _sum_smallest(buf: NDArray[np.float64], n: int, k: int) -> tuple[float, float]:
    """(sum of sqrt of the k smallest of buf[:n], the k-th smallest), by an in-place
    quickselect (buf[:n] is reordered)."""
    lo, hi = 0, n - 1
    kk = k - 1
    while lo < hi:
        mid = (lo + hi) // 2
        # median of three as the pivot
        a, b, c = buf[lo], buf[mid], buf[hi]
        pivot = max(min(a, b), min(max(a, b), c))
        i, j = lo, hi
        while i <= j:
            while buf[i] < pivot:
                i += 1
            while buf[j] > pivot:
                j -= 1
            if i <= j:
                buf[i], buf[j] = buf[j], buf[i]
                i += 1
                j -= 1
        if kk <= j:
            hi = j
        elif kk >= i:
            lo = i
        else:
            break
    kth = buf[kk]
    acc = 0.0
    for t in range(k):
        acc += np.sqrt(buf[t])
    return acc, kth


@nb.njit(**_JIT)
def _add_cells(pts: NDArray[np.float64], start: NDArray[np.int64], dims: NDArray[np.int64], a: int, b: int,
               c0: int, c1: int, px: float, py: float, pz: float, buf: NDArray[np.float64], n: int) -> int:
    """Append the squared distances of the points of cells (a, b, c0..c1-1) to buf[n:]."""
    base = (a * dims[1] + b) * dims[2]
    for j in range(start[base + c0], start[base + c1]):
        dx = pts[j, 0] - px
        dy = pts[j, 1] - py
        dz = pts[j, 2] - pz
        buf[n] = dx * dx + dy * dy + dz * dz
        n += 1
    return n


@nb.njit(parallel=True, **_JIT)
def _knn_mean(pts: NDArray[np.float64], start: NDArray[np.int64], lo: NDArray[np.float64], cell_m: float,
              dims: NDArray[np.int64], queries: NDArray[np.float64], k: int, max_ring: int,
              n_threads: int) -> NDArray[np.float64]:
    out = np.full(len(queries), np.nan)
    chunk = (len(queries) + n_threads - 1) // n_threads
    for t in nb.prange(n_threads):
        buf = np.empty(len(pts))
        for qi in range(t * chunk, min((t + 1) * chunk, len(queries))):
            px, py, pz = queries[qi, 0], queries[qi, 1], queries[qi, 2]
            ca = min(max(int((px - lo[0]) / cell_m), 0), dims[0] - 1)
            cb = min(max(int((py - lo[1]) / cell_m), 0), dims[1] - 1)
            cc = min(max(int((pz - lo[2]) / cell_m), 0), dims[2] - 1)
            n = _add_cells(pts, start, dims, ca, cb, cc, cc + 1, px, py, pz, buf, 0)
            for ring in range(1, max_ring + 1):
                # the shell of cells at Chebyshev distance ``ring`` from the query's cell: the
                # distances gathered so far stay in buf (a quickselect only reorders them)
                c_lo, c_hi = max(cc - ring, 0), min(cc + ring + 1, dims[2])
                for a in range(max(ca - ring, 0), min(ca + ring + 1, dims[0])):
                    for b in range(max(cb - ring, 0), min(cb + ring + 1, dims[1])):
                        if a == ca - ring or a == ca + ring or b == cb - ring or b == cb + ring:
                            if c_hi > c_lo:
                                n = _add_cells(pts, start, dims, a, b, c_lo, c_hi, px, py, pz, buf, n)
                        else:
                            if cc - ring >= 0:
                                n = _add_cells(pts, start, dims, a, b, cc - ring, cc - ring + 1, px, py, pz, buf, n)
                            if cc + ring < dims[2]:
                                n = _add_cells(pts, start, dims, a, b, cc + ring, cc + ring + 1, px, py, pz, buf, n)
                if n < k and n < len(pts):
                    continue
                kk = min(k, n)
                acc, kth = _sum_smallest(buf, n, kk)
                # the cube of cells searched holds every point closer than its nearest face
                # (a face on the grid's border has nothing beyond it)
                margin = np.inf
                if ca - ring > 0:
                    margin = min(margin, px - (lo[0] + (ca - ring) * cell_m))
                if ca + ring + 1 < dims[0]:
                    margin = min(margin, lo[0] + (ca + ring + 1) * cell_m - px)
                if cb - ring > 0:
                    margin = min(margin, py - (lo[1] + (cb - ring) * cell_m))
                if cb + ring + 1 < dims[1]:
                    margin = min(margin, lo[1] + (cb + ring + 1) * cell_m - py)
                if cc - ring > 0:
                    margin = min(margin, pz - (lo[2] + (cc - ring) * cell_m))
                if cc + ring + 1 < dims[2]:
                    margin = min(margin, lo[2] + (cc + ring + 1) * cell_m - pz)
                if kth <= margin * margin or n >= len(pts):
                    out[qi] = acc / kk
                    break
    return out


def knn_mean(grid: CellGrid, queries: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """Exact mean distance from each query to its k nearest grid points (a query that is a
    grid point counts itself, at 0). The rings grow until the k-th distance is inside the
    searched cube, at worst to the whole grid: always exact, costly only for isolated points."""
    q = np.ascontiguousarray(queries, np.float64)
    if len(q) == 0:
        return np.zeros(0)
    max_ring = int(grid.dims.max())
    return _knn_mean(grid.sorted, grid.start, grid.lo, grid.cell_m, grid.dims, q, k, max_ring, nb.get_num_threads())


@nb.njit(**_JIT)
def _any_within(points: NDArray[np.float64], start: NDArray[np.int64],
                lo: NDArray[np.float64], cell_m: float, dims: NDArray[np.int64], queries: NDArray[np.float64],
                dist: float) -> NDArray[np.bool_]:
    out = np.zeros(len(queries), np.bool_)
    ring = int(np.ceil(dist / cell_m))
    d2 = dist * dist
    for qi in range(len(queries)):
        px, py, pz = queries[qi, 0], queries[qi, 1], queries[qi, 2]
        ca = int(np.floor((px - lo[0]) / cell_m))
        cb = int(np.floor((py - lo[1]) / cell_m))
        cc = int(np.floor((pz - lo[2]) / cell_m))
        found = False
        for a in range(max(ca - ring, 0), min(ca + ring + 1, dims[0])):
            if found:
                break
            for b in range(max(cb - ring, 0), min(cb + ring + 1, dims[1])):
                if found:
                    break
                base = (a * dims[1] + b) * dims[2]
                c0, c1 = max(cc - ring, 0), min(cc + ring + 1, dims[2])
                if c1 <= c0:
                    continue
                for j in range(start[base + c0], start[base + c1]):
                    dx = points[j, 0] - px
                    dy = points[j, 1] - py
                    dz = points[j, 2] - pz
                    if dx * dx + dy * dy + dz * dz < d2:
                        found = True
                        break
        out[qi] = found
    return out


def any_within(grid: CellGrid, queries: NDArray[np.float64], dist: float) -> NDArray[np.bool_]:
    """For each query, whether some grid point lies strictly closer than ``dist``. Exact:
    every cell that can hold such a point is searched (points outside the grid's box are
    clamped into its border cells when it is built, so the grid must hold them all)."""
    q = np.ascontiguousarray(queries, np.float64)
    if len(q) == 0:
        return np.zeros(0, bool)
    return _any_within(grid.sorted, grid.start, grid.lo, grid.cell_m, grid.dims, q, float(dist))


@nb.njit(**_JIT)
def window_normals(points: NDArray[np.float64], lut: NDArray[np.int64], h: int, w: int, at: NDArray[np.int64],
                   pix: NDArray[np.int64], r_px: NDArray[np.int64], radius_m: float,
                   fallback: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-variance direction of the points within ``radius_m`` of each ``points[at[i]]``
    among the pixels of a window of half-size ``r_px[i]`` around its pixel ``pix[i]``
    (sampled every max(1, r // 10) pixels: about 21 x 21 samples, enough for PCA);
    ``fallback[i]`` where fewer than 3 neighbours are found. Not oriented."""
    out = np.empty((len(at), 3))
    r2 = radius_m * radius_m
    for i in range(len(at)):
        p = points[at[i]]
        v0, u0 = pix[i] // w, pix[i] % w
        r = r_px[i]
        step = max(1, r // 10)
        s = np.zeros(3)
        ss = np.zeros((3, 3))
        n = 0
        for dv in range(-r, r + 1, step):
            v = v0 + dv
            if v < 0 or v >= h:
                continue
            for du in range(-r, r + 1, step):
                u = u0 + du
                if u < 0 or u >= w:
                    continue
                j = lut[v * w + u]
                if j < 0:
                    continue
                q = points[j]
                d0, d1, d2 = q[0] - p[0], q[1] - p[1], q[2] - p[2]
                if d0 * d0 + d1 * d1 + d2 * d2 > r2:
                    continue
                n += 1
                for a in range(3):
                    s[a] += q[a] - p[a]
                    for b in range(3):
                        ss[a, b] += (q[a] - p[a]) * (q[b] - p[b])
        if n < 3:
            out[i] = fallback[i]
            continue
        mean = s / n
        cov = ss / n - np.outer(mean, mean)
        _, vecs = np.linalg.eigh(cov)
        out[i] = vecs[:, 0]
    return out

