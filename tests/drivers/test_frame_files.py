from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.frame_files import load_frame, recover_intrinsics, save_frame_folder
from uvd.errors import FrameError
from uvd.frame import CameraIntrinsics, RgbdFrame

pytestmark = pytest.mark.fast


def test_pcd_intrinsics_recovered_by_least_squares(frames) -> None:
    carpet = frames["milk_cartoon_all_small_clorox"].intrinsics
    assert carpet.fx == pytest.approx(525.0, abs=0.01) and carpet.fy == pytest.approx(
        525.0, abs=0.01
    )
    assert (carpet.cx, carpet.cy) == (
        pytest.approx(319.5, abs=0.01),
        pytest.approx(239.5, abs=0.01),
    )
    mug = frames["table_scene_mug_stereo_textured"].intrinsics
    assert mug.fx == pytest.approx(964.4, abs=0.5) and mug.cx == pytest.approx(319.8, abs=0.5)
    assert mug.cy == pytest.approx(223.4, abs=0.5)


def test_pcd_frame_matches_its_points(frames) -> None:
    import open3d as o3d

    from app.config import shared_frames_dir

    f = frames["milk_cartoon_all_small_clorox"]
    raw = o3d.t.io.read_point_cloud(str(shared_frames_dir() / "milk_cartoon_all_small_clorox.pcd"))
    xyz = raw.point["positions"].numpy().reshape(480, 640, 3)
    assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
    assert np.array_equal(np.isnan(f.depth_m), np.isnan(xyz[..., 2]))
    back = f.points_camera()
    ok = np.isfinite(xyz[..., 2])
    assert np.abs(back[ok] - xyz[ok]).max() < 1e-4  # metres: the pinhole fit reproduces x, y
    assert ok.sum() == 241407


def test_folder_round_trip(tmp_path: Path, frames) -> None:
    f = frames["table_scene_mug_stereo_textured"]
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    g = RgbdFrame(f.color.copy(), f.depth_m.copy(), f.intrinsics, T_base_camera=T)
    save_frame_folder(g, tmp_path / "fr")
    h = load_frame(tmp_path / "fr")
    assert np.array_equal(h.color, f.color)
    assert np.array_equal(np.isnan(h.depth_m), np.isnan(f.depth_m))
    ok = np.isfinite(f.depth_m)
    assert np.abs(h.depth_m[ok] - f.depth_m[ok]).max() <= 0.0005 + 1e-6
    assert h.intrinsics == f.intrinsics
    assert h.T_base_camera is not None and np.allclose(h.T_base_camera, T)


def _folder(
    tmp: Path, w: int = 8, h: int = 6, depth: np.ndarray | None = None, meta: dict | None = None
) -> Path:
    d = tmp / "f"
    d.mkdir(exist_ok=True)
    cv2.imwrite(str(d / "color.png"), np.zeros((h, w, 3), np.uint8))
    cv2.imwrite(
        str(d / "depth.png"), depth if depth is not None else np.full((h, w), 1000, np.uint16)
    )
    (d / "intrinsics.json").write_text(
        json.dumps(meta or {"fx": 5, "fy": 5, "cx": 4, "cy": 3, "depth_scale": 0.001})
    )
    return d


@pytest.mark.parametrize(
    ("breakage", "message"),
    [
        ("no_intrinsics", "intrinsics.json: missing"),
        ("bad_json", "not valid JSON"),
        ("unknown_key", "unknown key 'k'"),
        ("bad_fx", "'fx' must be a number"),
        ("zero_scale", "'depth_scale' must be > 0"),
        ("no_color", "color.png: missing"),
        ("corrupt_color", "not a readable image"),
        ("8bit_depth", "16-bit"),
        ("size_mismatch", "must match"),
        ("no_valid_depth", "no valid depth pixel"),
    ],
)
def test_folder_errors(tmp_path: Path, breakage: str, message: str) -> None:
    d = _folder(tmp_path)
    meta = {"fx": 5, "fy": 5, "cx": 4, "cy": 3, "depth_scale": 0.001}
    if breakage == "no_intrinsics":
        (d / "intrinsics.json").unlink()
    elif breakage == "bad_json":
        (d / "intrinsics.json").write_text("{fx: ")
    elif breakage == "unknown_key":
        (d / "intrinsics.json").write_text(json.dumps({**meta, "k": 1}))
    elif breakage == "bad_fx":
        (d / "intrinsics.json").write_text(json.dumps({**meta, "fx": "5"}))
    elif breakage == "zero_scale":
        (d / "intrinsics.json").write_text(json.dumps({**meta, "depth_scale": 0}))
    elif breakage == "no_color":
        (d / "color.png").unlink()
    elif breakage == "corrupt_color":
        (d / "color.png").write_bytes(b"\x89PNG garbage")
    elif breakage == "8bit_depth":
        cv2.imwrite(str(d / "depth.png"), np.full((6, 8), 10, np.uint8))
    elif breakage == "size_mismatch":
        cv2.imwrite(str(d / "depth.png"), np.full((5, 8), 1000, np.uint16))
    elif breakage == "no_valid_depth":
        cv2.imwrite(str(d / "depth.png"), np.zeros((6, 8), np.uint16))
    with pytest.raises(FrameError, match=message):
        load_frame(d)


def test_pcd_errors(tmp_path: Path, shared_frame_paths) -> None:
    with pytest.raises(FrameError, match="no such file"):
        load_frame(tmp_path / "missing.pcd")
    (tmp_path / "junk.pcd").write_bytes(b"hello")
    with pytest.raises(FrameError, match="not a PCD file"):
        load_frame(tmp_path / "junk.pcd")
    src = shared_frame_paths["milk_cartoon_all_small_clorox.pcd"].read_bytes()
    (tmp_path / "cut.pcd").write_bytes(src[: len(src) // 3])
    with pytest.raises(FrameError, match="corrupt"):
        load_frame(tmp_path / "cut.pcd")
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(FrameError, match="unsupported input"):
        load_frame(tmp_path / "x.txt")


def test_frame_type_validates() -> None:
    k = CameraIntrinsics(5, 5, 2, 2, 4, 3)
    with pytest.raises(FrameError, match="differ in size"):
        RgbdFrame(np.zeros((3, 5, 3), np.uint8), np.ones((3, 4), np.float32), k)
    with pytest.raises(FrameError, match="no valid depth"):
        RgbdFrame(np.zeros((3, 4, 3), np.uint8), np.full((3, 4), np.nan, np.float32), k)
    with pytest.raises(FrameError, match="4x4"):
        RgbdFrame(
            np.zeros((3, 4, 3), np.uint8), np.ones((3, 4), np.float32), k, T_base_camera=np.eye(3)
        )
    f = RgbdFrame(np.zeros((3, 4, 3), np.uint8), np.ones((3, 4), np.float32), k)
    with pytest.raises(ValueError):
        f.depth_m[0, 0] = 2.0  # frames are immutable


def test_recover_intrinsics_rejects_non_pinhole() -> None:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0.5, 1.5, (20, 30, 3)).astype(np.float32)
    with pytest.raises(FrameError, match="not a pinhole projection"):
        recover_intrinsics(xyz)
