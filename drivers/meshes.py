"""Mesh primitives of the simulated scenes (Open3D triangle meshes, metres, base frame).

:class:`SceneObject` is what the simulated camera renders: a mesh with a colour and a label.
The builders here (:func:`box`, :func:`cylinder`, :func:`tube`) make Open3D meshes,
:func:`scene_object` joins meshes into one object and :func:`place` turns and moves one.
Both :mod:`drivers.sim_camera` (the default scene) and :mod:`drivers.sim_scenes` (the scene
library) build from them. :func:`charuco_board` is a calibration board: a thin plate with
OpenCV's own ChArUco image (``cv2.aruco.CharucoBoard.generateImage``) printed on its top.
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
    #: an image printed on a plane of the object (a calibration board): (H, W) uint8 gray,
    #: ``image_pose`` (4x4, base <- image plane: origin at the image's outer corner, x along
    #: its width, y down its height, z into the object) and ``image_size_m`` (width, height)
    image: NDArray[np.uint8] | None = None
    image_pose: NDArray[np.float64] | None = None
    image_size_m: tuple[float, float] = (0.0, 0.0)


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


#: texels per board square of the simulated calibration board's image
BOARD_PX_PER_SQUARE = 120


def charuco_board(
    squares: tuple[int, int],
    square_m: float,
    marker_m: float,
    dictionary: str,
    legacy: bool,
    center: tuple[float, float, float],
    yaw: float = 0.0,
    thickness_m: float = 0.003,
) -> SceneObject:
    """A ChArUco board lying face up on a surface at ``center`` (base frame, m): a plate of
    ``thickness_m`` whose top face shows OpenCV's board image (``squares`` x, y; sides in m;
    ``dictionary`` an OpenCV name such as 'DICT_5X5_100'), its x axis turned by ``yaw``
    about base z. The image is slightly blurred (about 0.3 camera pixels at 0.4 m) so that a
    one-ray-per-pixel render has edges as a lens gives them, not stair steps."""
    import cv2

    sx, sy = squares
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    b = cv2.aruco.CharucoBoard((sx, sy), square_m, marker_m, d)
    b.setLegacyPattern(legacy)
    px = BOARD_PX_PER_SQUARE
    img = np.asarray(b.generateImage((sx * px, sy * px), marginSize=0, borderBits=1), np.uint8)
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.3 * 0.4 / 615.0 / (square_m / px)), np.uint8)
    w, h = sx * square_m, sy * square_m
    margin = 0.6 * square_m  # white paper around the squares
    c, s = np.cos(yaw), np.sin(yaw)
    x_ax, z_ax = np.array([c, s, 0.0]), np.array([0.0, 0.0, -1.0])
    y_ax = np.cross(z_ax, x_ax)
    top = np.asarray(center, np.float64) + (0.0, 0.0, thickness_m)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x_ax, y_ax, z_ax
    pose[:3, 3] = top - x_ax * w / 2 - y_ax * h / 2
    plate = box(
        (w + 2 * margin, h + 2 * margin, thickness_m),
        (top[0], top[1], top[2] - thickness_m / 2),
        yaw,
    )
    return dataclasses.replace(
        scene_object("charuco board", [plate], (250, 250, 250), BACKGROUND),
        image=img,
        image_pose=pose,
        image_size_m=(w, h),
    )
