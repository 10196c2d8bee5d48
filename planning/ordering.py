"""Visiting order of the lamp poses: boustrophedon (zigzag) or a travelling-salesman path.

Travel cost: the Euclidean distance between lamp positions (tool travel). Strokes are flown
with the lamp's speed along the surface capped (dose, ``max_lamp_speed_m_s``), so the time
over the target grows with tool path length; joint travel would depend on IK choices (the
free rotation about the lamp's axis, the arm configuration) that are made only after the
order is fixed. The path is open: it starts at the pose nearest ``start`` (the arm's
position before the first stroke) and ends wherever is cheapest.

The TSP heuristic is uvd's own (nearest neighbour, then 2-opt and Or-opt to a local
optimum), vectorised with numpy over all move pairs at once: it needs no compiled solver and
is measured against a near-optimal reference (OR-Tools' guided local search) in the tests
and in ``uvd bench planning``.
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


def _nearest_neighbour(d: NDArray[np.float64], first: int) -> NDArray[np.int64]:
    n = len(d)
    seen = np.zeros(n, bool)
    order = np.empty(n, np.int64)
    cur = first
    for k in range(n):
        order[k] = cur
        seen[cur] = True
        if k < n - 1:
            row = np.where(seen, np.inf, d[cur])
            cur = int(np.argmin(row))
    return order


def _two_opt(
    d: NDArray[np.float64], order: NDArray[np.int64], max_rounds: int
) -> NDArray[np.int64]:
    """Best-improvement 2-opt on an open path whose first node stays first."""
    n = len(order)
    for _ in range(max_rounds):
        p = d[np.ix_(order, order)]
        # reverse order[i+1 .. j], 0 <= i < j <= n-1: edges (i,i+1),(j,j+1) -> (i,j),(i+1,j+1)
        i = np.arange(n - 1)
        nxt = np.append(p[i, i + 1], 0.0)  # length of edge k -> k+1 (0 past the end)
        gain = p[:-1, :] - nxt[:-1, None]  # d(i, j) - d(i, i+1), shape (n-1, n)
        tail = np.zeros((n - 1, n))
        tail[:, :-1] = p[1:, 1:] - nxt[None, :-1]  # d(i+1, j+1) - d(j, j+1)
        delta = gain + tail
        delta[np.tril_indices(n - 1, 0, n)] = 0.0  # only j > i
        k = int(np.argmin(delta))
        bi, bj = divmod(k, n)
        if delta[bi, bj] > -1e-12:
            break
        order[bi + 1 : bj + 1] = order[bi + 1 : bj + 1][::-1].copy()
    return order


def _or_opt(d: NDArray[np.float64], order: NDArray[np.int64], max_rounds: int) -> NDArray[np.int64]:
    """Move a run of 1 to 3 nodes (either way round) between two others, best first."""
    n = len(order)
    for _ in range(max_rounds):
        best = (0.0, -1, -1, -1, False)
        p = d[np.ix_(order, order)]
        for seg in (1, 2, 3):
            if n < seg + 2:
                break
            s = np.arange(1, n - seg + 1)  # the run order[s : s+seg]; the first node stays
            e = s + seg - 1
            prev = s - 1
            nxt = e + 1  # may be n (run at the end)
            has_next = nxt < n
            nxt_c = np.minimum(nxt, n - 1)
            removed = (
                p[prev, s]
                + np.where(has_next, p[e, nxt_c], 0.0)
                - np.where(has_next, p[prev, nxt_c], 0.0)
            )
            # insert between t and t+1 (t+1 may be n: append at the end)
            t = np.arange(n)
            tn = np.minimum(t + 1, n - 1)
            t_has = (t + 1) < n
            old = np.where(t_has, p[t, tn], 0.0)  # (n,)
            fwd = (
                p[t[None, :], s[:, None]]
                + np.where(t_has[None, :], p[e[:, None], tn[None, :]], 0.0)
                - old[None, :]
            )
            rev = (
                p[t[None, :], e[:, None]]
                + np.where(t_has[None, :], p[s[:, None], tn[None, :]], 0.0)
                - old[None, :]
            )
            bad = (t[None, :] >= prev[:, None]) & (
                t[None, :] <= e[:, None]
            )  # inside or next to the run
            fwd[bad] = np.inf
            rev[bad] = np.inf
            for arr, flip in ((fwd, False), (rev, True)):
                delta = arr - removed[:, None]
                k = int(np.argmin(delta))
                a, b = divmod(k, n)
                if delta[a, b] < best[0] - 1e-12:
                    best = (float(delta[a, b]), int(s[a]), seg, int(t[b]), flip)
        if best[1] < 0:
            break
        _, s0, seg, t0, flip = best
        run = order[s0 : s0 + seg].copy()
        if flip:
            run = run[::-1]
        rest = np.concatenate([order[:s0], order[s0 + seg :]])
        pos = t0 + 1 if t0 < s0 else t0 + 1 - seg
        order = np.concatenate([rest[:pos], run, rest[pos:]])
    return order


def tsp(
    points: NDArray[np.float64], start: NDArray[np.float64] | None = None, max_rounds: int = 10_000
) -> NDArray[np.int64]:
    """An open travelling-salesman path over ``points`` from the one nearest ``start``."""
    n = len(points)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    first = 0 if start is None else int(np.argmin(np.linalg.norm(points - start, axis=1)))
    order = _nearest_neighbour(d, first)
    while True:
        before = path_length(points, order)
        order = _two_opt(d, order, max_rounds)
        order = _or_opt(d, order, max_rounds)
        if path_length(points, order) > before - 1e-9:
            return order
