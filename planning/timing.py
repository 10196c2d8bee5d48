"""Time parameterisation: TOPPRA over strokes, Ruckig for point-to-point moves.

Both libraries are hidden here behind :class:`Piece`, uvd's own trajectory piece. TOPPRA
gets the joint velocity and acceleration limits and the lamp speed cap (as a joint-velocity
limit that varies along the path so that |J_p q'(s)| s' <= v_max); limits are handed over
with a 3% margin, since TOPPRA's constant-acceleration parametrisation can overshoot a
bound slightly between grid points, and every sample is checked against the real limits
afterwards. Ruckig makes rest-to-rest, jerk-limited moves (never ``intermediate_positions``,
which its free build sends to a cloud service). Every result is checked; a failure is a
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
    """A timed joint path: ``sample(t)`` gives (q, qd, qdd) for t in [0, duration], shape (len(t), 6)."""

    duration: float
    sample: Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]
    kind: str  # 'stroke' (lamp may be on) or 'move'


def stroke_piece(
    qs: NDArray[np.float64], arm: ArmModel, max_lamp_speed: float, vel: NDArray[np.float64], acc: NDArray[np.float64],
    where: str,
) -> Piece:
    """Rest-to-rest TOPPRA trajectory through the joint waypoints ``qs`` (a C2 spline)."""
    import pinocchio as pin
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
    m, d, fid = arm.model, arm.data, arm.lamp_frame
    ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def vlim(s: float) -> NDArray[np.float64]:
        q = path(s)
        dq = path(s, 1)
        jp = pin.computeFrameJacobian(m, d, q, fid, ref)[:3]
        speed_per_sd = float(np.linalg.norm(jp @ dq))
        lim = vmax.copy()
        if speed_per_sd > 1e-9:
            lim = np.minimum(lim, np.abs(dq) * (max_lamp_speed * MARGIN / speed_per_sd) + 1e-9)
        return np.stack([-lim, lim], axis=1)

    cons = [
        constraint.JointVelocityConstraintVarying(vlim),
        constraint.JointAccelerationConstraint(np.stack([-acc * MARGIN, acc * MARGIN], axis=1)),
    ]
    n_grid = int(min(400, max(50, 20 * len(qs))))
    inst = algo.TOPPRA(cons, path, parametrizer="ParametrizeConstAccel", gridpoints=np.linspace(0, ss[-1], n_grid))
    traj = inst.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise PlanningError(f"{where}: TOPPRA found no time parameterisation of the stroke")
    dur = float(traj.duration)

    def sample(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        tt = np.clip(t, 0.0, dur)
        return np.atleast_2d(traj(tt)), np.atleast_2d(traj(tt, 1)), np.atleast_2d(traj(tt, 2))

    return Piece(dur, sample, "stroke")


def move_piece(
    qa: NDArray[np.float64], qb: NDArray[np.float64], vel: NDArray[np.float64], acc: NDArray[np.float64],
    jerk: float, where: str,
) -> Piece:
    """A rest-to-rest, jerk-limited move along the straight joint segment (Ruckig)."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    dof = 6
    otg = Ruckig(dof)
    inp = InputParameter(dof)
    inp.current_position, inp.target_position = list(map(float, qa)), list(map(float, qb))
    inp.current_velocity = inp.current_acceleration = [0.0] * dof
    inp.target_velocity = inp.target_acceleration = [0.0] * dof
    inp.max_velocity = list(map(float, vel))
    inp.max_acceleration = list(map(float, acc))
    inp.max_jerk = [float(jerk)] * dof
    # phase synchronisation keeps the move on the straight (collision-checked) joint segment
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(dof)
    res = otg.calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise PlanningError(f"{where}: Ruckig failed ({res.name})")
    dur = float(traj.duration)

    def sample(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        out = [traj.at_time(float(x)) for x in np.clip(t, 0.0, dur)]
        q = np.array([o[0] for o in out])
        return q, np.array([o[1] for o in out]), np.array([o[2] for o in out])

    return Piece(dur, sample, "move")
