from __future__ import annotations

import numpy as np
import pytest

from planning.ordering import path_length, tsp, zigzag

pytestmark = pytest.mark.fast


def grid(nx: int, ny: int, spacing: float = 0.07) -> np.ndarray:
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def test_zigzag_sweeps_rows_along_the_long_axis() -> None:
    p = grid(12, 5)
    o = zigzag(p, 0.07)
    assert sorted(o.tolist()) == list(range(len(p)))
    assert path_length(p, o) == pytest.approx((12 * 5 - 1) * 0.07)  # every step one spacing
    steps = np.abs(np.diff(p[o], axis=0))
    assert (steps[:, 0] > 0).sum() == 5 * 11  # long moves run along x, the main axis


def test_zigzag_starts_near_start() -> None:
    p = grid(6, 3)
    far = p[np.argmax(p[:, 0] + p[:, 1])] + 0.01
    o = zigzag(p, 0.07, start=far)
    assert np.linalg.norm(p[o[0]] - far) < np.linalg.norm(p[o[-1]] - far)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tsp_within_3_percent_of_a_near_optimal_reference_at_200_points(seed: int) -> None:
    from app.tsp_reference import reference_path

    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 1, (200, 3)) * [1.2, 0.6, 0.02]
    o = tsp(p, start=np.zeros(3))
    assert sorted(o.tolist()) == list(range(200))
    assert o[0] == int(np.argmin(np.linalg.norm(p, axis=1)))
    ref = reference_path(p, int(o[0]), seconds=2.0)
    assert path_length(p, o) <= 1.03 * path_length(p, ref)


def test_tsp_small_and_grid() -> None:
    assert tsp(np.zeros((0, 3))).tolist() == []
    assert tsp(np.ones((1, 3))).tolist() == [0]
    p = grid(6, 4)
    assert path_length(p, tsp(p)) == pytest.approx(23 * 0.07, rel=1e-6)  # optimal on a grid
