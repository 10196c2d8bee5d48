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


def tsp(
    points: NDArray[np.float64],
    start: NDArray[np.float64] | None = None,
    kicks: int | None = None,
    seed: int = 0,
) -> NDArray[np.int64]:
    """An open travelling-salesman path over ``points`` from the one nearest ``start``.

    O(n log n) construction (greedy edge matching over the ``NEIGHBOURS`` nearest
    neighbours from a k-d tree), then 2-opt and Or-opt with neighbour lists and don't-look
    bits, then iterated local search (``kicks`` double bridges, default :func:`kicks_for`).
    Deterministic for a given ``seed``. Memory O(n k)."""
    from scipy.spatial import cKDTree

    from planning.tsp_kernel import greedy_path, local_search, perturbed_search

    pts = np.ascontiguousarray(points, np.float64)
    n = len(pts)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    first = 0 if start is None else int(np.argmin(np.linalg.norm(pts - start, axis=1)))
    k = min(NEIGHBOURS, n - 1)
    tree = cKDTree(pts)
    dist, idx = tree.query(pts, k=k + 1)
    nbr = np.ascontiguousarray(idx[:, 1:], np.int64)
    a = np.repeat(np.arange(n, dtype=np.int64), k)
    b = nbr.ravel()
    keep = a < b
    d = dist[:, 1:].ravel()[keep]
    a, b = a[keep], b[keep]
    srt = np.argsort(d, kind="stable")
    order = greedy_path(pts, a[srt], b[srt], first)
    local_search(pts, nbr, order, np.arange(n, dtype=np.int64), 100 * n)
    budget = kicks_for(n) if kicks is None else int(kicks)
    if budget > 0 and n >= 8:
        order = perturbed_search(pts, nbr, order, budget, KICK_SPAN, seed, 100 * n)
    return np.asarray(order, np.int64)
