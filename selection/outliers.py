"""Statistical outlier removal (SOR) on the target cloud: exact rule, fast image-space path.

The rule (Open3D's ``remove_statistical_outlier``, which the paper adopts with
nb_neighbors=300, std_ratio=2.0): for each point, the mean distance to its k nearest
neighbours (itself included, at distance 0); a point is an inlier when that mean is below
``mean + std_ratio * std`` of all the means (sample std).

Exact k=300 neighbours for every point of a frame cost seconds (Open3D: 3 to 5 s here). The
fast path uses that the cloud comes from an image, and **approximates the exact step**:

1. an estimate for every point from integral-image sums (x, y, z, |p|^2 and the count over a
   (2R+1)^2 pixel window): the RMS distance to the window's target points, scaled by
   sqrt(k / n) to the radius that would hold k points at that density. O(N), a few ms;
2. the estimate's scale depends on range (depth quantisation of the sensor, slant): it is
   calibrated against exact values on a seeded random sample of ``calib_samples`` points,
   per range bin;
3. the points whose calibrated estimate lies within ``refine_band`` of the threshold, the only
   ones whose decision a small estimation error can flip, get their exact value; the
   threshold is then taken over the mixed values.

The exact values (steps 2 and 3) come from :func:`selection.kernels.knn_mean`: a cell grid
with cells about the k-th neighbour's distance, searched ring by ring until the k-th
distance is provably inside the searched cube: exact, a few microseconds per point.

Agreement with the exact rule is measured on the shared frames by the tests and by
``uvd bench selection``.
"""

from __future__ import annotations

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
    from selection.kernels import window_estimate

    h, w = shape
    if len(pixel_index) and (pixel_index.min() < 0 or pixel_index.max() >= h * w):
        raise ValueError(f"pixel_index out of the {w}x{h} frame")  # the compiled loop does not check
    return window_estimate(np.ascontiguousarray(points, np.float64), np.ascontiguousarray(pixel_index, np.int64),
                           h, w, radius_px, k)


def sor_image(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    nb_neighbors: int = 300,
    std_ratio: float = 2.0,
    camera_origin: NDArray[np.float64] | None = None,
    radius_px: int = 6,
    refine_band: float = 0.05,
    calib_samples: int = 400,
    seed: int = 0,
    workers: int = -1,
) -> NDArray[np.bool_]:
    """Inlier mask (N,) by the fast image-space path (see the module docstring).

    ``camera_origin`` is the camera centre in the points' frame (ranges are measured from it).
    """
    n = len(points)
    if n < 2:
        return np.ones(n, bool)
    k = min(nb_neighbors, n)
    est = _window_estimate(points, pixel_index, shape, k, radius_px)
    if calib_samples == 0:  # the O(N) estimate alone: fastest, least faithful
        return sor_decide(est, std_ratio)
    origin = np.zeros(3) if camera_origin is None else np.asarray(camera_origin, np.float64)
    rng_m = np.linalg.norm(points - origin, axis=1)
    from selection.kernels import CellGrid, knn_mean

    # exact k-NN by a cell grid whose cells are about the k-th neighbour's distance (1.5x
    # the mean distance for points spread over a surface): one ring of cells mostly suffices,
    # and a search that needs more adds only the next shell (measured: 1.5 x the median
    # estimate beats 0.6 to 2.0 on both frames; a finer grid meets the cap on cells)
    grid = CellGrid(points, max(1.5 * float(np.median(est)), 1e-4))

    def exact(which: NDArray[np.int64]) -> NDArray[np.float64]:
        return knn_mean(grid, points[which], k)

    known = np.full(n, np.nan)
    sample = np.random.default_rng(seed).choice(n, min(calib_samples, n), replace=False)
    known[sample] = exact(sample)
    ratio = known[sample] / np.maximum(est[sample], 1e-12)
    edges = np.unique(np.quantile(rng_m[sample], np.linspace(0.0, 1.0, 9)))
    centres, gains = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (rng_m[sample] >= a) & (rng_m[sample] <= b)
        if sel.any():
            centres.append(float(np.median(rng_m[sample][sel])))
            gains.append(float(np.median(ratio[sel])))
    means = est * (np.interp(rng_m, centres, gains) if centres else 1.0)
    means[sample] = known[sample]
    thr = means.mean() + std_ratio * means.std(ddof=1)
    band = np.flatnonzero((np.abs(means / thr - 1.0) < refine_band) & np.isnan(known))
    if len(band):
        means[band] = exact(band)
    return sor_decide(means, std_ratio)
