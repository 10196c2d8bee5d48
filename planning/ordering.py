"""Visiting order of the lamp poses: boustrophedon (zigzag) or a travelling-salesman path.

Travel cost: the Euclidean distance between lamp positions (tool travel). Strokes are flown
with the lamp's speed along the surface capped (dose, ``max_lamp_speed_m_s``), so the time
over the target grows with tool path length; joint travel would depend on IK choices (the
free rotation about the lamp's axis, the arm configuration) that are made only after the
order is fixed. The path is open: it starts at the pose nearest ``start`` (the arm's
position before the first stroke) and ends wherever is cheapest.

The TSP heuristic is uvd's own and scales to thousands of poses: a greedy-edge construction
over k-d tree neighbours (O(n log n)), 2-opt and Or-opt over neighbour lists with don't-look
bits, then iterated local search (random double bridges) under a work budget; the loops are
compiled (:mod:`planning.tsp_kernel`). It is measured against a near-optimal reference
(OR-Tools' guided local search) in the tests and in ``uvd bench planning``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def path_length(points: NDArray[np.float64], order: NDArray[np.int64]) -> float:
    """Length of the open path visiting ``points[order]``."""
    if len(order) < 2:
        return 0.0
    p = points[order]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def zigzag(
    points: NDArray[np.float64], row_spacing_m: float, start: NDArray[np.float64] | None = None
) -> NDArray[np.int64]:
    """Boustrophedon rows along the surface's main axis, ``row_spacing_m`` apart.

    The main axis is the direction of largest spread of the points (PCA); rows are bins
    across it, swept in alternating directions, starting from the end nearer ``start``.
    """
    n = len(points)
    if n <= 1:
        return np.arange(n, dtype=np.int64)
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    u, v = c @ vt[0], c @ vt[1]
    rows = np.floor((v - v.min()) / row_spacing_m + 0.5).astype(np.int64)
    order: list[int] = []
    forward = True
    for r in np.unique(rows):
        idx = np.flatnonzero(rows == r)
        idx = idx[np.argsort(u[idx] if forward else -u[idx], kind="stable")]
        order.extend(idx.tolist())
        forward = not forward
    out = np.asarray(order, np.int64)
    if start is not None and np.linalg.norm(points[out[-1]] - start) < np.linalg.norm(
        points[out[0]] - start
    ):
        out = out[::-1].copy()
    return out


#: Neighbours per node that moves look at (the k-d tree's k).
NEIGHBOURS = 10
#: Iterated local search: double-bridge kicks per run, within this many nodes of each other.
KICK_SPAN = 50


def kicks_for(n: int) -> int:
    """The search budget: random kicks (each a local search from 8 nodes). Counted in work,
    not seconds, so a plan is the same on a quiet machine and a loaded one (planning has no
    clocks): about 3,000 kicks at 200 points, fewer per node for larger paths, so that the
    whole search stays about linear in n (measured in docs/benchmarks.md)."""
    return int(min(20 * n, 3000 + n))


#: The cost of a turn, in median neighbour spacings per unit of 1 - cos (a right angle: 1).
TURN_WEIGHT = 0.05
#: The cost of a metre from ``start`` to the first point, in metres of path: the approach is
#: flown with the lamp off at travel speed, about ten times a dose sweep's.
START_WEIGHT = 0.1


def stall_for(n: int) -> int:
    """Kicks in a row without a gain after which the search ends (counted, not timed): at
    200 points the gains stop after a few hundred kicks (measured in docs/benchmarks.md),
    and a larger path has more places for a kick to land."""
    return 300 + n // 10


def tsp(
    points: NDArray[np.float64],
    start: NDArray[np.float64] | None = None,
    kicks: int | None = None,
    seed: int = 0,
    turn_weight: float | None = None,
    stall: int | None = None,
) -> NDArray[np.int64]:
    """An open travelling-salesman path over ``points``, from the point nearest ``start``
    or from the end of the boustrophedon rows nearer it, whichever path is cheaper.

    Two constructions, each taken to a local optimum by 2-opt and Or-opt with neighbour
    lists and don't-look bits: greedy edge matching over the ``NEIGHBOURS`` nearest
    neighbours from a k-d tree, from the point nearest ``start`` (O(n log n); the better
    start on scattered points), and the rows of :func:`zigzag` at the median neighbour
    spacing (O(n log n); on a grid, rows swept end to end where greedy edges leave a meander
    of short runs). The cheaper goes on to iterated local search (``kicks`` double bridges,
    default :func:`kicks_for`, ending after ``stall`` kicks in a row that gained nothing,
    default :func:`stall_for`). The cost: the length, plus ``turn_weight`` (default
    ``TURN_WEIGHT``) median neighbour spacings per unit of 1 - cos at each turn (of two paths
    about as long, the straighter: the lamp slows at every corner, so a meander takes longer
    to dose and leaves the dose programme more to correct; measured in docs/benchmarks.md),
    plus ``START_WEIGHT`` times the distance from ``start`` to the first point (flown with
    the lamp off, faster than a sweep). Deterministic for a given ``seed``. Memory O(n k)."""
    from scipy.spatial import cKDTree

    from planning.tsp_kernel import greedy_path, local_search, path_cost, perturbed_search

    pts = np.ascontiguousarray(points, np.float64)
    n = len(pts)
    home = None if start is None else np.asarray(start, np.float64).reshape(3)
    first = 0 if home is None or n == 0 else int(np.argmin(np.linalg.norm(pts - home, axis=1)))
    if n <= 2:
        return np.roll(np.arange(n, dtype=np.int64), -first)
    k = min(NEIGHBOURS, n - 1)
    tree = cKDTree(pts)
    dist, idx = tree.query(pts, k=k + 1)
    nbr = np.ascontiguousarray(idx[:, 1:], np.int64)
    spacing = float(np.median(dist[:, 1]))
    w = TURN_WEIGHT if turn_weight is None else float(turn_weight)
    turn = w * spacing
    a = np.repeat(np.arange(n, dtype=np.int64), k)
    b = nbr.ravel()
    keep = a < b
    d = dist[:, 1:].ravel()[keep]
    a, b = a[keep], b[keep]
    srt = np.argsort(d, kind="stable")
    everyone = np.arange(n, dtype=np.int64)
    starts = [greedy_path(pts, a[srt], b[srt], first)]
    if spacing > 0:
        starts.append(zigzag(pts, spacing, start=home))
    best, best_cost = starts[0], np.inf
    for order in starts:
        order = np.ascontiguousarray(order, np.int64)
        local_search(pts, nbr, order, everyone, 100 * n, turn)
        c = path_cost(pts, order, turn)
        if home is not None:
            c += START_WEIGHT * float(np.linalg.norm(pts[order[0]] - home))
        if c < best_cost - 1e-12:
            best, best_cost = order, c
    budget = kicks_for(n) if kicks is None else int(kicks)
    if budget > 0 and n >= 8:
        st = stall_for(n) if stall is None else int(stall)
        best = perturbed_search(pts, nbr, best, budget, KICK_SPAN, seed, 100 * n, turn, st)
    return np.asarray(best, np.int64)
