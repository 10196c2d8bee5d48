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
   per range bin. Points whose window holds few target points (under ``SPARSE_WINDOW`` k:
   a lone flying pixel's estimate is 0) get exact values;
3. the tail: the points estimated above the threshold set it, through the std (2 % of the
   mug frame's points doubled its std: a window across a depth step holds points of both
   sides, which its RMS counts and the 3-D neighbours do not). A small tail gets exact values;
   a large one a sample of exact values, which rescales the rest and bounds the threshold's
   error; when that bound exceeds half the band, the whole tail gets exact values. With the
   threshold it leaves, the next round takes the estimates now above it, until none is left;
4. the points whose value lies within ``refine_band`` of the threshold, the only ones whose
   decision a small estimation error can flip, get their exact value; the threshold is then
   taken over the mixed values.

Measured on the shared frames (Open3D's decisions as the reference): 99.9 % (mug) and
99.5 % (carpet) identical, where steps 1, 2 and 4 alone gave 99.0 % on the mug. Known
weakness: where a large share of the target's points sit next to a depth step inside the
target mask, estimates just below the threshold but inflated still raise it (a 120 x 160
synthetic frame with 19 % of its points within 9 px of a 25 cm step: 95 %; at 240 x 320, 5 %
of them: 99.4 %).

The exact values come from :func:`selection.kernels.knn_mean`: the points within a ball
sized from the estimate, in a cell grid, grown until it holds k: exact, about 2 us a point.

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
    return np.asarray(np.asarray(d).reshape(len(points), -1).mean(axis=1), np.float64)


def sor_decide(means: NDArray[np.float64], std_ratio: float) -> NDArray[np.bool_]:
    """Open3D's decision from the per-point means: strictly below mean + ratio * sample std."""
    if len(means) < 2:
        return np.ones(len(means), bool)
    thr = float(means.mean() + std_ratio * means.std(ddof=1))
    return (means > 0) & (means < thr)


#: the grid's cell for the exact k-NN, times the median estimate (the balls of the sample
#: span about 1.7 cells, those of the band, near the threshold, several: measured 2 to 3
#: equally fast on both frames; smaller cells cost more to build and to walk)
GRID_CELL_X = 2.5
#: the first ball's radius, times the mean distance it is expected to find
KTH_OVER_MEAN = 1.7
#: points whose window holds fewer than this share of k target points get exact values
#: (none on the shared frames at k = 300; a speckle of flying pixels would)
SPARSE_WINDOW = 0.2
#: a tail (step 3) this small gets exact values throughout; a larger one a sample of this many
TAIL_EXACT_MAX = 1024
TAIL_SAMPLE = 256
#: rounds of the tail (each with the threshold the previous one left)
TAIL_ROUNDS = 6
#: the sampled tail is trusted while the threshold's standard error from it is at most this
#: share of the band (the band then still covers the points near the real threshold)
TAIL_SE_MAX = 0.5
#: the calibration sample's balls are sized from the raw estimate times this (the gains
#: measured on both frames are 0.84 to 0.89 at the median: a ball too small is searched
#: again, exact either way)
SAMPLE_GAIN = 0.9


def _window_estimate(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    k: int,
    radius_px: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(the estimate, the window's point count) per point; see
    :func:`selection.kernels.window_estimate`."""
    from selection.kernels import window_estimate

    h, w = shape
    if len(pixel_index) and (pixel_index.min() < 0 or pixel_index.max() >= h * w):
        raise ValueError(
            f"pixel_index out of the {w}x{h} frame"
        )  # the compiled loop does not check
    return window_estimate(
        np.ascontiguousarray(points, np.float64),
        np.ascontiguousarray(pixel_index, np.int64),
        h,
        w,
        radius_px,
        k,
    )


def sor_image(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    nb_neighbors: int = 300,
    std_ratio: float = 2.0,
    camera_origin: NDArray[np.float64] | None = None,
    radius_px: int = 9,
    refine_band: float = 0.03,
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
    est, count = _window_estimate(points, pixel_index, shape, k, radius_px)
    if calib_samples == 0:  # the O(N) estimate alone: fastest, least faithful
        return sor_decide(est, std_ratio)
    origin = np.zeros(3) if camera_origin is None else np.asarray(camera_origin, np.float64)
    pts = np.ascontiguousarray(points, np.float64)
    from selection.kernels import CellGrid, between, calibrated_means, knn_mean, sor_threshold

    rs = np.random.default_rng(seed)
    sample = rs.choice(n, min(calib_samples, n), replace=False)
    grid = CellGrid(pts, max(GRID_CELL_X * float(np.median(est[sample])), 1e-4))

    def exact(which: NDArray[np.int64], mean_hint: NDArray[np.float64]) -> NDArray[np.float64]:
        # balls sized from the expected mean (see KTH_OVER_MEAN), grown when too small
        return knn_mean(grid, pts[which], k, KTH_OVER_MEAN * mean_hint)

    known = exact(sample, SAMPLE_GAIN * est[sample])
    done = np.zeros(n, bool)
    done[sample] = True
    rng_s = np.linalg.norm(pts[sample] - origin, axis=1)
    centres, gains = _range_gains(rng_s, known / np.maximum(est[sample], 1e-12))
    means = calibrated_means(est, pts, origin, centres, gains)
    means[sample] = known
    # a sparse window says little (an isolated pixel's estimate is 0): exact values
    sparse = between(count, -1.0, SPARSE_WINDOW * k, done)
    if len(sparse):
        means[sparse] = exact(sparse, np.full(len(sparse), float(np.median(known))))
        done[sparse] = True

    # the tail (step 3); its balls are sized from the sample's 90th percentile at most: an
    # estimate across a depth step can be several times the point's real value. Estimates
    # that high also raise the threshold, so the points between the true threshold and the
    # raised one are found only once the tail is known: repeat with the new threshold until
    # no estimate above it is left unchecked
    cap = float(np.quantile(known, 0.9))
    seen = done.copy()  # exact, or part of a tail sampled and rescaled
    sampled = False
    for _ in range(TAIL_ROUNDS):
        thr = sor_threshold(means, std_ratio)
        tail = between(means, thr * (1.0 + refine_band), np.inf, seen)
        if len(tail) == 0:
            break
        seen[tail] = True
        if len(tail) <= TAIL_EXACT_MAX or sampled:
            means[tail] = exact(tail, np.minimum(means[tail], cap))
            done[tail] = True
            continue
        sampled = True
        some = rs.choice(tail, TAIL_SAMPLE, replace=False)
        got = exact(some, np.minimum(means[some], cap))
        rest = tail[~np.isin(tail, some, assume_unique=True)]
        if _tail_rescale(means, rest, some, got, std_ratio, refine_band):
            means[rest] = exact(rest, np.minimum(means[rest], cap))
            done[rest] = True
        means[some] = got
        done[some] = True
    thr = sor_threshold(means, std_ratio)
    band = between(means, thr * (1.0 - refine_band), thr * (1.0 + refine_band), done)
    if len(band):
        means[band] = exact(band, means[band])
    thr = sor_threshold(means, std_ratio)
    return (means > 0) & (means < thr)


def _range_gains(
    rng_m: NDArray[np.float64], ratio: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact / estimate per range bin of the sample (8 bins of equal count): the bins'
    median ranges (ascending) and median ratios."""
    edges = np.unique(np.quantile(rng_m, np.linspace(0.0, 1.0, 9)))
    centres, gains = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (rng_m >= a) & (rng_m <= b)
        if sel.any():
            centres.append(float(np.median(rng_m[sel])))
            gains.append(float(np.median(ratio[sel])))
    return np.asarray(centres, np.float64), np.asarray(gains, np.float64)


def _tail_rescale(
    means: NDArray[np.float64],
    rest: NDArray[np.int64],
    some: NDArray[np.int64],
    got: NDArray[np.float64],
    std_ratio: float,
    band: float,
) -> bool:
    """Rescale the tail's estimates ``means[rest]`` in place by the sample ``some`` of it
    (exact values ``got``): by sqrt of the ratio of sums of squares, so that the tail's sum of
    squares, which sets the std and so the threshold, is a ratio estimate. Return whether the
    threshold's standard error from that sample exceeds ``TAIL_SE_MAX`` of ``band`` (then the
    caller computes the whole tail)."""
    est = means[some]
    c2 = float((got**2).sum() / max((est**2).sum(), 1e-300))
    n = len(means)
    q_tail = float((means[rest] ** 2).sum())
    # the standard error of c2 (a ratio estimator) carried to the threshold through the std
    resid = got**2 - c2 * est**2
    se_c2 = float(np.sqrt(resid.var(ddof=1) / len(some)) / max(float((est**2).mean()), 1e-300))
    mu = means.mean()
    sd = max(float(means.std(ddof=1)), 1e-300)
    se_thr = std_ratio * q_tail * se_c2 / (2.0 * sd * (n - 1))
    if se_thr > TAIL_SE_MAX * band * (mu + std_ratio * sd):
        return True
    means[rest] *= np.sqrt(c2)
    return False
