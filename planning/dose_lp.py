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

import numpy as np
from numpy.typing import NDArray

#: Poses farther than this from a sample are left out of the matrix (m); the dose map uses 0.3.
LP_CUTOFF_M = 0.15
#: Groups per sample the matrix keeps (more are counted as lost: the dose under-stated).
LP_WIDTH = 160
#: Every how many samples the programme constrains (measured on the benchmark table: 2
#: gives the same lamp time to 0.1% in half the solve; 4 leaves 41 of 7,497 samples short).
ROW_STRIDE = 2


@dataclass(frozen=True)
class LpResult:
    scale: NDArray[np.float64]  # per group: time multiplier w (v_ref / v)
    rows: int  # samples constrained
    dropped: int  # samples no feasible speed doses (left to the report)
    nonzeros: int
    lost: int  # (sample, pose) contributions beyond LP_WIDTH groups
    solve_ms: float
    lamp_s_model: float  # T . w, the model's lamp time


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
) -> LpResult | None:
    """Time multipliers per group, or None when HiGHS finds no solution (the caller keeps
    the reference timing and its correction loop). ``dt`` per pose: the time it stands for
    at the reference pace."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix

    from planning.dose_kernel import dose_matrix

    t0 = time.perf_counter()
    if len(points) == 0 or len(poses) == 0 or n_groups == 0:
        return None
    c = np.ascontiguousarray(poses[:, :3, 3], np.float64)
    ez = np.ascontiguousarray(poses[:, :3, 2], np.float64)
    cols, vals, lost = dose_matrix(
        np.ascontiguousarray(points, np.float64),
        np.ascontiguousarray(normals, np.float64),
        c,
        ez,
        np.ascontiguousarray(dt, np.float64),
        np.ascontiguousarray(group, np.int64),
        np.ascontiguousarray(group_b, np.int64),
        np.ascontiguousarray(frac_b, np.float64),
        float(radius_m),
        float(np.pi * radiance),
        LP_CUTOFF_M,
        LP_WIDTH,
    )
    used = cols >= 0
    rows_idx = np.repeat(np.arange(len(points)), used.sum(axis=1))
    a = csr_matrix((vals[used], (rows_idx, cols[used])), shape=(len(points), n_groups))
    # samples that even the slowest allowed speed cannot dose are left out (and reported short)
    best = a @ w_hi
    ok = best >= required
    # every other sample: neighbours 1 cm apart get nearly the same dose, and the half
    # halves the solve (what it misses, the planner's dose map and corrections catch)
    rows = np.flatnonzero(ok)[::ROW_STRIDE]
    a = a[rows]
    t_group = np.bincount(group, (1.0 - frac_b) * dt, minlength=n_groups) + np.bincount(
        group_b, frac_b * dt, minlength=n_groups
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
