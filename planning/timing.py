"""Time parameterisation: TOPPRA over strokes, Ruckig for point-to-point moves.

Both libraries are hidden here behind :class:`Piece`, uvd's own trajectory piece. TOPPRA
gets the joint velocity and acceleration limits and the lamp speed cap (as a joint-velocity
limit that varies along the path so that |dp/ds| s' <= v_max); limits are handed over with
a 3% margin, TOPPRA's grid holds a point on every knot and four per knot interval, and the
result is sampled at 1 kHz against the real limits: where the spline between grid points
still overshoots, the acceleration bound is tightened and TOPPRA runs again. Ruckig makes
rest-to-rest, jerk-limited moves (never ``intermediate_positions``, which its free build
sends to a cloud service). Every result is checked; a failure is a
:class:`uvd.PlanningError` saying what failed where.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planning.robot import ArmModel
from uvd.errors import PlanningError

MARGIN = 0.97


@dataclass(frozen=True)
class Piece:
    """A timed joint path: ``sample(t)`` gives (q, qd, qdd) for t in [0, duration], each of
    shape (len(t), 6)."""

    duration: float
    sample: Callable[
        [NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    ]
    kind: str  # 'stroke' (lamp may be on) or 'move'
    accel_scale: float = (
        1.0  # a stroke's acceleration bound as TOPPRA got it, over the margin (tightened < 1)
    )


def stroke_piece(
    qs: NDArray[np.float64],
    arm: ArmModel,
    max_lamp_speed: float | NDArray[np.float64],
    vel: NDArray[np.float64],
    acc: NDArray[np.float64],
    where: str,
    accel_scale: float = 1.0,
) -> Piece:
    """Rest-to-rest TOPPRA trajectory through the joint waypoints ``qs`` (a C2 spline), the
    lamp no faster than ``max_lamp_speed``: one number, or one per knot of ``qs`` (m/s,
    its inverse linear in the path parameter between knots: the dose's speed limits).
    ``accel_scale`` starts the tightening where an earlier timing of the same path ended it
    (a re-timing with slower caps then skips the attempt that would overshoot again)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("WARNING")
    if len(qs) < 2:
        raise PlanningError(f"{where}: a stroke needs two waypoints")
    seg = np.linalg.norm(np.diff(qs, axis=0), axis=1)
    ss = np.concatenate([[0.0], np.cumsum(np.maximum(seg, 1e-6))])
    path = ta.SplineInterpolator(ss, qs, bc_type="clamped")
    vmax = vel * MARGIN
    # grid points on every knot and 4 per knot interval: the spline's curvature changes at knots
    sub = np.linspace(0.0, 1.0, 5)[:-1]
    grid = np.append((ss[:-1, None] + np.diff(ss)[:, None] * sub[None, :]).ravel(), ss[-1])
    # lamp speed per unit path speed, |dp/ds|, at every grid point at once (vectorised FK)
    eps = 1e-5
    lo, hi = np.clip(grid - eps, 0, ss[-1]), np.clip(grid + eps, 0, ss[-1])
    p_lo = (arm.poses(path(lo)))[:, :3, 3]
    p_hi = (arm.poses(path(hi)))[:, :3, 3]
    lamp_per_sd = np.linalg.norm(p_hi - p_lo, axis=1) / np.maximum(hi - lo, 1e-12)
    dq_grid = np.abs(path(grid, 1))
    # between knots the pace (s/m, the inverse of the speed) is linear: the time the lamp
    # spends on a knot interval is then the mean of its ends' paces times its length, and the
    # dose it gives grows with each knot's pace alone (what planning.dose_lp models)
    cap = 1.0 / np.interp(
        grid, ss, 1.0 / np.broadcast_to(np.asarray(max_lamp_speed, np.float64), (len(qs),))
    )

    # the joint speed limits at every grid point, once (TOPPRA asks for them point by point)
    lim = np.repeat(vmax[None, :], len(grid), axis=0)
    moving = lamp_per_sd > 1e-9
    lim[moving] = np.minimum(
        lim[moving], dq_grid[moving] * (cap[moving] * MARGIN / lamp_per_sd[moving])[:, None] + 1e-9
    )
    table = np.stack([-lim, lim], axis=2)  # (grid, 6, 2)

    def vlim(s: float) -> NDArray[np.float64]:
        i = min(int(np.searchsorted(grid, s - 1e-12)), len(grid) - 1)
        return np.array(table[i], np.float64)  # a copy

    scale = float(accel_scale)
    for _attempt in range(6):
        cons = [
            constraint.JointVelocityConstraintVarying(vlim),
            constraint.JointAccelerationConstraint(
                np.stack([-acc * MARGIN * scale, acc * MARGIN * scale], axis=1)
            ),
        ]
        inst = algo.TOPPRA(cons, path, parametrizer="ParametrizeSpline", gridpoints=grid)
        traj = inst.compute_trajectory(0.0, 0.0)
        if traj is None:
            raise PlanningError(f"{where}: TOPPRA found no time parameterisation of the stroke")
        # the limits hold at the grid points; between them the splines' curvature can push the
        # acceleration over: check densely and tighten until every sample is within bounds
        tt = np.linspace(0.0, float(traj.duration), max(200, int(float(traj.duration) * 1000)))
        over = float((np.abs(traj(tt, 2)) / acc).max())
        over_v = float((np.abs(traj(tt, 1)) / vel).max())
        if over <= 1.0 and over_v <= 1.0:
            break
        scale *= 0.95 / max(over, 1.0)
    else:
        raise PlanningError(
            f"{where}: the stroke's accelerations stay over the limits after tightening"
        )
    dur = float(traj.duration)

    def sample(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        tt = np.clip(t, 0.0, dur)
        return np.atleast_2d(traj(tt)), np.atleast_2d(traj(tt, 1)), np.atleast_2d(traj(tt, 2))

    return Piece(dur, sample, "stroke", scale)


def dwell_piece(q: NDArray[np.float64], duration: float) -> Piece:
    """The arm at rest at ``q`` (a lone waypoint's exposure)."""
    qq = np.asarray(q, np.float64)

    def sample(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        n = len(np.atleast_1d(t))
        return np.tile(qq, (n, 1)), np.zeros((n, 6)), np.zeros((n, 6))

    return Piece(float(duration), sample, "stroke")


def move_piece(
    qa: NDArray[np.float64],
    qb: NDArray[np.float64],
    vel: NDArray[np.float64],
    acc: NDArray[np.float64],
    jerk: float,
    where: str,
) -> Piece:
    """A rest-to-rest, jerk-limited move along the straight joint segment.

    Ruckig times the path parameter s from 0 to 1 (one degree of freedom) with the tightest
    of the joints' limits scaled by their share of the move, so q(t) = qa + s(t)(qb - qa)
    stays exactly on the segment the collision checker passed (a 6-DoF Ruckig move, even
    phase-synchronised, may leave it when the joints' limits differ).
    """
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    qa, qb = np.asarray(qa, np.float64), np.asarray(qb, np.float64)
    dq = qb - qa
    span = np.abs(dq)
    moving = span > 1e-12
    if not moving.any():
        return Piece(
            0.0,
            lambda t: (np.tile(qa, (len(t), 1)), np.zeros((len(t), 6)), np.zeros((len(t), 6))),
            "move",
        )
    v = float(np.min(vel[moving] / span[moving]))
    a = float(np.min(acc[moving] / span[moving]))
    j = float(np.min(jerk / span[moving]))
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    inp.current_velocity = inp.current_acceleration = [0.0]
    inp.target_velocity = inp.target_acceleration = [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = Trajectory(1)
    res = otg.calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise PlanningError(f"{where}: Ruckig failed ({res.name})")
    dur = float(traj.duration)

    def sample(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        st = np.array([traj.at_time(float(x)) for x in np.clip(t, 0.0, dur)]).reshape(-1, 3)
        return qa + st[:, :1] * dq, st[:, 1:2] * dq, st[:, 2:3] * dq

    return Piece(dur, sample, "move")
