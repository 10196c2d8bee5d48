"""Masks + depth -> point clouds that remember their pixels."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from perception.config import CloudConfig
from uvd.frame import RgbdFrame


@dataclass(frozen=True)
class Cloud:
    """Points of one mask.

    Attributes:
        points: Shape (N, 3), float64, metres, in ``frame_name``.
        pixel_index: Shape (N,), int64, row-major index ``v * W + u`` of each point's pixel.
        frame_name: 'base' when the camera pose was known, else 'camera'.
    """

    points: NDArray[np.float64]
    pixel_index: NDArray[np.int64]
    frame_name: Literal["base", "camera"]

    def __len__(self) -> int:
        return int(self.points.shape[0])


def mask_to_cloud(frame: RgbdFrame, mask: NDArray[np.bool_], cfg: CloudConfig) -> Cloud:
    """Back-project the pixels of ``mask`` that have depth in [min_depth_m, max_depth_m]."""
    if mask.shape != (frame.height, frame.width):
        raise ValueError(f"mask {mask.shape} does not match frame {(frame.height, frame.width)}")
    d = frame.depth_m
    with np.errstate(invalid="ignore"):
        sel = mask & frame.valid_depth() & (d >= cfg.min_depth_m) & (d <= cfg.max_depth_m)
    idx = np.flatnonzero(sel).astype(np.int64)
    k = frame.intrinsics
    v, u = np.divmod(idx, frame.width)
    z = d.reshape(-1)[idx].astype(np.float64)
    pts = np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], axis=1)
    if frame.T_base_camera is not None:
        t = np.asarray(frame.T_base_camera)
        pts = pts @ t[:3, :3].T + t[:3, 3]
        return Cloud(pts, idx, "base")
    return Cloud(pts, idx, "camera")


def object_flags(
    nontarget: Cloud,
    target: Cloud,
    object_mask: NDArray[np.bool_],
    min_height_m: float,
    over_m: float,
) -> NDArray[np.bool_]:
    """Which non-target points are objects (True) rather than context (False).

    An object point is in ``object_mask`` (a detection: fine-feature or non-target pass), or
    stands more than ``min_height_m`` above the target's plane (a least-squares plane through
    the target cloud, its normal turned up: toward +z in the base frame, toward the camera
    otherwise) and within ``over_m`` of the target's footprint on that plane (an undetected
    object on the surface, or one hanging over it). The surface's rim at its own height, its
    sides and the floor below it, and what stands farther than ``over_m`` beyond its edge,
    are context.
    """
    h, w = object_mask.shape
    flags = np.zeros(len(nontarget), bool)
    if not len(nontarget):
        return flags
    pix = nontarget.pixel_index
    ok = (pix >= 0) & (pix < h * w)
    flags[ok] = object_mask.reshape(-1)[pix[ok]]
    tp = target.points[np.isfinite(target.points).all(axis=1)]
    if len(tp) < 3:
        return flags
    from scipy.spatial import cKDTree

    c = np.median(tp, axis=0)
    sub = tp[:: max(1, len(tp) // 20000)]
    _, _, vt = np.linalg.svd(sub - sub.mean(axis=0), full_matrices=False)
    n = vt[2]
    up = np.array([0.0, 0.0, 1.0]) if target.frame_name == "base" else -c
    if n @ up < 0:
        n = -n
    c = sub.mean(axis=0)
    p = nontarget.points
    height = (p - c) @ n
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    rel_t = sub - c
    d, _ = cKDTree(np.stack([rel_t @ e1, rel_t @ e2], 1)).query(
        np.stack([(p - c) @ e1, (p - c) @ e2], 1), distance_upper_bound=over_m
    )
    flags |= np.isfinite(p).all(axis=1) & (height > min_height_m) & (d <= over_m)
    return flags
