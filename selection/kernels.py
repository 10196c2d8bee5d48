"""Compiled loops of cleaning-point selection (numba): one pass over the points where numpy
would sort or scatter with ``ufunc.at``.

Each kernel is exact (no approximation here; the only approximate step of the fast path is
the SOR estimate in :mod:`selection.outliers`, which these kernels make cheap to refine).
They are compiled on first use and cached on disk (``cache=True``) in ``.cache/numba/``, one
folder per version of the kernel files (:mod:`uvd.jitcache`): the first run of a fresh
install, or after a kernel changed, takes a few seconds more.

* :func:`voxel_winners`: for each occupied voxel, the real point nearest its centroid
  (lowest index on ties), two O(N) passes with a hash of the occupied voxels.
* :func:`window_sums` / :func:`window_estimate`: integral images of (x, y, z, |p|^2, count)
  over the pixel grid and the (2R+1)^2 window sums at each point, or straight the SOR
  estimate from them, O(H W + N); :func:`calibrated_means`, :func:`sor_threshold`,
  :func:`between`: the rest of the fast SOR's passes over all points.
* :func:`knn_mean` over a :class:`uvd.cellgrid.CellGrid` (the counting-sorted 3-D cell grid
  that planning's dose kernel shares): the exact mean
  distance to the k nearest neighbours of chosen points: the points within a ball sized
  from a hint, gathered column by column of cells, the ball grown while it holds fewer
  than k, the k smallest summed through equal buckets of the squared distances.
* :func:`any_within`: for each candidate, whether any obstacle point is closer than a
  distance (the buffer rule), with the same grid.
* :func:`take_within`, :func:`percentile_every`, :func:`pixel_lut`: the reach filter with
  its gather, the voxel grid's anchor, a pixel's point.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import NDArray

from uvd.cellgrid import CellGrid as CellGrid
from uvd.cellgrid import bounds as bounds
from uvd.jit import njit  # (first: numba's cache folder and threading layer)

_JIT = {"cache": True, "nogil": True}


@njit(inline="always", **_JIT)
def _within(points: NDArray[np.float64], i: int, origin: NDArray[np.float64], r2: float) -> bool:
    """The reach rule: point i is finite and at most sqrt(r2) from ``origin``."""
    x, y, z = points[i, 0], points[i, 1], points[i, 2]
    if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
        return False
    dx, dy, dz = x - origin[0], y - origin[1], z - origin[2]
    inside: bool = dx * dx + dy * dy + dz * dz <= r2
    return inside


@njit(**_JIT)
def finite_within(
    points: NDArray[np.float64], origin: NDArray[np.float64], reach_m: float
) -> NDArray[np.int64]:
    """Indices of the finite points at most ``reach_m`` from ``origin``, ascending."""
    out = np.empty(len(points), np.int64)
    m = 0
    r2 = reach_m * reach_m
    for i in range(len(points)):
        if _within(points, i, origin, r2):
            out[m] = i
            m += 1
    return out[:m]


@njit(**_JIT)
def _labels(key: NDArray[np.int64], n_keys: int) -> tuple[NDArray[np.int64], int]:
    """Dense labels 0..m-1 of the distinct keys (each in [0, n_keys)), in the order of first
    appearance. A direct table when the key range is small (a coarse grid: it stays in
    cache), else an open-addressing hash table of twice the points: O(N) either way."""
    inv = np.empty(len(key), np.int64)
    m = 0
    if n_keys <= 4 * len(key) + 4096:
        table = np.full(n_keys, -1, np.int64)
        for i in range(len(key)):
            t = table[key[i]]
            if t < 0:
                t = m
                table[key[i]] = m
                m += 1
            inv[i] = t
        return inv, m
    size = 1
    while size < 2 * len(key):
        size *= 2
    slot_key = np.full(size, -1, np.int64)
    slot_label = np.empty(size, np.int64)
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


@njit(parallel=True, **_JIT)
def _voxel_cells(
    points: NDArray[np.float64], idx: NDArray[np.int64], lo: NDArray[np.float64], voxel_m: float
) -> NDArray[np.int64]:
    """The integer voxel of each ``points[idx[t]]`` (floor((p - lo) / v), as Open3D's grid),
    in parallel: the floors are most of a voxel pass's time."""
    cell = np.empty((len(idx), 3), np.int64)
    for t in nb.prange(len(idx)):
        i = idx[t]
        for a in range(3):
            cell[t, a] = int(np.floor((points[i, a] - lo[a]) / voxel_m))
    return cell


@njit(parallel=True, **_JIT)  # parallel like its callee: see window_sums
def voxel_winners_masked(
    points: NDArray[np.float64], mask: NDArray[np.bool_], lo: NDArray[np.float64], voxel_m: float
) -> NDArray[np.int64]:
    """Among the points whose ``mask`` is set, the index (into ``points``) of the one nearest
    each occupied voxel's centroid (ties: the lowest index), ascending; voxel (i, j, k)
    holds [lo + i v, lo + (i + 1) v) x ... No copy of the points: their voxels, a label per
    voxel with the centroid sums, then the nearest."""
    n = len(points)
    c = 0
    for i in range(n):
        c += mask[i]
    if c == 0:
        return np.zeros(0, np.int64)
    idx = np.empty(c, np.int64)
    t = 0
    for i in range(n):
        if mask[i]:
            idx[t] = i
            t += 1
    cell = _voxel_cells(points, idx, lo, voxel_m)
    cmin = cell[0].copy()
    cmax = cell[0].copy()
    for t in range(c):
        for a in range(3):
            cmin[a] = min(cmin[a], cell[t, a])
            cmax[a] = max(cmax[a], cell[t, a])
    d0, d1, d2 = cmax[0] - cmin[0] + 1, cmax[1] - cmin[1] + 1, cmax[2] - cmin[2] + 1
    key = np.empty(c, np.int64)
    for t in range(c):
        key[t] = ((cell[t, 0] - cmin[0]) * d1 + (cell[t, 1] - cmin[1])) * d2 + (
            cell[t, 2] - cmin[2]
        )
    inv, m = _labels(key, d0 * d1 * d2)
    acc = np.zeros((m, 3))
    cnt = np.zeros(m)
    for t in range(c):
        v = inv[t]
        i = idx[t]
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
    for t in range(c):
        v = inv[t]
        i = idx[t]
        dx = points[i, 0] - acc[v, 0]
        dy = points[i, 1] - acc[v, 1]
        dz = points[i, 2] - acc[v, 2]
        d = dx * dx + dy * dy + dz * dz
        if d < best[v]:
            best[v] = d
            win[v] = i
    return np.sort(win)


@njit(parallel=True, **_JIT)
def voxel_winners(
    points: NDArray[np.float64], lo: NDArray[np.float64], voxel_m: float
) -> NDArray[np.int64]:
    """:func:`voxel_winners_masked` over all the points."""
    return voxel_winners_masked(points, np.ones(len(points), np.bool_), lo, voxel_m)


@njit(**_JIT)
def _kth(buf: NDArray[np.float64], n: int, kk: int) -> float:
    """The kk-th smallest (0-based) of buf[:n] by an in-place quickselect (buf[:n] is
    reordered: after it, buf[:kk] holds the kk smallest and buf[kk + 1:n] the rest)."""
    lo, hi = 0, n - 1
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
    kth: float = buf[kk]
    return kth


@njit(**_JIT)
def percentile_every(points: NDArray[np.float64], step: int, q: float) -> NDArray[np.float64]:
    """Per axis, the q-th percentile of points[::step] with numpy's default (linear)
    interpolation, by a quickselect instead of a sort."""
    m = (len(points) + step - 1) // step
    out = np.empty(3)
    buf = np.empty(m)
    h = q / 100.0 * (m - 1)
    j = int(np.floor(h))
    f = h - j
    for a in range(3):
        for t in range(m):
            buf[t] = points[t * step, a]
        lo_v = _kth(buf, m, j)
        hi_v = lo_v
        if j + 1 < m:  # the next order statistic: the least of those the quickselect left above
            hi_v = buf[j + 1]
            for t in range(j + 2, m):
                hi_v = min(hi_v, buf[t])
        out[a] = lo_v + (hi_v - lo_v) * f
    return out


@njit(parallel=True, **_JIT)
def take_within(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    origin: NDArray[np.float64],
    reach_m: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """:func:`finite_within` and the points and pixels it keeps, in two parallel passes
    over blocks (count, then write at each block's offset): the order is kept."""
    n = len(points)
    blocks = max(1, min(64, n // 4096))
    per = (n + blocks - 1) // blocks
    keep = np.empty(n, np.bool_)
    counts = np.zeros(blocks + 1, np.int64)
    r2 = reach_m * reach_m
    for bl in nb.prange(blocks):
        c = 0
        for i in range(bl * per, min((bl + 1) * per, n)):
            ok = _within(points, i, origin, r2)
            keep[i] = ok
            c += ok
        counts[bl + 1] = c
    for bl in range(blocks):
        counts[bl + 1] += counts[bl]
    m = counts[blocks]
    idx = np.empty(m, np.int64)
    pts = np.empty((m, 3))
    pix = np.empty(m, np.int64)
    for bl in nb.prange(blocks):
        t = counts[bl]
        for i in range(bl * per, min((bl + 1) * per, n)):
            if keep[i]:
                idx[t] = i
                pts[t, 0] = points[i, 0]
                pts[t, 1] = points[i, 1]
                pts[t, 2] = points[i, 2]
                pix[t] = pixel_index[i]
                t += 1
    return idx, pts, pix


@njit(parallel=True, **_JIT)
def _integral(
    points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int
) -> NDArray[np.float64]:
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


@njit(parallel=True, **_JIT)
def window_sums(
    points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int, r: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per point, the sums of (x, y, z, |p|^2) (N, 4) and the count (N,) of the points whose
    pixels lie in the (2r+1)^2 window around its pixel (clipped at the image border).

    Parallel like its callee: as a serial kernel calling the parallel ``_integral`` it once
    crashed when loaded from numba's disk cache in a fresh process (numba 0.68.1; not
    reproduced since), so every kernel that calls a parallel one is parallel itself."""
    s = _integral(points, pixel_index, h, w)
    sums = np.empty((len(points), 4))
    cnt = np.empty(len(points))
    for i in nb.prange(len(points)):
        v, u = pixel_index[i] // w, pixel_index[i] % w
        v0, v1 = max(v - r, 0), min(v + r + 1, h)
        u0, u1 = max(u - r, 0), min(u + r + 1, w)
        for c in range(4):
            sums[i, c] = s[v1, u1, c] - s[v0, u1, c] - s[v1, u0, c] + s[v0, u0, c]
        cnt[i] = s[v1, u1, 4] - s[v0, u1, 4] - s[v1, u0, 4] + s[v0, u0, 4]
    return sums, cnt


@njit(parallel=True, **_JIT)
def window_estimate(
    points: NDArray[np.float64], pixel_index: NDArray[np.int64], h: int, w: int, r: int, k: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The SOR estimate of every point in one pass over the window sums: the RMS distance
    to the n target points of its (2r+1)^2 window, times sqrt(k / n) (the radius that would
    hold k points at that density; ``selection.outliers``); and n.

    (Measured against box sums walked row by row with everything in cache: 12-18% slower
    than these integral images, which stream 12 MB at 640x480 but in parallel passes.)"""
    s = _integral(points, pixel_index, h, w)
    out = np.empty(len(points))
    count = np.empty(len(points))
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
        count[i] = n
    return out, count


@njit(parallel=True, **_JIT)
def calibrated_means(
    est: NDArray[np.float64],
    points: NDArray[np.float64],
    origin: NDArray[np.float64],
    centres: NDArray[np.float64],
    gains: NDArray[np.float64],
) -> NDArray[np.float64]:
    """The SOR estimate times a gain interpolated on the range from ``origin`` (``centres``
    ascending, ``gains``; constant beyond either end, as ``np.interp``)."""
    n = len(est)
    means = np.empty(n)
    m = len(centres)
    for i in nb.prange(n):
        dx, dy, dz = points[i, 0] - origin[0], points[i, 1] - origin[1], points[i, 2] - origin[2]
        r = np.sqrt(dx * dx + dy * dy + dz * dz)
        if m == 0:
            g = 1.0
        elif r <= centres[0]:
            g = gains[0]
        elif r >= centres[m - 1]:
            g = gains[m - 1]
        else:
            j = 1
            while centres[j] < r:
                j += 1
            f = (
                (r - centres[j - 1]) / (centres[j] - centres[j - 1])
                if centres[j] > centres[j - 1]
                else 1.0
            )
            g = gains[j - 1] + f * (gains[j] - gains[j - 1])
        means[i] = est[i] * g
    return means


@njit(**_JIT)
def between(
    values: NDArray[np.float64], lo: float, hi: float, skip: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Indices, ascending, of the values strictly between lo and hi whose ``skip`` is False."""
    out = np.empty(len(values), np.int64)
    c = 0
    for i in range(len(values)):
        if not skip[i] and lo < values[i] < hi:
            out[c] = i
            c += 1
    return out[:c]


@njit(parallel=True, **_JIT)
def sor_threshold(means: NDArray[np.float64], std_ratio: float) -> float:
    """mean + std_ratio * sample std of the means (two passes: no cancellation)."""
    n = len(means)
    acc = 0.0
    for i in nb.prange(n):
        acc += means[i]
    mu = acc / n
    ss = 0.0
    for i in nb.prange(n):
        ss += (means[i] - mu) ** 2
    threshold: float = mu + std_ratio * np.sqrt(ss / max(n - 1, 1))
    return threshold


@njit(**_JIT)
def _sum_smallest(buf: NDArray[np.float64], n: int, k: int) -> tuple[float, float]:
    """(sum of sqrt of the k smallest of buf[:n], the k-th smallest), by an in-place
    quickselect (buf[:n] is reordered)."""
    kth = _kth(buf, n, k - 1)
    acc = 0.0
    for t in range(k):
        acc += np.sqrt(buf[t])
    return acc, kth


#: buckets of the k-smallest selection (see :func:`_sum_k_smallest`)
_BUCKETS = 128
#: a ball that holds fewer than k points grows by 1.15 sqrt(k / n) (a surface's count goes as
#: r^2), within these bounds: a large step overshoots far (an isolated point's ball that
#: reaches a surface), costing more than the few extra tries of small ones (measured: the mug
#: frame's tail 7.2 ms at 4x, 2.8 at 1.4x)
GROW_MIN, GROW_MAX = 1.25, 1.4


@njit(**_JIT)
def _sum_k_smallest(
    buf: NDArray[np.float64],
    n: int,
    k: int,
    top: float,
    counts: NDArray[np.int64],
    spare: NDArray[np.float64],
) -> float:
    """Sum of the square roots of the k smallest of buf[:n], all in [0, top].

    The values are squared distances within a ball: on a surface they spread evenly over
    [0, top] (the area within d grows as d^2), so equal buckets of [0, top] hold about n / B
    each. One pass counts them; a second sums the buckets wholly below the k-th value and
    sets aside the one bucket that holds it, whose few values a quickselect finishes. Any
    spread is exact, an uneven one only slower (at worst one quickselect of all)."""
    nb_ = len(counts)
    counts[:] = 0
    scale = nb_ / top if top > 0.0 else 0.0
    for i in range(n):
        counts[min(int(buf[i] * scale), nb_ - 1)] += 1
    cum = 0
    edge = 0
    while cum + counts[edge] < k:
        cum += counts[edge]
        edge += 1
    acc = 0.0
    m = 0
    for i in range(n):
        b = min(int(buf[i] * scale), nb_ - 1)
        if b < edge:
            acc += np.sqrt(buf[i])
        elif b == edge:
            spare[m] = buf[i]
            m += 1
    if k > cum:
        rest, _ = _sum_smallest(spare, m, k - cum)
        acc += rest
    return acc


@njit(**_JIT)
def _gather_ball(
    pts: NDArray[np.float64],
    start: NDArray[np.int64],
    lo: NDArray[np.float64],
    cell_m: float,
    dims: NDArray[np.int64],
    px: float,
    py: float,
    pz: float,
    r: float,
    buf: NDArray[np.float64],
) -> int:
    """Write to buf the squared distances of every grid point within ``r`` of (px, py, pz);
    return how many. Only the cells the ball reaches are read: per column of cells (a, b)
    the run of cells along z that the ball's chord crosses, one contiguous slice."""
    r2 = r * r
    a0 = max(int(np.floor((px - r - lo[0]) / cell_m)), 0)
    a1 = min(int(np.floor((px + r - lo[0]) / cell_m)), dims[0] - 1)
    b0 = max(int(np.floor((py - r - lo[1]) / cell_m)), 0)
    b1 = min(int(np.floor((py + r - lo[1]) / cell_m)), dims[1] - 1)
    n = 0
    for a in range(a0, a1 + 1):
        xa = lo[0] + a * cell_m
        dx = xa - px if px < xa else (px - xa - cell_m if px > xa + cell_m else 0.0)
        for b in range(b0, b1 + 1):
            yb = lo[1] + b * cell_m
            dy = yb - py if py < yb else (py - yb - cell_m if py > yb + cell_m else 0.0)
            rem = r2 - dx * dx - dy * dy
            if rem < 0.0:
                continue
            rz = np.sqrt(rem)
            c0 = max(int(np.floor((pz - rz - lo[2]) / cell_m)), 0)
            c1 = min(int(np.floor((pz + rz - lo[2]) / cell_m)), dims[2] - 1)
            if c1 < c0:
                continue
            base = (a * dims[1] + b) * dims[2]
            for j in range(start[base + c0], start[base + c1 + 1]):
                ex = pts[j, 0] - px
                ey = pts[j, 1] - py
                ez = pts[j, 2] - pz
                d = ex * ex + ey * ey + ez * ez
                # no branch (18% faster): every distance is written, and overwritten by the
                # next unless inside (buf has room for all the grid's points)
                buf[n] = d
                n += d <= r2
    return n


@njit(parallel=True, **_JIT)
def _knn_mean(
    pts: NDArray[np.float64],
    start: NDArray[np.int64],
    lo: NDArray[np.float64],
    cell_m: float,
    dims: NDArray[np.int64],
    queries: NDArray[np.float64],
    radius: NDArray[np.float64],
    k: int,
    n_threads: int,
) -> NDArray[np.float64]:
    out = np.full(len(queries), np.nan)
    kk = min(k, len(pts))
    # a ball this large holds the whole grid's box, wherever its centre
    lo_q, hi_q = bounds(queries)
    span = 0.0
    for a in range(3):
        far = max(
            abs(lo[a] + dims[a] * cell_m - lo_q[a]),
            abs(hi_q[a] - lo[a]),
            abs(lo_q[a] - lo[a]),
            abs(lo[a] + dims[a] * cell_m - hi_q[a]),
        )
        span += far * far
    span = np.sqrt(span)
    for t in nb.prange(n_threads):
        buf = np.empty(len(pts))
        spare = np.empty(len(pts))
        counts = np.zeros(_BUCKETS, np.int64)
        # queries dealt in turn: neighbours in the list (in the image) cost alike, a block each
        # would leave one thread with the far, sparse rows
        for qi in range(t, len(queries), n_threads):
            px, py, pz = queries[qi, 0], queries[qi, 1], queries[qi, 2]
            r = radius[qi]
            if not (r > 0.0 and np.isfinite(r)):
                r = cell_m
            r = min(r, span)
            while True:
                n = _gather_ball(pts, start, lo, cell_m, dims, px, py, pz, r, buf)
                if n >= kk or r >= span:  # every point within r is in buf: the k nearest are
                    m = min(kk, n)
                    out[qi] = _sum_k_smallest(buf, n, m, r * r, counts, spare) / m
                    break
                r = min(r * min(max(1.15 * np.sqrt(kk / max(n, 1)), GROW_MIN), GROW_MAX), span)
    return out


def knn_mean(
    grid: CellGrid, queries: NDArray[np.float64], k: int, radius: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """Exact mean distance from each query to its k nearest grid points (a query that is a
    grid point counts itself, at 0).

    Each query gathers the points within a ball, ``radius`` (per query; default one cell),
    and when fewer than k lie in it, searches again with a ball grown by the shortfall:
    always exact (a result comes only from a ball that holds k points, every point inside it
    seen), fast when the radius is near the k-th neighbour's distance."""
    q = np.ascontiguousarray(queries, np.float64)
    if len(q) == 0:
        return np.zeros(0)
    r = np.full(len(q), grid.cell_m) if radius is None else np.ascontiguousarray(radius, np.float64)
    if r.shape != (len(q),):
        raise ValueError(f"radius must have one entry per query, got {r.shape} for {len(q)}")
    return _knn_mean(
        grid.sorted, grid.start, grid.lo, grid.cell_m, grid.dims, q, r, int(k), nb.get_num_threads()
    )


@njit(**_JIT)
def _any_within(
    points: NDArray[np.float64],
    start: NDArray[np.int64],
    lo: NDArray[np.float64],
    cell_m: float,
    dims: NDArray[np.int64],
    queries: NDArray[np.float64],
    dist: float,
) -> NDArray[np.bool_]:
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


@njit(**_JIT)
def pixel_lut(
    pixel_index: NDArray[np.int64], mask: NDArray[np.bool_], size: int
) -> NDArray[np.int64]:
    """Per pixel, the index of the masked point there, or -1."""
    lut = np.full(size, -1, np.int64)
    for i in range(len(pixel_index)):
        if mask[i]:
            lut[pixel_index[i]] = i
    return lut


@njit(parallel=True, **_JIT)
def window_normals(
    points: NDArray[np.float64],
    lut: NDArray[np.int64],
    h: int,
    w: int,
    at: NDArray[np.int64],
    pix: NDArray[np.int64],
    r_px: NDArray[np.int64],
    radius_m: float,
    fallback: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Least-variance direction of the points within ``radius_m`` of each ``points[at[i]]``
    among the pixels of a window of half-size ``r_px[i]`` around its pixel ``pix[i]``
    (sampled every max(1, r // 10) pixels: about 21 x 21 samples, enough for PCA);
    ``fallback[i]`` where fewer than 3 neighbours are found. Not oriented."""
    out = np.empty((len(at), 3))
    r2 = radius_m * radius_m
    for i in nb.prange(len(at)):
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
