"""Small rigid-body geometry shared by the packages (4x4 homogeneous transforms, metres)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvd.errors import PlanningError


def look_at(
    eye: NDArray[np.float64] | tuple[float, ...],
    target: NDArray[np.float64] | tuple[float, ...],
    roll_rad: float = 0.0,
) -> NDArray[np.float64]:
    """The pose (base <- optical frame: z forward, y down) of a camera at ``eye`` looking at
    ``target``, turned by ``roll_rad`` about its optical axis. Raises PlanningError when the
    two points are the same (there is no direction to look along)."""
    e, t = np.asarray(eye, float), np.asarray(target, float)
    if np.linalg.norm(t - e) < 1e-6:
        raise PlanningError("capture: look_from_m and look_at_m are the same point")
    z = (t - e) / np.linalg.norm(t - e)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, e
    return m
