"""A synthetic RGB-D table scene with exact labels, for benchmarks at any resolution.

A D435-like camera (fx = fy = 0.71 * width px) looks down at a table top from about
0.8 m, tilted 40 degrees; on the table stand a box, a cylinder (a bottle) and a thin slab (a
phone). Depth carries noise growing with range (sigma = 1 mm at 1 m, times z^2), holes and
a few flying pixels at object edges, as a stereo camera gives.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvd.frame import CameraIntrinsics, RgbdFrame

TABLE, OBJECT, BACKGROUND = 1, 2, 0


@dataclass(frozen=True)
class SyntheticScene:
    frame: RgbdFrame
    labels: NDArray[np.uint8]  # (H, W): TABLE, OBJECT or BACKGROUND


def table_scene(width: int = 1280, height: int = 720, seed: int = 0) -> SyntheticScene:
    rng = np.random.default_rng(seed)
    f = 0.71 * width
    k = CameraIntrinsics(f, f, width / 2 - 0.5, height / 2 - 0.5, width, height)
    tilt = np.radians(40.0)
    # camera frame: x right, y down, z forward; the table plane n . p = h
    n = np.array([0.0, np.cos(tilt), np.sin(tilt)])
    h = 0.55
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = h / (rays @ n)
    pts = rays * t_table[..., None]
    # table coordinates: origin where the optical axis meets the table, e1 across, e2 away
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(e1, n)
    o = np.array([0.0, 0.0, h / n[2]])
    a, b = (pts - o) @ e1, (pts - o) @ e2
    on_table = (t_table > 0) & (np.abs(a) < 0.6) & (b > -0.3) & (b < 0.3)
    depth = np.where(on_table, pts[..., 2], np.nan)
    labels = np.where(on_table, TABLE, BACKGROUND).astype(np.uint8)

    def stand(mask: NDArray[np.bool_], height_m: float) -> None:
        # an object's top face seen from the camera, as a surface raised along the normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t_top = (h - height_m) / (rays @ n)
        m = mask & (t_top > 0)
        depth[m] = (rays[..., 2] * t_top)[m]
        labels[m] = OBJECT

    stand((np.abs(a - 0.25) < 0.08) & (np.abs(b - 0.10) < 0.06), 0.09)  # a box
    stand(((a + 0.2) ** 2 + (b - 0.2) ** 2) < 0.035**2, 0.22)  # a bottle
    stand((np.abs(a) < 0.035) & (np.abs(b + 0.12) < 0.075), 0.009)  # a phone
    z = depth
    noisy = z + rng.normal(0.0, 1.0, z.shape) * 0.001 * z * z
    holes = rng.random(z.shape) < 0.02
    noisy[holes] = np.nan
    # flying pixels: depth halfway between neighbours across object edges
    edge = (labels == OBJECT) & (np.roll(labels, 1, axis=1) == TABLE)
    fly = edge & (rng.random(z.shape) < 0.5)
    noisy[fly] = 0.5 * (noisy[fly] + np.roll(noisy, 1, axis=1)[fly])
    color = np.zeros((height, width, 3), np.uint8)
    color[labels == TABLE] = (235, 235, 230)
    color[labels == OBJECT] = (40, 60, 160)
    color[labels == BACKGROUND] = (90, 80, 70)
    frame = RgbdFrame(
        color, noisy.astype(np.float32), k, source=f"synthetic table {width}x{height}"
    )
    return SyntheticScene(frame=frame, labels=labels)
