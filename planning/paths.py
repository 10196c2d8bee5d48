"""Collision-free joint paths between strokes: straight when free, else OMPL.

Planner: RRTConnect. It is bidirectional and fast on the narrow, mostly-open problems here
(the arm lifting off one stroke and dropping onto the next), needs no cost function, and
its jagged output is then shortened by OMPL's path simplifier (shortcutting and B-spline
smoothing, every new segment re-checked). An asymptotically optimal planner (RRT*,
BIT*) would spend its whole time budget on every query, which a re-plan after every
capture cannot afford.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planning.collision import CollisionWorld
from uvd.errors import PlanningError


#: the wall clock a search may take, in multiples of its CPU budget (a machine 4x over
#: subscribed still gets its full search; a stalled one does not hang the plan)
WALL_CAP = 4.0


def joint_path(
    world: CollisionWorld,
    qa: NDArray[np.float64],
    qb: NDArray[np.float64],
    time_s: float,
    step_rad: float,
    seed: int,
    where: str,
) -> list[NDArray[np.float64]]:
    """Waypoints from qa to qb whose straight joint segments are all collision-free;
    ``time_s``: the search's budget of this thread's CPU time (see ``WALL_CAP``)."""
    if world.in_collision(qa):
        pair = world.colliding_pair(qa)
        raise PlanningError(
            f"{where}: the start configuration is in collision ({pair[0]} with {pair[1]})"
            if pair
            else f"{where}: start in collision"
        )
    if world.in_collision(qb):
        pair = world.colliding_pair(qb)
        raise PlanningError(
            f"{where}: the goal configuration is in collision ({pair[0]} with {pair[1]})"
            if pair
            else f"{where}: goal in collision"
        )
    if world.segment_free(qa, qb, step_rad):
        return [qa, qb]
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)
    ou.RNG.setSeed(seed + 1)  # OMPL refuses 0
    arm = world.arm
    space = ob.RealVectorStateSpace(6)
    bounds = ob.RealVectorBounds(6)
    for i in range(6):
        bounds.setLow(i, float(arm.lower[i]))
        bounds.setHigh(i, float(arm.upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def valid(state: Any) -> bool:  # an ompl.base.State (ompl ships no stubs)
        return not world.in_collision(np.array([state[i] for i in range(6)]))

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(step_rad / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for i in range(6):
        start[i], goal[i] = float(qa[i]), float(qb[i])
    ss.setStartAndGoalStates(start, goal)
    ss.setPlanner(og.RRTConnect(si))
    # the budget is this thread's CPU time, not the wall clock's: on a loaded machine (a
    # perception process, another robot's dry run) a wall-clock budget gave the search a
    # fraction of a second and dropped strokes that an idle machine found. The search goes
    # on (RRTConnect keeps its trees between calls) until it has had ``time_s`` of CPU, or
    # ``WALL_CAP`` times that of the wall clock has passed.
    cpu, t_wall = 0.0, time.monotonic()
    while True:
        c0 = time.thread_time()
        solved = ss.solve(max(0.01, time_s - cpu))
        cpu += time.thread_time() - c0
        if solved and ss.haveExactSolutionPath():
            break
        if cpu >= 0.95 * time_s or time.monotonic() - t_wall >= WALL_CAP * time_s:
            raise PlanningError(
                f"{where}: OMPL (RRTConnect) found no collision-free path in {time_s:.1f} s"
                f" of CPU ({time.monotonic() - t_wall:.1f} s on the clock)"
            )
    ss.simplifySolution(min(0.5, time_s))
    path = ss.getSolutionPath()
    out = [np.array([path.getState(k)[i] for i in range(6)]) for k in range(path.getStateCount())]
    for a, b in zip(out[:-1], out[1:], strict=True):  # every segment, re-checked at our resolution
        if not world.segment_free(a, b, step_rad):
            raise PlanningError(
                f"{where}: the simplified OMPL path failed the dense collision check"
            )
    return out
