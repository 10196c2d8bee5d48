"""The RealSense driver, without hardware: pyrealsense2's software device records a short
stream (librealsense's own recorder) and the driver plays it back through rs.pipeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.realsense import RealSenseCamera, RealSenseConfig
from uvd.errors import DriverError

pytestmark = pytest.mark.fast

W, H = 640, 480


def record(path: Path, frames: int = 5) -> None:
    import time

    import pyrealsense2 as rs

    sd = rs.software_device()
    depth_s, color_s = sd.add_sensor("Depth"), sd.add_sensor("Color")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.ppx, intr.ppy, intr.fx, intr.fy = W, H, 318.0, 242.0, 615.0, 616.0
    intr.model, intr.coeffs = rs.distortion.none, [0.0] * 5
    profiles = []
    for sensor, kind, fmt, bpp, uid in (
        (depth_s, rs.stream.depth, rs.format.z16, 2, 0),
        (color_s, rs.stream.color, rs.format.rgb8, 3, 1),
    ):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt, vs.intrinsics = (
            kind,
            0,
            uid,
            W,
            H,
            30,
            bpp,
            fmt,
            intr,
        )
        profiles.append(sensor.add_video_stream(vs))
    depth_s.add_read_only_option(rs.option.depth_units, 0.001)
    sd.register_info(rs.camera_info.name, "Intel RealSense D435I")
    sd.register_info(rs.camera_info.serial_number, "000111222")
    sd.create_matcher(rs.matchers.default)
    rec = rs.recorder(str(path), sd)
    sensors = rec.query_sensors()
    for s, p in zip(sensors, profiles, strict=True):
        s.open(p)
        s.start(lambda f: None)
    depth = np.full((H, W), 900, np.uint16)
    depth[:, :100] = 0  # no depth on the left
    color = np.zeros((H, W, 3), np.uint8)
    color[..., 0] = 200
    for k in range(frames):
        for sensor, prof, data, bpp in (
            (depth_s, profiles[0], depth, 2),
            (color_s, profiles[1], color, 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride, f.timestamp = data, bpp, bpp * W, k * 1000.0 / 30
            f.domain, f.frame_number, f.profile = (
                rs.timestamp_domain.hardware_clock,
                k,
                prof.as_video_stream_profile(),
            )
            sensor.on_video_frame(f)
        time.sleep(0.01)
    for s in sensors:
        s.stop()
        s.close()
    del rec, sensors


def test_playback_gives_aligned_frames(tmp_path: Path) -> None:
    path = tmp_path / "d435.db3"
    record(path)
    cam = RealSenseCamera(
        RealSenseConfig(recording=str(path), filters=("spatial",)), T_base_camera=np.eye(4)
    )
    cam.connect()
    f = cam.capture()
    cam.disconnect()
    assert f.color.shape == (H, W, 3) and f.color[0, 0, 0] == 200
    assert f.intrinsics.fx == pytest.approx(615.0) and f.intrinsics.cy == pytest.approx(242.0)
    assert np.isnan(f.depth_m[:, :90]).all()
    assert np.nanmedian(f.depth_m) == pytest.approx(0.9, abs=1e-3)
    assert "000111222" in f.source and f.T_base_camera is not None


def test_clear_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(DriverError, match="not supported"):
        RealSenseCamera(RealSenseConfig(width=800, height=600))
    with pytest.raises(DriverError, match="unknown filters"):
        RealSenseCamera(RealSenseConfig(filters=("sharpen",)))
    cam = RealSenseCamera(RealSenseConfig())
    import pyrealsense2 as rs

    class NoDevices:  # librealsense's context with nothing on the USB bus, camera or not
        def query_devices(self) -> list[object]:
            return []

    monkeypatch.setattr(rs, "context", NoDevices)
    with pytest.raises(DriverError, match="no device connected"):
        cam.connect()
