"""The one RGB-D frame type every camera driver produces and perception consumes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvd.errors import FrameError


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the colour image (depth is aligned to it).

    ``u = fx * x / z + cx`` and ``v = fy * y / z + cy`` in the camera's optical frame
    (x right, y down, z forward), pixels and metres.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise FrameError(f"intrinsics: fx and fy must be > 0, got fx={self.fx}, fy={self.fy}")
        if self.width <= 0 or self.height <= 0:
            raise FrameError(f"intrinsics: size must be positive, got {self.width}x{self.height}")

    def as_matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


@dataclass(frozen=True)
class RgbdFrame:
    """One capture.

    Attributes:
        color: Shape (H, W, 3), uint8, RGB.
        depth_m: Shape (H, W), float32, metres along the optical axis, aligned to ``color``;
            invalid pixels are NaN.
        intrinsics: Of the colour image.
        T_base_camera: Shape (4, 4), the camera pose in the arm's base frame, or None when
            unknown (clouds then stay in the camera frame).
        timestamp_s: Capture time, seconds (monotonic clock of the producer, or file time).
        source: Where the frame came from (a path or a device serial), for reports.
    """

    color: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    intrinsics: CameraIntrinsics
    T_base_camera: NDArray[np.float64] | None = None
    timestamp_s: float = 0.0
    source: str = ""

    def __post_init__(self) -> None:
        c, d = self.color, self.depth_m
        if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
            raise FrameError(
                f"{self.source or 'frame'}: colour must be HxWx3 uint8, got {c.shape} {c.dtype}"
            )
        if d.ndim != 2 or d.dtype != np.float32:
            raise FrameError(
                f"{self.source or 'frame'}: depth must be HxW float32, got {d.shape} {d.dtype}"
            )
        if c.shape[:2] != d.shape:
            raise FrameError(
                f"{self.source or 'frame'}: colour {c.shape[1]}x{c.shape[0]} and depth "
                f"{d.shape[1]}x{d.shape[0]} differ in size"
            )
        k = self.intrinsics
        if (k.width, k.height) != (d.shape[1], d.shape[0]):
            raise FrameError(
                f"{self.source or 'frame'}: intrinsics are for {k.width}x{k.height}, "
                f"the images are {d.shape[1]}x{d.shape[0]}"
            )
        if not np.isfinite(d).any():
            raise FrameError(f"{self.source or 'frame'}: no valid depth pixel")
        if self.T_base_camera is not None:
            t = np.asarray(self.T_base_camera, dtype=np.float64)
            if t.shape != (4, 4) or not np.allclose(t[3], [0, 0, 0, 1]):
                raise FrameError(f"{self.source or 'frame'}: T_base_camera must be a 4x4 transform")
            r = t[:3, :3]
            if not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
                raise FrameError(
                    f"{self.source or 'frame'}: T_base_camera rotation is not orthonormal"
                )
            object.__setattr__(self, "T_base_camera", t)
        for a in (c, d):
            a.setflags(write=False)

    @property
    def height(self) -> int:
        return int(self.depth_m.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth_m.shape[1])

    def valid_depth(self) -> NDArray[np.bool_]:
        """Shape (H, W): True where depth is a finite positive number."""
        d = self.depth_m
        with np.errstate(invalid="ignore"):
            return np.isfinite(d) & (d > 0)

    def points_camera(self) -> NDArray[np.float32]:
        """Shape (H, W, 3): back-projected points in the camera frame, NaN where invalid."""
        k = self.intrinsics
        h, w = self.depth_m.shape
        u = (np.arange(w, dtype=np.float32) - np.float32(k.cx)) / np.float32(k.fx)
        v = (np.arange(h, dtype=np.float32) - np.float32(k.cy)) / np.float32(k.fy)
        z = np.where(self.valid_depth(), self.depth_m, np.float32(np.nan)).astype(np.float32)
        out = np.empty((h, w, 3), dtype=np.float32)
        out[..., 0] = z * u[None, :]
        out[..., 1] = z * v[:, None]
        out[..., 2] = z
        return out
