"""Mesh primitives of the simulated scenes (Open3D triangle meshes, metres, base frame).

:class:`SceneObject` is what the simulated camera renders: a mesh with a colour and a label.
The builders here (:func:`box`, :func:`cylinder`, :func:`tube`) make Open3D meshes,
:func:`scene_object` joins meshes into one object and :func:`place` turns and moves one.
Both :mod:`drivers.sim_camera` (the default scene) and :mod:`drivers.sim_scenes` (the scene
library) build from them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from open3d.geometry import TriangleMesh

#: labels: nothing, and a surface to clean (objects are >= 2)
BACKGROUND, TARGET = 0, 1


@dataclass(frozen=True)
class SceneObject:
    """A mesh with a colour and a label (TARGET for surfaces to clean, >= 2 for objects).

    ``transparency`` (0 to 1): the share of the colour and of the depth pixels that come from
    what lies behind (clear plastic: a stereo camera's depth mostly sees through it);
    ``texture``: '' (plain) or 'wood' (grain stripes); ``surface``: a name for a target's
    part that is scored on its own (the geriatric chair's seat and armrests), else ''.
    """

    name: str
    vertices: NDArray[np.float64]
    triangles: NDArray[np.int32]
    rgb: tuple[int, int, int]
    label: int
    transparency: float = 0.0
    texture: str = ""
    surface: str = ""


def box(
    size: tuple[float, float, float], center: tuple[float, float, float], yaw: float = 0.0
) -> TriangleMesh:
    """A box of ``size`` (x, y, z) centred at ``center``, turned by ``yaw`` about z."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(-np.asarray(size) / 2)
    m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, yaw)), center=(0, 0, 0))
    m.translate(center)
    return m


def cylinder(
    r: float, h: float, center: tuple[float, float, float], axis: str = "z", yaw: float = 0.0
) -> TriangleMesh:
    """A cylinder of radius ``r`` and height ``h`` along z (or x), turned by ``yaw`` about z
    and centred at ``center``."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=24)
    if axis == "x":
        m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, np.pi / 2, 0)), center=(0, 0, 0))
    m.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, yaw)), center=(0, 0, 0))
    m.translate(center)
    return m


def tube(points: list[tuple[float, float, float]], r: float) -> list[TriangleMesh]:
    """Cylinders along a polyline (tubing, cables), with a sphere at each joint."""
    import open3d as o3d

    out: list[TriangleMesh] = []
    for a, b in zip(points[:-1], points[1:], strict=True):
        a_, b_ = np.asarray(a, float), np.asarray(b, float)
        d = b_ - a_
        length = float(np.linalg.norm(d))
        m = o3d.geometry.TriangleMesh.create_cylinder(r, length, resolution=12)
        z = np.array([0.0, 0.0, 1.0])
        axis = np.cross(z, d / length)
        s = float(np.linalg.norm(axis))
        if s > 1e-9:
            ang = float(np.arctan2(s, np.dot(z, d / length)))
            m.rotate(
                o3d.geometry.get_rotation_matrix_from_axis_angle(axis / s * ang), center=(0, 0, 0)
            )
        m.translate((a_ + b_) / 2)
        out.append(m)
    for p in points[1:-1]:
        out.append(o3d.geometry.TriangleMesh.create_sphere(r, resolution=8).translate(p))
    return out


def scene_object(
    name: str, meshes: Sequence[TriangleMesh], rgb: tuple[int, int, int], label: int, **kw: Any
) -> SceneObject:
    """One :class:`SceneObject` of the meshes joined (``kw``: its other fields)."""
    v, t, off = [], [], 0
    for m in meshes:
        vv, tt = np.asarray(m.vertices), np.asarray(m.triangles)
        v.append(vv)
        t.append(tt + off)
        off += len(vv)
    return SceneObject(name, np.vstack(v), np.vstack(t).astype(np.int32), rgb, label, **kw)


def place(o: SceneObject, at: tuple[float, float, float], yaw: float) -> SceneObject:
    """``o`` turned by ``yaw`` about z (about the origin, where objects are built), then
    moved by ``at``."""
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return dataclasses.replace(o, vertices=o.vertices @ r.T + np.asarray(at))
