"""A simulated RGB-D camera: coloured meshes rendered by ray casting (Open3D).

D435-like intrinsics (640x480: fx = fy = 615, 1280x720: 920), depth noise growing with the
square of range (sigma = 0.5 mm + 1.2 mm x z^2, about the D435's published RMS error),
depth dropout on grazing surfaces, and a per-pixel ground-truth label image. The camera is
fixed (``T_base_camera``) or rides on the arm (``pose_source``: a callable giving the
camera's pose, e.g. from the simulated controller's joint angles).

A calibration board (:func:`drivers.meshes.charuco_board`, OpenCV's ChArUco image on a
plate) is rendered with its image sampled at each ray's hit in the board's plane.

The default scene: a white hospital over-bed table top (1.2 x 0.6 m, 30 mm thick) with an ear
thermometer, a mobile phone and a pair of eyeglasses (thin frames) on it, shaped and sized
like the real things, in front of the arm.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.meshes import (
    BACKGROUND,
    TARGET,
    SceneObject,
    box,
    charuco_board,
    place,
    scene_object,
)
from drivers.sim_scenes import ear_thermometer, eyeglasses, mobile_phone
from uvd.frame import CameraIntrinsics, RgbdFrame
from uvd.geometry import look_at as _look_at

__all__ = [
    "BACKGROUND",
    "TARGET",
    "SceneObject",
    "SimulatedCamera",
    "charuco_board",
    "d435_intrinsics",
    "hospital_table_scene",
    "look_at",
]


def hospital_table_scene(
    table_center: tuple[float, float] = (0.8, 0.0),
    table_top_z: float = 0.0,
    table_size: tuple[float, float] = (0.6, 1.2),
    objects: bool = True,
) -> list[SceneObject]:
    """The default scene (base frame, metres): table top at ``table_top_z``. The objects keep
    their places relative to the table's centre, scaled into a smaller table."""
    cx, cy = table_center
    z = table_top_z
    table = scene_object(
        "white table",
        [box((table_size[0], table_size[1], 0.03), (cx, cy, z - 0.015))],
        (236, 236, 230),
        TARGET,
    )
    if not objects:
        return [table]
    # the scene library's objects
    sx, sy = min(1.0, table_size[0] / 0.6), min(1.0, table_size[1] / 1.2)
    thermo = place(
        dataclasses.replace(ear_thermometer(), label=2),
        (cx - 0.12 * sx, cy + 0.25 * sy, z),
        yaw=0.4,
    )
    phone = place(
        dataclasses.replace(mobile_phone(), label=3), (cx + 0.1 * sx, cy - 0.2 * sy, z), yaw=-0.3
    )
    # (x as the scenes and tests have always had it: 1.6 mm off the centre, whatever the
    # table's size)
    glasses = place(
        dataclasses.replace(eyeglasses(), label=4), (cx - 0.0016, cy - 0.05 * sy, z), yaw=0.9
    )
    return [table, thermo, phone, glasses]


def _sample_image(o: SceneObject, p: NDArray[np.float64]) -> NDArray[np.float64]:
    """The brightness (0 to 1) of ``o``'s printed image at base-frame points ``p`` (N, 3):
    bilinear in the image at the points' plane coordinates; 1 (the plate's white) off the
    image or off its face."""
    if o.image is None or o.image_pose is None:
        return np.ones(len(p))
    pose = o.image_pose
    local = (p - pose[:3, 3]) @ pose[:3, :3]
    img = o.image  # uint8: sampled first, converted after (the texture is ~1 Mpx)
    h, w = img.shape
    # continuous image coordinates (pixel i covers [i, i + 1)) -> sample indices
    u = local[:, 0] / o.image_size_m[0] * w - 0.5
    v = local[:, 1] / o.image_size_m[1] * h - 0.5
    on = (np.abs(local[:, 2]) < 5e-4) & (u >= 0) & (v >= 0) & (u <= w - 1) & (v <= h - 1)
    out = np.ones(len(p))
    u0 = np.clip(np.floor(u[on]).astype(np.int64), 0, w - 2)
    v0 = np.clip(np.floor(v[on]).astype(np.int64), 0, h - 2)
    fu, fv = u[on] - u0, v[on] - v0
    out[on] = (
        img[v0, u0] * (1 - fu) * (1 - fv)
        + img[v0, u0 + 1] * fu * (1 - fv)
        + img[v0 + 1, u0] * (1 - fu) * fv
        + img[v0 + 1, u0 + 1] * fu * fv
    ) / 255.0
    return out


def d435_intrinsics(width: int = 640, height: int = 480) -> CameraIntrinsics:
    f = {(640, 480): 615.0, (1280, 720): 920.0}.get((width, height), 0.96 * width)
    return CameraIntrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5, width, height)


def look_at(
    eye: tuple[float, float, float], target: tuple[float, float, float]
) -> NDArray[np.float64]:
    """T_base_camera of an optical frame (z forward, y down) at ``eye`` looking at ``target``."""
    return _look_at(eye, target)


@dataclass
class SimulatedCamera:
    """Renders ``scene`` through D435-like optics; ``capture()`` gives one RgbdFrame."""

    scene: list[SceneObject] = field(default_factory=hospital_table_scene)
    intrinsics: CameraIntrinsics = field(default_factory=d435_intrinsics)
    T_base_camera: NDArray[np.float64] = field(
        default_factory=lambda: look_at((0.35, 0.0, 0.75), (0.85, 0.0, 0.0))
    )
    pose_source: Callable[[], NDArray[np.float64]] | None = None
    noise: bool = True
    seed: int = 0
    last_labels: NDArray[np.uint8] | None = None
    #: (H, W) int32 of the last capture: 1 + the index into ``scene`` of what each pixel
    #: shows, 0 for none
    last_instances: NDArray[np.int32] | None = None

    def __post_init__(self) -> None:
        import open3d as o3d

        cpu = o3d.core.Device("CPU:0")  # (the dtypes and device Tensor would infer)

        def scene(objs: list[tuple[int, SceneObject]]) -> tuple[Any, dict[int, int]]:
            rs, ids = o3d.t.geometry.RaycastingScene(), {}
            for i, o in objs:
                gid = rs.add_triangles(
                    o3d.core.Tensor(o.vertices.astype(np.float32), o3d.core.float32, cpu),
                    o3d.core.Tensor(o.triangles.astype(np.uint32), o3d.core.uint32, cpu),
                )
                ids[int(gid)] = i
            return rs, ids

        every = list(enumerate(self.scene))
        self._rs, self._ids = scene(every)
        # what lies behind the clear objects: the same scene without them
        opaque = [(i, o) for i, o in every if o.transparency <= 0.0]
        self._behind = scene(opaque) if len(opaque) < len(every) else None
        self._rng = np.random.default_rng(self.seed)

    def _shade(
        self,
        hit: dict[str, Any],
        ids: dict[int, int],
        d_base: NDArray[np.float64],
        origin: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.float64], NDArray[np.float64]]:
        """(depth, instance, colour, shade) of one ray cast."""
        t = hit["t_hit"].numpy().astype(np.float64)  # along d, whose camera z is 1: t is depth
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        nrm = hit["primitive_normals"].numpy().astype(np.float64)
        valid = np.isfinite(t)
        inst = np.zeros(t.shape, np.int32)
        color = np.zeros((*t.shape, 3), np.float64)
        color[:] = (70, 75, 80)  # the room behind
        view = -d_base / np.linalg.norm(d_base, axis=2, keepdims=True)
        shade = np.clip(np.abs((nrm * view).sum(axis=2)), 0.0, 1.0)
        for g, i in ids.items():
            o = self.scene[i]
            m = valid & (gid == g)
            inst[m] = i + 1
            c = np.asarray(o.rgb, np.float64) * (0.55 + 0.45 * shade[m, None])
            if o.texture == "wood":  # grain: stripes along the base x axis, a few mm apart
                p = origin[m] + d_base[m] * t[m, None]
                c = (
                    c
                    * (0.85 + 0.15 * np.sin(p[:, 0] * 900.0 + 3.0 * np.sin(p[:, 1] * 40.0)))[
                        :, None
                    ]
                )
            if o.image is not None and o.image_pose is not None:
                c = c * _sample_image(o, origin[m] + d_base[m] * t[m, None])[:, None]
            color[m] = c
        return np.where(valid, t, np.nan), inst, color, shade

    def _supersample_images(
        self, color: NDArray[np.float64], inst: NDArray[np.int32], pose: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Where a printed image (a calibration board) is seen, and one pixel around it, at
        its edges (where the colour steps between neighbours): the colour averaged over
        3 x 3 rays across each pixel, as a sensor pixel integrates its
        area (one ray per pixel would alias the board's edges into stair steps that bias
        sub-pixel corners by a tenth of a pixel)."""
        import cv2
        import open3d as o3d

        printed = [i + 1 for i, o in enumerate(self.scene) if o.image is not None]
        if not printed:
            return color
        m = np.isin(inst, printed)
        if not m.any():
            return color
        # only where the one-ray image changes from a pixel to its neighbour (edges, the
        # board's outline): elsewhere the pixel's area shows one flat colour
        g = color.mean(axis=2)
        step = np.zeros(g.shape, bool)
        step[:, 1:] |= np.abs(np.diff(g, axis=1)) > 4.0
        step[:, :-1] |= np.abs(np.diff(g, axis=1)) > 4.0
        step[1:, :] |= np.abs(np.diff(g, axis=0)) > 4.0
        step[:-1, :] |= np.abs(np.diff(g, axis=0)) > 4.0
        k3 = np.ones((3, 3), np.uint8)
        m = cv2.dilate(m.astype(np.uint8), k3).astype(bool)
        m &= cv2.dilate(step.astype(np.uint8), k3).astype(bool)
        if not m.any():
            return color
        ys, xs = np.nonzero(m)
        k = self.intrinsics
        acc = np.zeros((len(ys), 1, 3))
        offsets = (np.arange(3) + 0.5) / 3 - 0.5
        for dv in offsets:
            for du in offsets:
                d_cam = np.stack(
                    [(xs + du - k.cx) / k.fx, (ys + dv - k.cy) / k.fy, np.ones(len(xs))], axis=1
                )[:, None, :]
                d_base = d_cam @ pose[:3, :3].T
                origin = np.broadcast_to(pose[:3, 3], d_base.shape)
                rays = o3d.core.Tensor(
                    np.concatenate([origin, d_base], axis=2).astype(np.float32),
                    o3d.core.float32,
                    o3d.core.Device("CPU:0"),
                )
                _, _, c, _ = self._shade(self._rs.cast_rays(rays), self._ids, d_base, origin)
                acc += c
        out = color.copy()
        out[ys, xs] = acc[:, 0] / 9.0
        return out

    def capture(self, T_base_camera: NDArray[np.float64] | None = None) -> RgbdFrame:
        """One rendered frame from ``T_base_camera`` (4x4) when given, else from
        ``pose_source`` or the camera's own ``T_base_camera``."""
        import open3d as o3d

        k = self.intrinsics
        pose = (
            T_base_camera
            if T_base_camera is not None
            else self.pose_source()
            if self.pose_source is not None
            else self.T_base_camera
        )
        pose = np.asarray(pose, np.float64)
        h, w = k.height, k.width
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        d_cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=2)
        d_base = d_cam @ pose[:3, :3].T
        origin = np.broadcast_to(pose[:3, 3], d_base.shape)
        rays = o3d.core.Tensor(
            np.concatenate([origin, d_base], axis=2).astype(np.float32),
            o3d.core.float32,
            o3d.core.Device("CPU:0"),
        )
        depth, inst, color, shade = self._shade(self._rs.cast_rays(rays), self._ids, d_base, origin)
        color = self._supersample_images(color, inst, pose)
        if self._behind is not None:
            clear = np.zeros(len(self.scene) + 1)
            clear[1:] = [o.transparency for o in self.scene]
            a = clear[inst]
            if a.any():
                d2, _, c2, _ = self._shade(
                    self._behind[0].cast_rays(rays), self._behind[1], d_base, origin
                )
                color = color * (1 - a[..., None]) + c2 * a[..., None]
                # the stereo depth sees through a clear object where its own texture is too faint
                through = (a > 0) & (self._rng.random(a.shape) < a)
                depth = np.where(through, d2, depth)
        valid = np.isfinite(depth)
        lab = np.zeros(len(self.scene) + 1, np.uint8)
        lab[1:] = [o.label for o in self.scene]
        labels = lab[inst]
        if self.noise:
            z = np.nan_to_num(depth)
            depth = depth + self._rng.normal(0.0, 1.0, depth.shape) * (0.0005 + 0.0012 * z * z)
            grazing = valid & (shade < 0.15) & (self._rng.random(depth.shape) < 0.7)
            depth[grazing] = np.nan
            color += self._rng.normal(0.0, 3.0, color.shape)
        self.last_instances = inst
        self.last_labels = labels
        return RgbdFrame(
            color=np.clip(color, 0, 255).astype(np.uint8),
            depth_m=depth.astype(np.float32),
            intrinsics=k,
            T_base_camera=pose,
            timestamp_s=0.0,
            source="simulated camera",
        )
