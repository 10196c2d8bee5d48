"""The arm configuration that puts the wrist camera at a viewpoint for the capture.

The camera's pose comes from :func:`uvd.geometry.look_at` (also importable from here)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planning.collision import CollisionWorld
from planning.ik import canonical_seeds, solve_flange_pose
from planning.robot import ArmModel
from uvd.errors import PlanningError
from uvd.geometry import look_at

__all__ = ["capture_configuration", "look_at"]


def capture_configuration(
    arm: ArmModel,
    world: CollisionWorld,
    eye: tuple[float, float, float],
    target: tuple[float, float, float],
    home: NDArray[np.float64],
) -> NDArray[np.float64]:
    """A collision-free configuration with the camera at ``eye`` looking at ``target``: the
    roll about the optical axis is free (the masks do not care); of the solutions from
    several seeds and rolls, the one nearest ``home`` in joint space (wrist moves weigh
    least), so the move there is short and keeps the arm's posture."""
    T_cam_flange = np.linalg.inv(arm.T_flange_camera)
    best, best_cost = None, np.inf
    weights = np.array([3.0, 3.0, 2.0, 1.0, 1.0, 1.0])
    seeds = [np.asarray(home, np.float64), *canonical_seeds(np.asarray(target, np.float64))]
    for roll in np.radians([0.0, 90.0, 180.0, 270.0]):
        T_flange = look_at(eye, target, roll) @ T_cam_flange
        for s in seeds:
            r = solve_flange_pose(arm, T_flange, s)
            if not r.ok or world.in_collision(r.q):
                continue
            cost = float((weights * np.abs(r.q - home)).sum())
            if cost < best_cost:
                best, best_cost = r.q, cost
    if best is None:
        raise PlanningError(
            f"capture: no collision-free arm configuration puts the camera at {list(eye)} "
            f"looking at {list(target)} (run.capture.look_from_m / look_at_m)"
        )
    return best
