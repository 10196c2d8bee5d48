"""The compiled loops of selection against plain, obviously correct computations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from selection.kernels import (
    CellGrid,
    any_within,
    between,
    bounds,
    calibrated_means,
    finite_within,
    knn_mean,
    percentile_every,
    pixel_lut,
    sor_threshold,
    take_within,
    voxel_winners,
    voxel_winners_masked,
    window_estimate,
    window_sums,
)

pytestmark = pytest.mark.fast


def _clouds(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # a noisy surface plus a few far, isolated points (the ones that need many rings)
    p = np.c_[rng.uniform(0, 0.5, (n, 2)), rng.normal(0, 0.003, n)]
    p[: max(1, n // 50)] += rng.uniform(-0.5, 0.5, (max(1, n // 50), 3))
    return p


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 1500), st.integers(1, 60), st.floats(0.002, 0.2))
def test_knn_mean_is_exact(seed: int, n: int, k: int, cell: float) -> None:
    p = _clouds(seed, n)
    k = min(k, n)
    q = p[np.random.default_rng(seed + 1).choice(n, min(n, 50), replace=False)]
    d, _ = cKDTree(p).query(q, k=k)
    expected = np.asarray(d).reshape(len(q), -1).mean(axis=1)
    got = knn_mean(CellGrid(p, cell), q, k)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 1500), st.integers(1, 300), st.floats(0.002, 0.2))
def test_knn_mean_is_exact_whatever_the_first_ball(seed: int, n: int, k: int, cell: float) -> None:
    # the first ball's radius is only a hint: far too small, far too large, zero or NaN,
    # the answer is the same (the ball grows until it holds k points)
    p = _clouds(seed, n)
    k = min(k, n)
    rng = np.random.default_rng(seed + 3)
    q = np.r_[p[rng.choice(n, min(n, 40), replace=False)], rng.uniform(-1, 1.5, (10, 3))]
    d, _ = cKDTree(p).query(q, k=k)
    expected = np.asarray(d).reshape(len(q), -1).mean(axis=1)
    hint = 10.0 ** rng.uniform(-6, 1, len(q))
    hint[:3] = [0.0, np.nan, np.inf]
    got = knn_mean(CellGrid(p, cell), q, k, hint)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 800), st.floats(0.005, 0.3), st.floats(0.01, 0.5))
def test_any_within_is_exact(seed: int, n: int, dist: float, cell_frac: float) -> None:
    obstacles = _clouds(seed, n)
    q = np.random.default_rng(seed + 2).uniform(-0.6, 1.1, (200, 3)) * [1, 1, 0.2]
    d, _ = cKDTree(obstacles).query(q, k=1)
    got = any_within(CellGrid(obstacles, dist * cell_frac), q, dist)
    assert np.array_equal(got, d < dist)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3000), st.floats(0.005, 0.2))
def test_voxel_winners_are_the_points_nearest_each_centroid(seed: int, n: int, v: float) -> None:
    p = _clouds(seed, n)
    lo = p.min(axis=0) - 0.001
    win = voxel_winners(p, lo, v)
    cell = np.floor((p - lo) / v).astype(np.int64)
    _, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.ravel()
    assert len(win) == inv.max() + 1 and np.all(np.diff(win) > 0)
    for i in win[:50]:
        members = np.flatnonzero(inv == inv[i])
        c = p[members].mean(axis=0)
        d = ((p[members] - c) ** 2).sum(axis=1)
        # the nearest (an exact tie, such as two points of a voxel, may go either way by rounding)
        assert d[members == i][0] <= d.min() * (1 + 1e-9) + 1e-18


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 3000), st.floats(0.005, 0.2), st.floats(0.0, 1.0))
def test_masked_voxel_winners_are_those_of_the_masked_points(
    seed: int, n: int, v: float, share: float
) -> None:
    p = _clouds(seed, n)
    mask = np.random.default_rng(seed).uniform(size=n) < share
    lo = p.min(axis=0) - 0.001
    got = voxel_winners_masked(p, mask, lo, v)
    sub = np.flatnonzero(mask)
    assert np.array_equal(got, sub[voxel_winners(p[sub], lo, v)])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 5000), st.integers(1, 7), st.floats(0.0, 100.0))
def test_percentile_every_is_numpys(seed: int, n: int, step: int, q: float) -> None:
    p = np.random.default_rng(seed).normal(size=(n, 3))
    p[: n // 3] = np.round(p[: n // 3], 1)  # ties
    np.testing.assert_allclose(
        percentile_every(p, step, q), np.percentile(p[::step], q, axis=0), rtol=0, atol=1e-12
    )


def test_calibration_threshold_and_selection_kernels_match_numpy() -> None:
    rng = np.random.default_rng(5)
    est = rng.uniform(0.001, 0.05, 5000)
    pts = rng.normal(0, 1, (5000, 3))
    origin = np.array([0.1, -0.2, 0.3])
    centres = np.array([0.5, 1.0, 1.0, 1.7, 2.5])  # ascending, one repeated
    gains = np.array([0.8, 0.9, 0.95, 1.1, 1.0])
    rng_m = np.linalg.norm(pts - origin, axis=1)
    np.testing.assert_allclose(
        calibrated_means(est, pts, origin, centres, gains),
        est * np.interp(rng_m, centres, gains),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        sor_threshold(est, 2.0), est.mean() + 2.0 * est.std(ddof=1), rtol=1e-12
    )
    skip = rng.uniform(size=5000) < 0.3
    assert np.array_equal(
        between(est, 0.01, 0.02, skip), np.flatnonzero((est > 0.01) & (est < 0.02) & ~skip)
    )
    pix = rng.choice(100 * 80, 5000, replace=False)
    lut = pixel_lut(pix, ~skip, 100 * 80)
    assert np.array_equal(np.flatnonzero(lut >= 0), np.sort(pix[~skip]))
    assert np.array_equal(lut[pix[~skip]], np.flatnonzero(~skip))


def test_take_within_is_finite_within_and_a_gather() -> None:
    rng = np.random.default_rng(6)
    p = rng.uniform(-2, 2, (3000, 3))
    p[::17, 1] = np.nan
    pix = rng.permutation(3000) * 3
    idx, pts, got_pix = take_within(p, pix, np.array([0.2, 0.0, 0.1]), 1.5)
    want = finite_within(p, np.array([0.2, 0.0, 0.1]), 1.5)
    assert (
        np.array_equal(idx, want)
        and np.array_equal(pts, p[want])
        and np.array_equal(got_pix, pix[want])
    )


def test_window_estimate_is_the_rms_of_the_window_scaled() -> None:
    rng = np.random.default_rng(0)
    h, w, r, k = 30, 40, 3, 50
    pix = np.sort(rng.choice(h * w, 700, replace=False))
    p = rng.normal(size=(700, 3))
    est, cnt = window_estimate(p, pix, h, w, r, k)
    v, u = np.divmod(pix, w)
    for i in range(0, 700, 29):
        inside = (np.abs(v - v[i]) <= r) & (np.abs(u - u[i]) <= r)
        rms = np.sqrt(((p[inside] - p[i]) ** 2).sum(axis=1).mean())
        assert cnt[i] == inside.sum()
        assert est[i] == pytest.approx(rms * np.sqrt(k / inside.sum()), rel=1e-9)


@pytest.mark.slow  # two fresh Python processes
def test_kernels_load_from_the_disk_cache_in_a_fresh_process(tmp_path: Path) -> None:
    # numba 0.68.1 once crashed loading from its cache a serial kernel that calls a parallel
    # one: run the selection kernels in two fresh processes (the first may compile and
    # store, the second loads what was stored) and compare what they print
    import subprocess
    import sys

    script = tmp_path / "k.py"
    script.write_text(
        "import numpy as np\n"
        "from selection.config import SelectionConfig\n"
        "from selection.kernels import CellGrid, any_within, knn_mean, voxel_winners, window_sums\n"
        "from selection.pipeline import CloudIn, select_cleaning_points\n"
        "rng = np.random.default_rng(0)\n"
        "h, w = 60, 80\n"
        "v, u = np.mgrid[0:h, 0:w]\n"
        "z = 1.0 + rng.normal(0, 0.002, (h, w))\n"
        "p = np.stack([(u - 40) / 80 * z, (v - 30) / 80 * z, z], -1).reshape(-1, 3)\n"
        "pix = np.arange(h * w)\n"
        # window_sums first: it crashed when it came first
        "ws = round(float(window_sums(p, pix, h, w, 2)[0].sum()), 6)\n"
        "vw = len(voxel_winners(p, p.min(axis=0), 0.05))\n"
        "left = pix % w < 60\n"
        "t, nt = CloudIn(p[left], pix[left]), CloudIn(p[~left], pix[~left])\n"
        "cfg = SelectionConfig(max_reach_m=3.0, voxel_target_m=0.05, sor_nb_neighbors=50)\n"
        "s = select_cleaning_points(t, nt, (h, w), np.zeros(3), 80.0, cfg)\n"
        "g = CellGrid(p, 0.02)\n"
        "print(ws, vw, len(s.points), round(float(knn_mean(g, p[:50], 30).sum()), 9),\n"
        "      int(any_within(g, p[:50] + 0.01, 0.02).sum()))\n"
    )
    runs = [
        subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
        for _ in range(2)
    ]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    assert runs[0].stdout == runs[1].stdout and runs[0].stdout.strip()


def test_window_sums_are_the_sums_over_each_window() -> None:
    rng = np.random.default_rng(0)
    h, w, r = 30, 40, 3
    pix = np.sort(rng.choice(h * w, 700, replace=False))
    p = rng.normal(size=(700, 3))
    sums, cnt = window_sums(p, pix, h, w, r)
    v, u = np.divmod(pix, w)
    for i in range(0, 700, 37):
        inside = (np.abs(v - v[i]) <= r) & (np.abs(u - u[i]) <= r)
        q = p[inside]
        np.testing.assert_allclose(sums[i], [*q.sum(axis=0), (q * q).sum()], atol=1e-9)
        assert cnt[i] == inside.sum()


def test_finite_within_and_bounds() -> None:
    p = np.array([[0.0, 0, 1], [np.nan, 0, 0], [2.0, 0, 0], [0.5, 0.5, 0.5], [np.inf, 0, 0]])
    assert finite_within(p, np.zeros(3), 1.0).tolist() == [0, 3]
    lo, hi = bounds(p[[0, 2, 3]])
    assert lo.tolist() == [0, 0, 0] and hi.tolist() == [2, 0.5, 1]


def test_pixel_indices_outside_the_frame_are_an_error_not_a_crash() -> None:
    import pytest

    from selection.config import SelectionConfig
    from selection.pipeline import CloudIn, select_cleaning_points
    from uvd.errors import SelectionError

    p = np.random.default_rng(0).uniform(0.5, 0.6, (50, 3))
    bad = CloudIn(p, np.arange(50) + 10_000)
    with pytest.raises(SelectionError, match="pixel_index out of the 100x100 frame"):
        select_cleaning_points(
            bad,
            CloudIn(p[:0], np.zeros(0, np.int64)),
            (100, 100),
            np.zeros(3),
            100.0,
            SelectionConfig(),
        )
