"""The compiled TSP moves (planning.tsp_kernel): every move's cost change evaluated from the
few edges and turns it touches is the change of the whole path's cost."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from planning.tsp_kernel import local_search, path_cost, perturbed_search

pytestmark = pytest.mark.fast


def _case(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 60))
    p = rng.uniform(0, 1, (n, 3)) * [1.0, 1.0, float(rng.choice([0.0, 0.1]))]
    if seed % 3 == 0:  # on a coarse lattice: ties, collinear runs and duplicate points
        p = np.round(p * 4) / 4
    k = min(8, n - 1)
    _, idx = cKDTree(p).query(p, k=k + 1)
    return p, np.ascontiguousarray(idx[:, 1:], np.int64)


@pytest.mark.parametrize("turn", [0.0, 0.02, 0.3])
def test_local_search_reports_the_cost_it_removed(turn: float) -> None:
    """2-opt and Or-opt with the turn term: the sum of the moves' evaluated gains is the
    drop of path_cost recomputed from scratch; the first node stays."""
    for seed in range(60):
        p, nbr = _case(seed)
        n = len(p)
        order = np.random.default_rng(seed).permutation(n).astype(np.int64)
        first = int(order[0])
        before = path_cost(p, order, turn)
        gain = local_search(p, nbr, order, np.arange(n, dtype=np.int64), 100 * n, turn)
        assert sorted(order.tolist()) == list(range(n)) and order[0] == first
        assert before - path_cost(p, order, turn) == pytest.approx(gain, abs=1e-9)
        assert gain >= 0.0


def test_path_cost_is_length_plus_turns() -> None:
    line = np.stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)], axis=1)
    straight = np.arange(5, dtype=np.int64)
    assert path_cost(line, straight, 0.5) == pytest.approx(1.0)  # no turn on a line
    back = np.array([0, 2, 1, 3, 4], np.int64)  # 0 -> 0.5 -> 0.25 -> 0.75 -> 1: two U-turns
    assert path_cost(line, back, 0.0) == pytest.approx(1.5)
    assert path_cost(line, back, 0.5) == pytest.approx(1.5 + 2 * 0.5 * 2.0)  # 1 - cos(pi) = 2


@pytest.mark.parametrize("turn", [0.0, 0.05])
def test_a_kick_is_kept_only_when_it_lowers_the_cost(turn: float) -> None:
    """One double bridge at a time (its cost change evaluated from its three edges): the
    path never gets dearer, and some kicks are kept."""
    kept = 0
    for seed in range(30):
        p, nbr = _case(3 * seed + 1)
        n = len(p)
        if n < 8:
            continue
        order = np.arange(n, dtype=np.int64)
        local_search(p, nbr, order, np.arange(n, dtype=np.int64), 100 * n, turn)
        for kick in range(20):
            c0 = path_cost(p, order, turn)
            order = perturbed_search(p, nbr, order, 1, 10, 100 * seed + kick, 100 * n, turn, 10)
            assert sorted(order.tolist()) == list(range(n))
            c1 = path_cost(p, order, turn)
            assert c1 <= c0 + 1e-9
            kept += c1 < c0 - 1e-9
    assert kept > 0


def test_the_search_stops_after_a_stall() -> None:
    """``stall`` kicks in a row with no gain end the search: with a stall of 0 nothing
    changes, whatever the budget."""
    p, nbr = _case(7)
    n = len(p)
    order = np.arange(n, dtype=np.int64)
    out = perturbed_search(p, nbr, order, 10_000, 10, 0, 100 * n, 0.05, 0)
    assert out.tolist() == order.tolist()
