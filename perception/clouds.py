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
