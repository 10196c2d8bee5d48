"""Statistical outlier removal (SOR) on the target cloud: exact rule, fast image-space path.

The rule (Open3D's ``remove_statistical_outlier``, which the paper adopts with
nb_neighbors=300, std_ratio=2.0): for each point, the mean distance to its k nearest
neighbours (itself included, at distance 0); a point is an inlier when that mean is below
``mean + std_ratio * std`` of all the means (sample std).

The fast path uses that the cloud comes from an image: the neighbours of a point are near it
in pixels. **It approximates the exact step** in two stages:

1. an estimate for every point from box filters (integral-image sums of x, y, z, |p|^2 and
   the count over a (2R+1)^2 pixel window): the RMS distance to the window's target points,
   scaled by sqrt(k / n) to the radius that would hold k points at that density. O(N).
2. the points whose estimate lies within ``refine_band`` of the threshold (the only ones whose
   decision an estimation error can flip) get the exact mean over the k nearest of the
   target points in a larger pixel window, computed by brute force; the estimates of all
   points are put on the exact scale (median ratio over the refined points) before the final
   mean and std are taken.

Its agreement with the exact rule is measured by the tests on the shared frames.

Status (issue 3, in progress): agreement 99.1% (mug) and 99.4% (carpet) with Open3D, but
the refinement band is wide, so the step takes 0.16 s (mug) and 1.2-1.7 s (carpet) against
Open3D's 3-5 s: not yet the 10x nor the 30 ms the issue asks. Measured: near the threshold
the ratio exact/estimate spreads 12-16% (mug) and 21-25% (carpet, a far slanted floor) for
windows of radius 8-12 px, square or disk; a better first-stage estimate (anisotropic window
along the surface's slant, or per-depth calibration) is what would narrow the band.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray


def sor_exact_means(points: NDArray[np.float64], k: int, workers: int = -1) -> NDArray[np.float64]:
    """Mean distance of each point to its k nearest neighbours (itself included). Exact, KD-tree."""
    from scipy.spatial import cKDTree

    k_eff = min(k, len(points))
    d, _ = cKDTree(points).query(points, k=k_eff, workers=workers)
    return np.asarray(d).reshape(len(points), -1).mean(axis=1)


def sor_decide(means: NDArray[np.float64], std_ratio: float) -> NDArray[np.bool_]:
    """Open3D's decision from the per-point means: strictly below mean + ratio * sample std."""
    if len(means) < 2:
        return np.ones(len(means), bool)
    thr = means.mean() + std_ratio * means.std(ddof=1)
    return (means > 0) & (means < thr)


def _window_estimate(
    points: NDArray[np.float64], pixel_index: NDArray[np.int64], shape: tuple[int, int], k: int, radius_px: int
) -> NDArray[np.float64]:
    h, w = shape
    acc = np.zeros((h * w, 5), np.float32)
    p32 = points.astype(np.float32)
    acc[pixel_index, :3] = p32
    acc[pixel_index, 3] = (p32 * p32).sum(axis=1)
    acc[pixel_index, 4] = 1.0
    size = (2 * radius_px + 1, 2 * radius_px + 1)
    img = acc.reshape(h, w, 5)
    sums = np.empty_like(img)
    # cv2.boxFilter takes up to 4 channels at once: sums of x, y, z, |p|^2, then the count
    sums[..., :4] = cv2.boxFilter(img[..., :4], -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    sums[..., 4] = cv2.boxFilter(img[..., 4], -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)
    s = sums.reshape(-1, 5)[pixel_index].astype(np.float64)
    n = np.maximum(s[:, 4], 1.0)
    p = points
    msd = (s[:, 3] - 2.0 * (p * s[:, :3]).sum(axis=1) + n * (p * p).sum(axis=1)) / n
    return np.sqrt(np.maximum(msd, 0.0) * (k / n))


def _window_exact(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    which: NDArray[np.int64],
    k: int,
    radius_px: int,
) -> NDArray[np.float64]:
    """Mean distance to the k nearest target points within a pixel window, for ``which``."""
    h, w = shape
    lut = np.full(h * w, -1, np.int64)
    lut[pixel_index] = np.arange(len(pixel_index))
    pos = np.full((h * w, 3), np.nan, np.float64)
    pos[pixel_index] = points
    r = np.arange(-radius_px, radius_px + 1)
    dv, du = np.meshgrid(r, r, indexing="ij")
    out = np.empty(len(which), np.float64)
    v0, u0 = np.divmod(pixel_index[which], w)
    chunk = max(1, 2_000_000 // du.size)
    for a in range(0, len(which), chunk):
        vv = np.clip(v0[a : a + chunk, None] + dv.ravel()[None], 0, h - 1)
        uu = np.clip(u0[a : a + chunk, None] + du.ravel()[None], 0, w - 1)
        flat = vv * w + uu
        # clipping repeats border pixels: keep each pixel once
        inside = (
            (v0[a : a + chunk, None] + dv.ravel()[None] >= 0)
            & (v0[a : a + chunk, None] + dv.ravel()[None] < h)
            & (u0[a : a + chunk, None] + du.ravel()[None] >= 0)
            & (u0[a : a + chunk, None] + du.ravel()[None] < w)
        )
        q = pos[flat]
        d = np.linalg.norm(q - points[which[a : a + chunk], None, :], axis=2)
        d[~inside | (lut[flat] < 0)] = np.inf
        kk = min(k, d.shape[1])
        part = np.partition(d, kk - 1, axis=1)[:, :kk]
        finite = np.isfinite(part)
        out[a : a + chunk] = np.where(finite, part, 0.0).sum(axis=1) / np.maximum(finite.sum(axis=1), 1)
        # a point with fewer than k target pixels in reach is sparse: extrapolate its radius
        short = finite.sum(axis=1) < kk
        if short.any():
            cnt = finite.sum(axis=1)[short]
            out[a : a + chunk][short] *= np.sqrt(kk / np.maximum(cnt, 1))
    return out


def sor_image(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    nb_neighbors: int = 300,
    std_ratio: float = 2.0,
    radius_px: int = 12,
    refine_band: float = 0.15,
    refine_radius_px: int = 20,
) -> NDArray[np.bool_]:
    """Inlier mask (N,) by the fast image-space path (see the module docstring)."""
    n = len(points)
    if n < 2:
        return np.ones(n, bool)
    est = _window_estimate(points, pixel_index, shape, nb_neighbors, radius_px)
    thr = est.mean() + std_ratio * est.std(ddof=1)
    band = np.flatnonzero(np.abs(est / thr - 1.0) < refine_band)
    if len(band) == 0:
        return est < thr
    exact = _window_exact(points, pixel_index, shape, band, nb_neighbors, refine_radius_px)
    ok = est[band] > 0
    scale = float(np.median(exact[ok] / est[band][ok])) if ok.any() else 1.0
    means = est * scale
    means[band] = exact
    return sor_decide(means, std_ratio)
