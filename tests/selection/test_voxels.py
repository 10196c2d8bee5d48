"""Reach, voxel and buffer rules checked by brute force on random clouds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from selection.voxels import outside_buffer, voxel_nearest_to_centroid, within_reach

pytestmark = pytest.mark.fast


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 400), voxel=st.floats(0.01, 0.3))
def test_voxel_points_are_real_and_nearest_to_centroid(seed: int, n: int, voxel: float) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (n, 3))
    idx = voxel_nearest_to_centroid(pts, voxel)
    lo = np.percentile(pts, 0.5, axis=0) - voxel / 2  # the documented grid corner
    cell = np.floor((pts - lo) / voxel).astype(np.int64)
    cells = {tuple(c) for c in cell}
    assert len(idx) == len(cells) == len({tuple(cell[i]) for i in idx})  # one per occupied voxel
    for i in idx:
        members = np.flatnonzero((cell == cell[i]).all(axis=1))
        c = pts[members].mean(axis=0)
        d = np.linalg.norm(pts[members] - c, axis=1)
        assert np.linalg.norm(pts[i] - c) <= d.min() + 1e-12


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), buffer=st.floats(0.005, 0.2))
def test_buffer_removes_exactly_the_near_candidates(seed: int, buffer: float) -> None:
    rng = np.random.default_rng(seed)
    cand, obst = rng.uniform(0, 1, (200, 3)), rng.uniform(0, 1, (50, 3))
    keep = outside_buffer(cand, obst, buffer)
    dmin = np.linalg.norm(cand[:, None] - obst[None], axis=2).min(axis=1)
    assert np.array_equal(keep, np.flatnonzero(dmin >= buffer))


def test_reach_and_degenerate_inputs() -> None:
    pts = np.array([[0.0, 0, 1.0], [0, 0, 1.31], [np.nan, 0, 0], [1.3, 0, 0]])
    assert within_reach(pts, 1.3).tolist() == [0, 3]
    assert within_reach(pts, 1.3, origin=np.array([0, 0, 1.0])).tolist() == [0, 1]
    assert voxel_nearest_to_centroid(np.zeros((0, 3)), 0.07).shape == (0,)
    assert outside_buffer(np.zeros((0, 3)), np.ones((3, 3)), 0.07).shape == (0,)
    assert outside_buffer(np.ones((2, 3)), np.zeros((0, 3)), 0.07).tolist() == [0, 1]
