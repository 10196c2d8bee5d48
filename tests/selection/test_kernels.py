"""The compiled loops of selection against plain, obviously correct computations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from selection.kernels import CellGrid, any_within, bounds, finite_within, knn_mean, voxel_winners, window_sums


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


def test_window_sums_match_a_direct_sum() -> None:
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
        select_cleaning_points(bad, CloudIn(p[:0], np.zeros(0, np.int64)), (100, 100), np.zeros(3), 100.0, SelectionConfig())
