from __future__ import annotations

import numpy as np
import pytest

from planning.ordering import path_length, tsp, zigzag

pytestmark = pytest.mark.fast


def grid(nx: int, ny: int, spacing: float = 0.07) -> np.ndarray:
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def _row_starts(p: np.ndarray) -> tuple[int, int]:
    """The two ends of :func:`zigzag`'s rows at the median neighbour spacing."""
    from scipy.spatial import cKDTree

    rows = zigzag(p, float(np.median(cKDTree(p).query(p, k=2)[0][:, 1])))
    return int(rows[0]), int(rows[-1])


def turns(p: np.ndarray, o: np.ndarray) -> int:
    """Direction changes of more than 25 degrees along the path."""
    d = np.diff(p[o], axis=0)
    c = (d[1:] * d[:-1]).sum(1) / np.linalg.norm(d[1:], axis=1) / np.linalg.norm(d[:-1], axis=1)
    return int((c < 0.9).sum())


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
    # from the point nearest the start, or from the end of the rows nearer it
    assert o[0] in (int(np.argmin(np.linalg.norm(p, axis=1))), *_row_starts(p))
    ref = reference_path(p, int(o[0]), seconds=2.0)
    assert path_length(p, o) <= 1.03 * path_length(p, ref)


def test_tsp_small_and_grid() -> None:
    assert tsp(np.zeros((0, 3))).tolist() == []
    assert tsp(np.ones((1, 3))).tolist() == [0]
    p = grid(6, 4)
    assert path_length(p, tsp(p)) == pytest.approx(23 * 0.07, rel=1e-6)  # optimal on a grid


def test_tsp_is_deterministic_and_handles_duplicates() -> None:
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 1, (300, 3))
    assert tsp(p, start=np.zeros(3)).tolist() == tsp(p, start=np.zeros(3)).tolist()
    same = np.zeros((40, 3))
    assert sorted(tsp(same).tolist()) == list(range(40))
    line = np.stack([np.linspace(0, 1, 50)[::-1], np.zeros(50), np.zeros(50)], axis=1)
    assert path_length(line, tsp(line, start=np.zeros(3))) == pytest.approx(1.0)


def test_tsp_scales_to_5000_points() -> None:
    """5,000 points are ordered, as well as 200 are. (Its time is not asserted: tests check
    behaviour. 0.3 s on the 2-core VM, against > 590 s for the old O(n^2) 2-opt; a fresh
    clone's loaded CI took 9.9 s once, which a bound of 3 s here had failed.)"""
    p = np.random.default_rng(1).uniform(0, 1, (5000, 3)) * [1.2, 0.6, 0.02]
    o = tsp(p, start=np.zeros(3))
    assert sorted(o.tolist()) == list(range(5000))

    # as good at 5,000 as at 200 points (where it is within 3% of OR-Tools, the test above):
    # its ratio to a lower bound (every node's two nearest neighbours, halved) within 2%
    def over_bound(q: np.ndarray, order: np.ndarray) -> float:
        from scipy.spatial import cKDTree

        d, _ = cKDTree(q).query(q, k=3)
        return path_length(q, order) / float((d[:, 1] + d[:, 2]).sum() / 2)

    small = np.random.default_rng(1).uniform(0, 1, (200, 3)) * [1.2, 0.6, 0.02]
    assert over_bound(p, o) < 1.02 * over_bound(small, tsp(small, start=np.zeros(3)))


def test_tsp_sweeps_a_grid_in_rows_end_to_end() -> None:
    """Issue 17: on the benchmark table's grid (9 x 17 points, 70 mm) from the arm's lamp
    position, the shortest path is also the straightest: 9 rows along the long side (16
    turns), not the meander of short runs that the greedy edges alone leave (57 turns,
    the same length from the nearest point), which made the dose programme re-time it
    three times instead of once."""
    from app.bench import bench_table_points

    p = bench_table_points() + [0.0, 0.0, 0.15]  # the lamp 150 mm above the table
    home = np.array([0.45, 0.13, 0.55])
    o = tsp(p, start=home)
    assert sorted(o.tolist()) == list(range(len(p)))
    assert path_length(p, o) == pytest.approx((len(p) - 1) * 0.07, rel=1e-9)
    assert turns(p, o) == 2 * (9 - 1)
    steps = np.abs(np.diff(p[o], axis=0))
    assert (steps[:, 1] > 1e-9).sum() == 9 * 16  # the long moves run along y, the long side


@pytest.mark.parametrize("jitter_mm", [0.5, 1.0])
def test_tsp_prefers_straight_runs_on_a_jittered_grid(jitter_mm: float) -> None:
    """A 30 mm grid of points as perception's voxels give them (each a millimetre or so
    off its cell's centre): the length alone buys 1% by a meander of 90-degree turns; the
    turn term sweeps rows instead (measured: a third of the turns or fewer)."""
    x, y = np.meshgrid(np.arange(30) * 0.03, np.arange(18) * 0.03)
    p = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    p += np.random.default_rng(3).normal(0, jitter_mm / 1e3, p.shape) * [1, 1, 0]
    o = tsp(p, start=np.array([-0.1, -0.1, 0.3]))
    o_len = tsp(p, start=np.array([-0.1, -0.1, 0.3]), turn_weight=0.0)
    assert sorted(o.tolist()) == list(range(len(p)))
    assert path_length(p, o) <= 1.02 * path_length(p, o_len)
    assert turns(p, o) < 0.5 * turns(p, o_len)


def test_tsp_starts_near_start_and_two_points() -> None:
    p = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert tsp(p, start=np.array([0.9, 0.0, 0.0])).tolist() == [1, 0]
    assert tsp(p, start=np.array([0.1, 0.0, 0.0])).tolist() == [0, 1]
    rng = np.random.default_rng(5)
    q = rng.uniform(0, 1, (80, 3)) * [1, 1, 0]
    far = np.array([3.0, 3.0, 0.0])  # far away: the first point is the nearest or a row end
    o = tsp(q, start=far)
    assert o[0] in (int(np.argmin(np.linalg.norm(q - far, axis=1))), *_row_starts(q))
