"""Intel RealSense D435i through pyrealsense2: aligned colour + depth as an RgbdFrame.

Streams: colour rgb8 and depth z16 at 640x480 or 1280x720, 30 Hz; depth aligned to colour
(``rs.align``); intrinsics and depth scale read from the device; optional post-processing
filters (spatial, temporal, hole filling, applied to the aligned depth);
warm-up frames dropped so auto-exposure settles. The same code plays back a recording
(``recording=``, a librealsense ``.db3``/``.bag`` file), which is how it is tested without
hardware.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvd.errors import DriverError
from uvd.frame import CameraIntrinsics, RgbdFrame

SUPPORTED = ((640, 480), (1280, 720))


@dataclass(frozen=True)
class RealSenseConfig:
    width: int = 640
    height: int = 480
    fps: int = 30
    warmup_frames: int = 30
    filters: tuple[str, ...] = ()  # any of "spatial", "temporal", "hole_filling"
    serial: str | None = None
    recording: str | None = None
    timeout_ms: int = 5000


class RealSenseCamera:
    """``connect()``, ``capture()``, ``disconnect()``."""

    def __init__(self, cfg: RealSenseConfig, T_base_camera: NDArray[np.float64] | None = None):
        if (cfg.width, cfg.height) not in SUPPORTED:
            raise DriverError(
                f"RealSense: {cfg.width}x{cfg.height} is not supported (allowed: 640x480, 1280x720)"
            )
        if cfg.fps != 30:
            raise DriverError(f"RealSense: {cfg.fps} Hz is not supported (allowed: 30)")
        unknown = set(cfg.filters) - {"spatial", "temporal", "hole_filling"}
        if unknown:
            raise DriverError(
                f"RealSense: unknown filters {sorted(unknown)} "
                "(allowed: spatial, temporal, hole_filling)"
            )
        self.cfg = cfg
        self.T_base_camera = T_base_camera
        self._pipe: Any = None

    def connect(self) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as e:
            raise DriverError(
                f"pyrealsense2 cannot be imported ({e}); install libusb-1.0-0 and pyrealsense2"
            ) from None
        c = self.cfg
        cfg = rs.config()
        if c.recording is not None:
            rs.config.enable_device_from_file(cfg, c.recording, repeat_playback=False)
        else:
            devices = rs.context().query_devices()
            if len(devices) == 0:
                raise DriverError(
                    "RealSense: no device connected (check the USB cable and udev rules)"
                )
            if c.serial is not None:
                cfg.enable_device(c.serial)
            dev = devices[0]
            usb = (
                dev.get_info(rs.camera_info.usb_type_descriptor)
                if dev.supports(rs.camera_info.usb_type_descriptor)
                else "3"
            )
            if usb.startswith("2"):
                raise DriverError(
                    f"RealSense: the camera is on USB {usb}; "
                    "it needs a USB 3 port for depth + colour at 30 Hz"
                )
        cfg.enable_stream(rs.stream.depth, c.width, c.height, rs.format.z16, c.fps)
        cfg.enable_stream(rs.stream.color, c.width, c.height, rs.format.rgb8, c.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise DriverError(
                f"RealSense: cannot start {c.width}x{c.height} at {c.fps} Hz ({e})"
            ) from None
        dev = profile.get_device()
        if c.recording is not None:
            dev.as_playback().set_real_time(False)
        self._rs, self._pipe = rs, pipe
        self._scale = float(dev.first_depth_sensor().get_depth_scale())
        self._align = rs.align(rs.stream.color)
        self._filters = [
            {
                "spatial": rs.spatial_filter,
                "temporal": rs.temporal_filter,
                "hole_filling": rs.hole_filling_filter,
            }[f]()
            for f in c.filters
        ]
        self._serial = (
            dev.get_info(rs.camera_info.serial_number)
            if dev.supports(rs.camera_info.serial_number)
            else ""
        )
        for _ in range(c.warmup_frames if c.recording is None else 0):
            pipe.wait_for_frames(c.timeout_ms)

    def capture(self, T_base_camera: NDArray[np.float64] | None = None) -> RgbdFrame:
        """One aligned, filtered frame; its pose ``T_base_camera`` when given, else the
        camera's own."""
        if self._pipe is None:
            raise DriverError("RealSense: not connected")
        rs = self._rs
        try:
            fs = self._pipe.wait_for_frames(self.cfg.timeout_ms)
        except RuntimeError as e:
            raise DriverError(
                f"RealSense: no frames within {self.cfg.timeout_ms} ms ({e})"
            ) from None
        aligned = self._align.process(fs)
        d, col = aligned.get_depth_frame(), aligned.get_color_frame()
        if not d or not col:
            raise DriverError("RealSense: a frameset without depth or colour")
        for f in self._filters:  # on the aligned depth (filters keep its size and intrinsics)
            d = f.process(d).as_depth_frame()
        del rs
        k = col.profile.as_video_stream_profile().intrinsics
        raw = np.asanyarray(d.get_data()).astype(np.float32)
        depth_m = raw * np.float32(self._scale)
        depth_m[raw == 0] = np.nan
        return RgbdFrame(
            color=np.ascontiguousarray(np.asanyarray(col.get_data()), dtype=np.uint8),
            depth_m=depth_m,
            intrinsics=CameraIntrinsics(k.fx, k.fy, k.ppx, k.ppy, k.width, k.height),
            T_base_camera=T_base_camera if T_base_camera is not None else self.T_base_camera,
            timestamp_s=float(col.get_timestamp()) / 1000.0,
            source=f"realsense {self._serial}".strip(),
        )

    def disconnect(self) -> None:
        if self._pipe is not None:
            try:
                self._pipe.stop()
            except RuntimeError:
                pass
            self._pipe = None
