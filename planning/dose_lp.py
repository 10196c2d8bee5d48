"""Stroke speeds for the dose by linear programming: the least lamp time that doses every
target sample, all knots at once.

Take a trajectory timed at a reference speed. Along a stroke the lamp's pace (s/m, the
inverse of its speed) is linear between knots (``planning.timing.stroke_piece``), so the
time the lamp spends at a place on the path is the knots' paces weighted by hat functions:
a lamp-on sample between knots k and k+1, a fraction f of the way, counts 1 - f toward knot
k and f toward k+1 (a lone point's dwell is a group of its own). Stretching knot g's pace by
w_g (w = v_ref / v) stretches its share of the dose by w_g (dose is irradiance integrated
over time along the same path), so the dose map is A w, A the map split by knot at the
reference timing (``planning.dose_kernel.dose_matrix``), and the lamp time is T . w.
Minimising T . w under A w >= D (bounds from the speed cap and a slowest speed) is a linear
programme; HiGHS (through scipy) solves it. It is exact for the model up
to two things the planner then corrects with its dose map loop: the speed cap is linear
between knots in TOPPRA (a group's time is not exactly scaled by its own w), and TOPPRA's
acceleration limits round the changes of speed. Contributions beyond ``cutoff`` are left
out of A (a few per cent of the dose), so A under-states the dose: the solution errs on
the side of more dose, never less.

Why not the iterative loop alone: it can only slow knots near samples still short, map
after map (six maps on the benchmark table), and never speeds up where neighbouring
passes already overlap; the programme does both in one solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Poses farther than this from a sample are left out of the matrix (m); the dose map uses 0.3.
LP_CUTOFF_M = 0.15
#: Groups per sample the matrix keeps (more are counted as lost: the dose under-stated).
LP_WIDTH = 160
#: Every how many samples the programme constrains, beside the boundary's (BOUNDARY_ROWS).
#: Measured idle, same process, with the boundary rows: 3 against 2 plans the 150-point scale
#: grid in 0.92 s against 1.15 s, the benchmark table 0.90 against 1.00 s, 5,000 points 4.0
#: against 4.6 s, every sample dosed in each and lamp time within 0.1% (5,000 points: 1% less);
#: 4 was no faster. (Without the boundary rows 4 left 41 of 7,497 samples short.)
ROW_STRIDE = 3
#: Besides those, every sample on the boundary of those the programme can dose (fewer than its 8
#: grid neighbours within 1.5 sample spacings): corners and edges, where the dose falls off within
#: the stride. Skipped, they were left short: the 150-point scale grid's correction loop needed
#: three passes and left a corner at 0.98 D; with them, one pass and none short. Also measured: the
#: least-dosed tenth at the reference timing instead (the same on 150 points, 1.6% more lamp time
#: on 5,000: the model's rows there are short only by its cut-off), and solving again with the rows
#: the first solution left short (no warm start through scipy: 1.25x the plan's CPU time on the
#: benchmark table, where nothing was short)
BOUNDARY_ROWS = True
#: the spill bound's matrix: the dose map's cut-off (planning.dose.CUTOFF_M) and more groups
SPILL_CUTOFF_M, SPILL_WIDTH = 0.3, 1024
#: with a spill bound, what a target sample's dose is worth: this many times its share of
#: the reference timing's lamp time (a sample dearer than that is left under D, reported)
SLACK_PRICE = 20.0


@dataclass(frozen=True)
class LpResult:
    scale: NDArray[np.float64]  # per group: time multiplier w (v_ref / v)
    rows: int  # samples constrained
    dropped: int  # samples no feasible speed doses (left to the report)
    nonzeros: int
    lost: int  # (sample, pose) contributions beyond LP_WIDTH groups
    solve_ms: float
    lamp_s_model: float  # T . w, the model's lamp time
    #: per sample given: left under the dose by the spill bound (the programme's slack)
    yielded: NDArray[np.bool_] | None = None
    spill_rows: int = 0  # object samples bounded
    #: object samples whose bound the lamp cannot hold at the speed cap (bounded at the cap's)
    spill_over_at_cap: int = 0
    #: per group: the share of its time the lamp is on (u / w; None: on throughout). Only with
    #: ``lamp_off``: the programme may switch the lamp off over a group, flown at the cap
    on_fraction: NDArray[np.float64] | None = None


def lp_time_scales(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    poses: NDArray[np.float64],
    dt: NDArray[np.float64],
    group: NDArray[np.int64],
    group_b: NDArray[np.int64],
    frac_b: NDArray[np.float64],
    n_groups: int,
    w_lo: NDArray[np.float64],
    w_hi: NDArray[np.float64],
    radius_m: float,
    radiance: float,
    required: float,
    spill: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None,
    lamp_off: bool = False,
) -> LpResult | None:
    """Time multipliers per group, or None when HiGHS finds no solution (the caller keeps
    the reference timing and its correction loop). ``dt`` per pose: the time it stands for
    at the reference pace.

    ``spill``: (object points, their normals, the most dose each may get). Their dose is
    then a constraint, ``A_obj w <= bound``, and the target's a soft one: each sample's
    shortfall is a slack variable priced at ``SLACK_PRICE`` times the sample's share of the
    reference lamp time per D, so coverage yields where the bound makes a sample dear;
    the samples it yields on are ``LpResult.yielded``. An object sample over the bound even
    at the speed cap is bounded at what the cap gives it (the lamp cannot be slower than
    off, and the programme does not switch it off)."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix

    from planning.dose_kernel import dose_matrix

    t0 = time.perf_counter()
    if len(points) == 0 or len(poses) == 0 or n_groups == 0:
        return None
    c = np.ascontiguousarray(poses[:, :3, 3], np.float64)
    ez = np.ascontiguousarray(poses[:, :3, 2], np.float64)

    def matrix(
        p: NDArray[np.float64],
        n: NDArray[np.float64],
        cutoff: float = LP_CUTOFF_M,
        width: int = LP_WIDTH,
    ) -> tuple[csr_matrix, int]:
        cols, vals, lost_ = dose_matrix(
            np.ascontiguousarray(p, np.float64),
            np.ascontiguousarray(n, np.float64),
            c,
            ez,
            np.ascontiguousarray(dt, np.float64),
            np.ascontiguousarray(group, np.int64),
            np.ascontiguousarray(group_b, np.int64),
            np.ascontiguousarray(frac_b, np.float64),
            float(radius_m),
            float(np.pi * radiance),
            cutoff,
            width,
        )
        used = cols >= 0
        rows_idx = np.repeat(np.arange(len(p)), used.sum(axis=1))
        m = csr_matrix((vals[used], (rows_idx, cols[used])), shape=(len(p), n_groups))
        return m, int(lost_)

    a, lost = matrix(points, normals)
    # samples that even the slowest allowed speed cannot dose are left out (and reported short)
    best = a @ w_hi
    ok = best >= required
    # every third sample: neighbours 1 cm apart get nearly the same dose, and a third of the
    # rows is a faster solve (what it misses, the planner's dose map and corrections catch)
    rows = np.flatnonzero(ok)[::ROW_STRIDE]
    if BOUNDARY_ROWS and len(rows) > 8:
        from scipy.spatial import cKDTree

        idx = np.flatnonzero(ok)
        tree = cKDTree(points[idx])
        h = float(np.median(tree.query(points[idx], k=2)[0][:, 1]))  # the sample spacing
        nb = tree.query_ball_point(points[idx], 1.5 * h, return_length=True)
        rows = np.union1d(rows, idx[nb < 9])  # itself and fewer than its 8 grid neighbours
    a_full = a
    a = a[rows]
    t_group = np.bincount(group, (1.0 - frac_b) * dt, minlength=n_groups) + np.bincount(
        group_b, frac_b * dt, minlength=n_groups
    )
    if spill is not None and len(spill[0]) and a.shape[0] > 0:
        return _with_spill(
            a_full,
            ok,
            rows,
            np.asarray(t_group, np.float64),
            w_lo,
            w_hi,
            required,
            spill,
            lost,
            t0,
            matrix,
            n_groups,
            lamp_off,
        )
    if a.shape[0] == 0:
        return LpResult(
            np.clip(np.ones(n_groups), w_lo, w_hi),
            0,
            int((~ok).sum()),
            0,
            int(lost),
            (time.perf_counter() - t0) * 1e3,
            float(t_group @ np.clip(np.ones(n_groups), w_lo, w_hi)),
        )
    res = linprog(
        t_group,
        A_ub=-a,
        b_ub=-np.full(a.shape[0], required),
        bounds=np.stack([w_lo, w_hi], axis=1),
        method="highs",
    )
    if res.status != 0 or res.x is None:
        return None
    w = np.clip(np.asarray(res.x, np.float64), w_lo, w_hi)
    w[t_group == 0] = w_lo[t_group == 0]  # no lamp-on time (the lamp off there): as fast as allowed
    return LpResult(
        w,
        int(a.shape[0]),
        int((~ok).sum()),
        int(a.nnz),
        int(lost),
        (time.perf_counter() - t0) * 1e3,
        float(t_group @ w),
    )


def _with_spill(
    a_full: Any,
    ok: NDArray[np.bool_],
    rows: NDArray[np.int64],
    t_group: NDArray[np.float64],
    w_lo: NDArray[np.float64],
    w_hi: NDArray[np.float64],
    required: float,
    spill: tuple[NDArray[np.float64], NDArray[np.float64], float],
    lost: int,
    t0: float,
    matrix: Any,
    n_groups: int,
    lamp_off: bool = False,
) -> LpResult | None:
    """The programme with the objects' dose bounded and the target's dose soft (see
    :func:`lp_time_scales`): variables w (n_groups) then one slack per constrained row."""
    from scipy.sparse import eye, hstack, vstack

    # the objects' dose over the dose map's whole reach: cut off at the target's 0.15 m, the
    # programme would slow the lamp just past it, where the bound does not see it
    a_obj, _ = matrix(spill[0], spill[1], SPILL_CUTOFF_M, SPILL_WIDTH)
    over_at_cap = int((a_obj @ w_lo > spill[2]).sum())
    if lamp_off:
        return _with_lamp_off(
            a_full,
            ok,
            rows,
            t_group,
            w_lo,
            w_hi,
            required,
            a_obj,
            float(spill[2]),
            lost,
            t0,
            n_groups,
            over_at_cap,
        )
    from scipy.optimize import linprog

    bound = np.maximum(float(spill[2]), a_obj @ w_lo)  # what the cap gives, where it is over
    a = a_full[rows]
    m = a.shape[0]
    # a sample is worth SLACK_PRICE times its share of the reference lamp time per D: a
    # sample that costs more (only the spill bound makes one so dear) is left short
    price = SLACK_PRICE * float(t_group.sum()) / max(1, int(ok.sum())) / required
    cost = np.concatenate([t_group, np.full(m, price)])
    a_ub = vstack(
        [hstack([-a, -eye(m, format="csr")]), hstack([a_obj, np.zeros((a_obj.shape[0], m))])]
    ).tocsr()
    b_ub = np.concatenate([np.full(m, -required), bound])
    bounds = np.concatenate(
        [np.stack([w_lo, w_hi], axis=1), np.stack([np.zeros(m), np.full(m, required)], axis=1)]
    )
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        return None
    w = np.clip(np.asarray(res.x[:n_groups], np.float64), w_lo, w_hi)
    w[t_group == 0] = w_lo[t_group == 0]
    # every sample the programme can dose, constrained or not, that its solution leaves short
    yielded = ok & (a_full @ w < required * (1 - 1e-6))
    return LpResult(
        w,
        int(m),
        int((~ok).sum()),
        int(a.nnz + a_obj.nnz),
        lost,
        (time.perf_counter() - t0) * 1e3,
        float(t_group @ w),
        yielded=yielded,
        spill_rows=int(a_obj.shape[0]),
        spill_over_at_cap=over_at_cap,
    )


#: the lamp time's price beside the travel time's (1) when the programme may switch the lamp
#: off: small, so that it never buys lamp time with travel time, only takes lamp time off
#: where the travel is the same
LAMP_PRICE = 0.1
#: a group whose lamp-on share is under this is flown with the lamp off (the planner's rule)
ON_SHARE_MIN = 0.5


def _with_lamp_off(
    a_full: Any,
    ok: NDArray[np.bool_],
    rows: NDArray[np.int64],
    t_group: NDArray[np.float64],
    w_lo: NDArray[np.float64],
    w_hi: NDArray[np.float64],
    required: float,
    a_obj: Any,
    bound: float,
    lost: int,
    t0: float,
    n_groups: int,
    over_at_cap: int,
) -> LpResult | None:
    """The spill programme with the lamp switchable (see :func:`lp_time_scales`): variables
    w (n_groups), u (n_groups), then one slack per constrained row."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix, eye, hstack, vstack

    a = a_full[rows]
    m, n = a.shape[0], n_groups
    price = SLACK_PRICE * float(t_group.sum()) / max(1, int(ok.sum())) / required
    cost = np.concatenate([t_group, LAMP_PRICE * t_group, np.full(m, price)])
    no = csr_matrix((a_obj.shape[0], n))
    a_ub = vstack(
        [
            hstack([csr_matrix((m, n)), -a, -eye(m, format="csr")]),  # A u + s >= D
            hstack([no, a_obj, csr_matrix((a_obj.shape[0], m))]),  # A_obj u <= bound
            hstack([-eye(n, format="csr"), eye(n, format="csr"), csr_matrix((n, m))]),  # u <= w
        ]
    ).tocsr()
    b_ub = np.concatenate([np.full(m, -required), np.full(a_obj.shape[0], bound), np.zeros(n)])
    bounds = np.concatenate(
        [
            np.stack([w_lo, w_hi], axis=1),
            np.stack([np.zeros(n), w_hi], axis=1),
            np.stack([np.zeros(m), np.full(m, required)], axis=1),
        ]
    )
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0 or res.x is None:
        return None
    x = np.asarray(res.x, np.float64)
    w = np.clip(x[:n], w_lo, w_hi)
    w[t_group == 0] = w_lo[t_group == 0]
    share = np.clip(x[n : 2 * n] / np.maximum(w, 1e-12), 0.0, 1.0)
    share[t_group == 0] = 1.0
    on = share >= ON_SHARE_MIN  # what the planner flies: the dose of that, for the report
    yielded = ok & (a_full @ (w * on) < required * (1 - 1e-6))
    return LpResult(
        w,
        int(m),
        int((~ok).sum()),
        int(a.nnz + a_obj.nnz),
        lost,
        (time.perf_counter() - t0) * 1e3,
        float(t_group @ (w * on)),
        yielded=yielded,
        spill_rows=int(a_obj.shape[0]),
        spill_over_at_cap=over_at_cap,
        on_fraction=share,
    )
