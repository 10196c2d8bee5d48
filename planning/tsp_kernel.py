"""The compiled loops of the open-path TSP heuristic (numba), used by :mod:`planning.ordering`.

An open path is an array ``order`` (node ids; ``order[0]`` is fixed: the start) with
``pos[order[k]] == k``. Every move looks only at the ``k`` nearest neighbours of a node
(``nbr``, from a k-d tree), so one pass costs O(n k) evaluations; a move's array update
costs the length of the segment it shifts or reverses.

The cost of a path is its length plus ``turn`` (m) times ``1 - cos`` of the angle at each
interior node (0 straight on, 1 at a right angle, 2 turning back): of two paths equally
long, the straighter one (on a grid: rows swept end to end, not a meander of short runs;
a corner is where the lamp slows and the dose programme's pace model is least exact). A
move changes only the turns at the ends of the edges it swaps (a reversed run keeps its
angles), so its turn term is evaluated on those few nodes, and only when its length gain
is within the largest turn change of an improvement (near ties: rare off a grid).

- :func:`greedy_path`: greedy edge matching over the neighbour edges (shortest first, no
  node of degree 3, no cycle, the start an end), the fragments joined end to nearest end.
- :func:`local_search`: 2-opt and Or-opt (runs of 1 to 3 nodes, either way round) with
  don't-look bits, to a local optimum.
- :func:`perturbed_search`: iterated local search: a random double bridge on a stretch of
  the path, local search from its ends, kept if cheaper; ``kicks`` times (seeded), or
  until ``stall`` kicks in a row gained nothing.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvd.jit import njit  # (first: numba's cache folder and threading layer)

EPS = 1e-10


@njit(cache=True, nogil=True)
def _dist(p: NDArray[np.float64], a: int, b: int) -> float:
    dx, dy, dz = p[a, 0] - p[b, 0], p[a, 1] - p[b, 1], p[a, 2] - p[b, 2]
    return float(np.sqrt(dx * dx + dy * dy + dz * dz))


@njit(cache=True, nogil=True)
def _find(parent: NDArray[np.int64], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True, nogil=True)
def _turn(p: NDArray[np.float64], a: int, b: int, c: int, turn: float) -> float:
    """``turn`` times 1 - cos of the angle at ``b`` between (a, b) and (b, c); 0 at an end
    (a or c is -1) or next to a zero-length edge. Symmetric in a and c."""
    if a < 0 or c < 0 or turn == 0.0:
        return 0.0
    ux, uy, uz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
    vx, vy, vz = p[c, 0] - p[b, 0], p[c, 1] - p[b, 1], p[c, 2] - p[b, 2]
    nn = np.sqrt((ux * ux + uy * uy + uz * uz) * (vx * vx + vy * vy + vz * vz))
    if nn < 1e-24:
        return 0.0
    return float(turn * (1.0 - (ux * vx + uy * vy + uz * vz) / nn))


@njit(cache=True, nogil=True)
def turn_delta(
    p: NDArray[np.float64],
    order: NDArray[np.int64],
    pos: NDArray[np.int64],
    turn: float,
    e: NDArray[np.int64],
) -> float:
    """The change of the turn term when the path's edges ``e[0:3]`` give way to ``e[3:6]``
    (``e``: (6, 2), a row with a -1 is no edge): the sum over the edges' end nodes of their
    turn after minus before (a node's turn depends only on its two neighbours, whichever
    way round)."""
    n = order.shape[0]
    total = 0.0
    for r in range(6):
        for s in range(2):
            b = e[r, s]
            if b < 0 or e[r, 1 - s] < 0:
                continue
            seen = False  # counted at an earlier row already
            for r2 in range(r + 1):
                for s2 in range(2):
                    if (r2 < r or s2 < s) and e[r2, s2] == b and e[r2, 1 - s2] >= 0:
                        seen = True
            if seen:
                continue
            k = pos[b]
            a0 = order[k - 1] if k > 0 else -1
            c0 = order[k + 1] if k + 1 < n else -1
            a1, c1 = a0, c0
            for r2 in range(3):  # removed
                for s2 in range(2):
                    if e[r2, s2] == b and e[r2, 1 - s2] >= 0:
                        o = e[r2, 1 - s2]
                        if a1 == o:
                            a1 = -1
                        elif c1 == o:
                            c1 = -1
            for r2 in range(3, 6):  # added
                for s2 in range(2):
                    if e[r2, s2] == b and e[r2, 1 - s2] >= 0:
                        o = e[r2, 1 - s2]
                        if a1 == -1:
                            a1 = o
                        else:
                            c1 = o
            total += _turn(p, a1, b, c1, turn) - _turn(p, a0, b, c0, turn)
    return total


@njit(cache=True, nogil=True)
def greedy_path(
    p: NDArray[np.float64],
    edges_a: NDArray[np.int64],
    edges_b: NDArray[np.int64],
    first: int,
) -> NDArray[np.int64]:
    """An open path through every node from ``first``: the candidate edges (sorted shortest
    first) taken greedily, then the fragments joined, each from the current end to the
    nearest free fragment end."""
    n = p.shape[0]
    deg = np.zeros(n, np.int64)
    parent = np.arange(n)
    link = -np.ones((n, 2), np.int64)
    for e in range(edges_a.shape[0]):
        a, b = edges_a[e], edges_b[e]
        lim_a = 1 if a == first else 2
        lim_b = 1 if b == first else 2
        if deg[a] >= lim_a or deg[b] >= lim_b:
            continue
        ra, rb = _find(parent, a), _find(parent, b)
        if ra == rb:
            continue
        parent[ra] = rb
        link[a, deg[a]] = b
        link[b, deg[b]] = a
        deg[a] += 1
        deg[b] += 1
    order = np.empty(n, np.int64)
    used = np.zeros(n, np.bool_)
    k = 0
    cur = first
    while True:
        # walk the fragment from cur to its other end
        prev = -1
        while True:
            order[k] = cur
            used[cur] = True
            k += 1
            nxt = -1
            for s in range(2):
                c = link[cur, s]
                if c >= 0 and c != prev and not used[c]:
                    nxt = c
                    break
            if nxt < 0:
                break
            prev, cur = cur, nxt
        if k == n:
            break
        # the nearest free fragment end (a node of degree < 2 not used yet)
        best, bd = -1, np.inf
        for c in range(n):
            if not used[c] and deg[c] < 2:
                d = _dist(p, cur, c)
                if d < bd:
                    bd, best = d, c
        cur = best
    return order


@njit(cache=True, nogil=True)
def _reverse(order: NDArray[np.int64], pos: NDArray[np.int64], lo: int, hi: int) -> None:
    while lo < hi:
        a, b = order[lo], order[hi]
        order[lo], order[hi] = b, a
        pos[b], pos[a] = lo, hi
        lo += 1
        hi -= 1


@njit(cache=True, nogil=True)
def _move_run(
    order: NDArray[np.int64], pos: NDArray[np.int64], i: int, seg: int, j: int, flip: bool
) -> None:
    """Move order[i : i+seg] to just after position j (outside the run), reversed if flip."""
    run = order[i : i + seg].copy()
    if flip:
        run = run[::-1].copy()
    if j > i:  # shift order[i+seg .. j] left by seg
        for k in range(i + seg, j + 1):
            order[k - seg] = order[k]
        start = j - seg + 1
    else:  # shift order[j+1 .. i-1] right by seg
        for k in range(i - 1, j, -1):
            order[k + seg] = order[k]
        start = j + 1
    for k in range(seg):
        order[start + k] = run[k]
    lo, hi = min(i, start), max(i + seg - 1, j)
    for k in range(lo, hi + 1):
        pos[order[k]] = k


@njit(cache=True, nogil=True)
def _improves(
    gain: float,
    p: NDArray[np.float64],
    order: NDArray[np.int64],
    pos: NDArray[np.int64],
    turn: float,
    e: NDArray[np.int64],
    g: NDArray[np.float64],
    out: tuple[int, int, int, int, int, int],
    into: tuple[int, int, int, int, int, int],
) -> bool:
    """Whether a move of length gain ``gain`` (m) that swaps the edges ``out`` for ``into``
    (three pairs each, -1 for none) lowers the path's cost (length and turns) by more than
    EPS; if it does, ``g[0]`` is that reduction. ``e`` is scratch, (6, 2)."""
    if turn != 0.0:
        for r in range(3):
            e[r, 0], e[r, 1] = out[2 * r], out[2 * r + 1]
            e[3 + r, 0], e[3 + r, 1] = into[2 * r], into[2 * r + 1]
        gain -= turn_delta(p, order, pos, turn, e)
    if gain > EPS:
        g[0] = gain
        return True
    return False


@njit(cache=True, nogil=True)
def _touch(span: NDArray[np.int64], lo: int, hi: int) -> None:
    if lo < span[0]:
        span[0] = lo
    if hi > span[1]:
        span[1] = hi


@njit(cache=True, nogil=True)
def _improve_node(
    p: NDArray[np.float64],
    nbr: NDArray[np.int64],
    order: NDArray[np.int64],
    pos: NDArray[np.int64],
    a: int,
    turn: float,
    e: NDArray[np.int64],
    g: NDArray[np.float64],
    span: NDArray[np.int64],
) -> int:
    """One improving 2-opt or Or-opt move touching node ``a``: a node next to the changed
    edges, whose don't-look bits to clear with ``a``'s; -1 if none was found. A move whose
    length gain is below EPS less the most its turns can change (6 nodes, each 0 to
    2 ``turn``) cannot improve, and its turns are not evaluated. The move's cost reduction
    goes to ``g[0]``; ``e``: scratch, (6, 2)."""
    n = order.shape[0]
    i = pos[a]
    slack = 8.0 * turn  # a 2-opt move: four nodes' turns change
    # 2-opt, successor side: edges (a, a+), (c, c+) -> (a, c), (a+, c+)
    for t in range(nbr.shape[1]):
        c = nbr[a, t]
        j = pos[c]
        lo, hi = (i, j) if i < j else (j, i)
        if hi - lo < 2:
            continue
        x, y = order[lo], order[hi]
        xs = order[lo + 1]
        ys = order[hi + 1] if hi < n - 1 else -1
        if ys < 0:
            gain = _dist(p, x, xs) - _dist(p, x, y)
        else:
            gain = _dist(p, x, xs) + _dist(p, y, ys) - _dist(p, x, y) - _dist(p, xs, ys)
        if gain > EPS - slack and _improves(
            gain, p, order, pos, turn, e, g, (x, xs, y, ys, -1, -1), (x, y, xs, ys, -1, -1)
        ):
            _reverse(order, pos, lo + 1, hi)
            _touch(span, lo + 1, hi)
            return int(x)
        # predecessor side: edges (x-, x), (y-, y) -> (x-, y-), (x, y)
        if lo >= 1:
            xp, yp = order[lo - 1], order[hi - 1]
            gain = _dist(p, xp, x) + _dist(p, yp, y) - _dist(p, xp, yp) - _dist(p, x, y)
            if gain > EPS - slack and _improves(
                gain,
                p,
                order,
                pos,
                turn,
                e,
                g,
                (xp, x, yp, y, -1, -1),
                (xp, yp, x, y, -1, -1),
            ):
                _reverse(order, pos, lo, hi - 1)
                _touch(span, lo, hi - 1)
                return int(x)
    # Or-opt: a run of 1 to 3 nodes starting or ending at a, next to a neighbour of a
    slack = 12.0 * turn  # six nodes' turns change
    for seg in range(1, 4):
        for side in range(2):
            s = i if side == 0 else i - seg + 1
            if s < 1 or s + seg > n:
                continue
            f, last = order[s], order[s + seg - 1]
            pv = order[s - 1]
            nx = order[s + seg] if s + seg < n else -1
            if nx >= 0:
                removed = _dist(p, pv, f) + _dist(p, last, nx) - _dist(p, pv, nx)
            else:
                removed = _dist(p, pv, f)
            for t in range(nbr.shape[1]):
                c = nbr[a, t]
                jc = pos[c]
                for j in (jc - 1, jc):  # insert between order[j] and order[j + 1]
                    if j < 0 or (j >= s - 1 and j <= s + seg - 1):
                        continue
                    u = order[j]
                    v = order[j + 1] if j + 1 < n else -1
                    if v >= 0:
                        old = _dist(p, u, v)
                        fwd = _dist(p, u, f) + _dist(p, last, v) - old
                        rev = _dist(p, u, last) + _dist(p, f, v) - old
                    else:
                        fwd = _dist(p, u, f)
                        rev = _dist(p, u, last)
                    if removed - fwd > EPS - slack and _improves(
                        removed - fwd,
                        p,
                        order,
                        pos,
                        turn,
                        e,
                        g,
                        (pv, f, last, nx, u, v),
                        (pv, nx, u, f, last, v),
                    ):
                        _move_run(order, pos, s, seg, j, False)
                        _touch(span, min(s, j), max(s + seg - 1, j))
                        return int(u)
                    if removed - rev > EPS - slack and _improves(
                        removed - rev,
                        p,
                        order,
                        pos,
                        turn,
                        e,
                        g,
                        (pv, f, last, nx, u, v),
                        (pv, nx, u, last, f, v),
                    ):
                        _move_run(order, pos, s, seg, j, True)
                        _touch(span, min(s, j), max(s + seg - 1, j))
                        return int(u)
    return -1


@njit(cache=True, nogil=True)
def local_search(
    p: NDArray[np.float64],
    nbr: NDArray[np.int64],
    order: NDArray[np.int64],
    active: NDArray[np.int64],
    max_moves: int,
    turn: float,
) -> float:
    """2-opt and Or-opt from the ``active`` nodes (don't-look bits), in place, until no move
    lowers the cost (length, and ``turn`` m per unit of 1 - cos at each interior node) or
    ``max_moves`` were made; returns how much lower the cost is (m)."""
    n = order.shape[0]
    pos = np.empty(n, np.int64)
    for k in range(n):
        pos[order[k]] = k
    queued = np.zeros(n, np.bool_)
    queue = np.empty(4 * n + active.shape[0] + 16, np.int64)
    span = np.array([n, -1], np.int64)
    return _search(p, nbr, order, pos, queued, queue, active, max_moves, turn, span)


@njit(cache=True, nogil=True)
def _search(
    p: NDArray[np.float64],
    nbr: NDArray[np.int64],
    order: NDArray[np.int64],
    pos: NDArray[np.int64],
    queued: NDArray[np.bool_],
    queue: NDArray[np.int64],
    active: NDArray[np.int64],
    max_moves: int,
    turn: float,
    span: NDArray[np.int64],
) -> float:
    """:func:`local_search` on buffers kept by the caller: ``pos`` (each node's position,
    kept up to date), ``queued`` (all False, and left so), ``queue`` (scratch, at least
    4 n + 16 + len(active)); ``span`` grows to the positions changed."""
    n = order.shape[0]
    head, tail = 0, 0
    cap = queue.shape[0]
    for x in active:
        if not queued[x]:
            queued[x] = True
            queue[tail % cap] = x
            tail += 1
    moves = 0
    e = np.empty((6, 2), np.int64)
    g = np.zeros(1)
    total = 0.0
    while head < tail and moves < max_moves:
        a = queue[head % cap]
        head += 1
        queued[a] = False
        hit = _improve_node(p, nbr, order, pos, a, turn, e, g, span)
        if hit < 0:
            continue
        moves += 1
        total += g[0]
        # the nodes next to the changed edges look again
        for x in (a, hit):
            k = pos[x]
            for m in (k - 1, k, k + 1):
                if 0 <= m < n and not queued[order[m]] and tail - head < cap:
                    queued[order[m]] = True
                    queue[tail % cap] = order[m]
                    tail += 1
    while head < tail:  # stopped at max_moves: the rest of the queue is dropped
        queued[queue[head % cap]] = False
        head += 1
    return total


@njit(cache=True, nogil=True)
def path_cost(p: NDArray[np.float64], order: NDArray[np.int64], turn: float) -> float:
    """The path's length (m) plus ``turn`` times 1 - cos of the angle at each interior node."""
    s = 0.0
    n = order.shape[0]
    for k in range(n - 1):
        s += _dist(p, order[k], order[k + 1])
    if turn != 0.0:
        for k in range(1, n - 1):
            s += _turn(p, order[k - 1], order[k], order[k + 1], turn)
    return s


@njit(cache=True, nogil=True)
def _turns_at(
    p: NDArray[np.float64], order: NDArray[np.int64], at: NDArray[np.int64], turn: float
) -> float:
    """The turns at the distinct positions ``at`` of the path (an end, or a position past
    it, counts 0)."""
    n = order.shape[0]
    s = 0.0
    for r in range(at.shape[0]):
        k = at[r]
        dup = False
        for r2 in range(r):
            if at[r2] == k:
                dup = True
        if dup or k < 1 or k >= n - 1:
            continue
        s += _turn(p, order[k - 1], order[k], order[k + 1], turn)
    return s


@njit(cache=True, nogil=True)
def perturbed_search(
    p: NDArray[np.float64],
    nbr: NDArray[np.int64],
    order: NDArray[np.int64],
    kicks: int,
    span_nodes: int,
    seed: int,
    max_moves: int,
    turn: float,
    stall: int,
) -> NDArray[np.int64]:
    """Iterated local search: up to ``kicks`` random double bridges, each within
    ``span_nodes`` nodes, followed by local search from the changed ends; a kick is kept
    when the path's cost (:func:`path_cost`) is lower, its change counted from the edges and
    turns the kick and the moves touched; the search ends early after ``stall`` kicks in a
    row that gained nothing. A kick costs the positions it and its moves changed (copied
    back into the best path, or from it), not the whole path."""
    n = order.shape[0]
    np.random.seed(seed)
    best = order.copy()
    cand = best.copy()
    pos = np.empty(n, np.int64)  # of cand; best and cand differ only inside span
    for x in range(n):
        pos[cand[x]] = x
    queued = np.zeros(n, np.bool_)
    queue = np.empty(4 * n + 32, np.int64)
    span = np.empty(2, np.int64)
    active = np.empty(8, np.int64)
    at = np.empty(6, np.int64)
    idle = 0
    for _ in range(kicks):
        if n < 8 or idle >= stall:
            break
        idle += 1
        w = min(span_nodes, n - 1)
        a0 = 1 + np.random.randint(0, n - w) if n - w > 0 else 1
        c1 = np.random.randint(0, w)
        c2 = np.random.randint(0, w)
        c3 = np.random.randint(0, w)
        i, j, k = a0 + min(c1, c2, c3), 0, a0 + max(c1, c2, c3)
        j = a0 + c1 + c2 + c3 - min(c1, c2, c3) - max(c1, c2, c3)
        if not (1 <= i < j < k < n):
            continue
        # A B C D -> A C B D, with B = [i, j), C = [j, k)
        cand[i : i + (k - j)] = best[j:k]
        cand[i + (k - j) : k] = best[i:j]
        for x in range(i, k):
            pos[cand[x]] = x
        span[0], span[1] = i, k - 1
        # the kick's cost change: three edges, the turns at their ends
        kn = best[k] if k < n else -1
        delta = _dist(p, best[i - 1], best[j]) + _dist(p, best[k - 1], best[i])
        delta -= _dist(p, best[i - 1], best[i]) + _dist(p, best[j - 1], best[j])
        if kn >= 0:
            delta += _dist(p, best[j - 1], kn) - _dist(p, best[k - 1], kn)
        if turn != 0.0:
            at[0], at[1], at[2], at[3], at[4], at[5] = i - 1, i, j - 1, j, k - 1, k
            delta -= _turns_at(p, best, at, turn)
            at[2], at[3] = i + (k - j) - 1, i + (k - j)
            delta += _turns_at(p, cand, at, turn)
        active[0], active[1], active[2], active[3] = cand[i - 1], cand[i], cand[k - 1], cand[k - 1]
        active[4] = cand[i + (k - j) - 1]
        active[5] = cand[i + (k - j)]
        active[6] = cand[k] if k < n else cand[k - 1]
        active[7] = cand[j - 1]
        gain = _search(p, nbr, cand, pos, queued, queue, active, max_moves, turn, span)
        lo, hi = span[0], span[1] + 1
        if delta - gain < -EPS:
            best[lo:hi] = cand[lo:hi]
            idle = 0
        else:  # back to best where the kick and the search changed it
            cand[lo:hi] = best[lo:hi]
            for x in range(lo, hi):
                pos[cand[x]] = x
    return best
