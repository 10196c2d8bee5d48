"""Lamp poses over the cleaning points: on the normal, at the standoff, facing the surface."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class LampTarget:
    """Where the lamp must be for one cleaning point.

    The rotation about the lamp's axis is free (the lamp is round): only the position and
    the axis are prescribed; IK picks the rotation.

    Attributes:
        position: (3,) lamp centre, base frame, metres: the point plus standoff along the normal.
        axis: (3,) unit tool z: the inward normal (the lamp looks at the surface).
        point: (3,) the cleaning point on the surface.
        normal: (3,) unit outward surface normal.
    """

    position: NDArray[np.float64]
    axis: NDArray[np.float64]
    point: NDArray[np.float64]
    normal: NDArray[np.float64]


def lamp_targets(
    points: NDArray[np.float64], normals: NDArray[np.float64], standoff_m: float
) -> list[LampTarget]:
    """One target per point: ``point + standoff * normal``, tool z = ``-normal``."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return [
        LampTarget(position=p + standoff_m * nn, axis=-nn, point=p.copy(), normal=nn.copy())
        for p, nn in zip(np.asarray(points, np.float64), n, strict=True)
    ]


def pose_from_axis(
    position: NDArray[np.float64], axis: NDArray[np.float64], x_hint: NDArray[np.float64]
) -> NDArray[np.float64]:
    """A 4x4 pose with z = ``axis`` and x as close as possible to ``x_hint``."""
    z = axis / np.linalg.norm(axis)
    x = x_hint - (x_hint @ z) * z
    if np.linalg.norm(x) < 1e-9:
        x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        if np.linalg.norm(x) < 1e-9:
            x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, np.cross(z, x), z, position
    return t
