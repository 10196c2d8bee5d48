"""`uvd perceive` and `uvd bench perception` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import numpy as np

from uvd.frame import CameraIntrinsics, RgbdFrame

pytestmark = pytest.mark.slow


def uvd(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout
    )


def test_perceive_writes_every_output(tmp_path: Path, shared_frame_paths, stack) -> None:
    src = shared_frame_paths["table_scene_mug_stereo_textured.pcd"]
    out = tmp_path / "o"
    r = uvd("perceive", str(src), "--prompt", "table", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    names = {p.name for p in out.iterdir()}
    assert names == {
        "overlay.png",
        "target_mask.png",
        "nontarget_mask.png",
        "target_points.npy",
        "nontarget_points.npy",
        "summary.json",
        "cleaning_points.csv",
        "buffer_points.npy",
        "dose_points.npy",  # the table's rim the erosion cut off joins the dose's surface
    }
    for m in ("target_mask.png", "nontarget_mask.png"):
        img = cv2.imread(str(out / m), cv2.IMREAD_UNCHANGED)
        assert img.shape == (480, 640) and img.dtype == np.uint8 and set(np.unique(img)) <= {0, 255}
    assert cv2.imread(str(out / "overlay.png")).shape == (480, 640, 3)
    s = json.loads((out / "summary.json").read_text())
    pts = np.load(out / "target_points.npy")
    assert pts.shape == (s["counts"]["target_points"], 3)
    assert np.load(out / "nontarget_points.npy").shape[0] == s["counts"]["nontarget_points"]
    # the buffer's points (selection.buffer_from: objects) are some of the non-target points
    buf = np.load(out / "buffer_points.npy")
    assert buf.shape == (s["counts"]["selection_nontarget_down"], 3)
    dose = np.load(out / "dose_points.npy")
    assert len(dose) > len(pts) and np.array_equal(dose[: len(pts)], pts)
    assert s["counts"]["target_mask_px"] == int(
        (cv2.imread(str(out / "target_mask.png"), 0) > 0).sum()
    )
    assert {"detect_target", "encode", "decode_target", "masks", "clouds", "total"} <= set(
        s["timings_ms"]
    )
    assert s["model_files"]["segmenter_encoder"]["sha256"].startswith("18348d14")
    assert s["parameters"]["perception"]["masks"]["target_box_threshold"] == 0.35
    rows = (out / "cleaning_points.csv").read_text().splitlines()
    assert rows[0] == "x,y,z,nx,ny,nz"
    cp = np.loadtxt(out / "cleaning_points.csv", delimiter=",", skiprows=1, ndmin=2)
    assert len(cp) == s["counts"]["selection_cleaning_points"] > 0
    assert np.allclose(np.linalg.norm(cp[:, 3:], axis=1), 1.0, atol=1e-5)
    all_pts = np.load(out / "target_points.npy")
    d = np.linalg.norm(all_pts[None, :, :] - cp[:, None, :3], axis=2).min(axis=1)
    assert d.max() < 1e-5  # every cleaning point is a point of the target cloud (csv rounding)
    assert "select" in s["timings_ms"]
    assert r.stdout == ""  # --quiet


def test_perceive_user_errors_are_one_line_exit_2(tmp_path: Path) -> None:
    r = uvd(
        "perceive", str(tmp_path / "none.pcd"), "--prompt", "table", "--out", str(tmp_path / "o")
    )
    assert r.returncode == 2 and "no such file" in r.stderr and "Traceback" not in r.stderr
    r = uvd("perceive", "x.pcd", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "--prompt" in r.stderr
    assert not (tmp_path / "o").exists()  # nothing written for bad input


def test_missing_model_is_a_clear_error(tmp_path: Path, shared_frame_paths) -> None:
    c = tmp_path / "c.yaml"
    c.write_text(f"perception:\n  segmenter:\n    encoder_path: {tmp_path}/nope.onnx\n")
    src = shared_frame_paths["table_scene_mug_stereo_textured.pcd"]
    r = uvd(
        "perceive",
        str(src),
        "--prompt",
        "table",
        "--out",
        str(tmp_path / "o"),
        "--config",
        str(c),
        "--quiet",
    )
    assert r.returncode == 2 and "encoder model missing" in r.stderr and "make models" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_bench_perception_json(stack) -> None:
    r = uvd("bench", "perception", "--json", "--runs", "1")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    names = {c["name"] for c in res["cases"]}
    assert names == {"table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox"}
    for c in res["cases"]:
        assert c["total_ms"] > 0 and c["total_ms"] >= max(c["stages_ms"].values())
        assert {"encode", "decode_target", "masks", "clouds"} <= set(c["stages_ms"])


def test_bench_selection_json(stack) -> None:
    # the exact path and Open3D's on three frames (about 30 s idle; a fresh clone compiles the
    # kernels first): beside a suite and a soak it ran past 300 s
    r = uvd("bench", "selection", "--json", "--runs", "1", timeout=1200)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    names = [c["name"] for c in res["cases"]]
    assert names == [
        "table_scene_mug_stereo_textured",
        "milk_cartoon_all_small_clorox",
        "synthetic_table_1280x720",
    ]
    for c in res["cases"]:
        assert c["points_in"] > 100_000 and c["ours_ms"] > 0 and c["open3d_ms"] > 0
        assert c["speedup"] == pytest.approx(c["open3d_ms"] / c["ours_ms"], rel=0.05)
        assert c["cleaning_points"] > 0


def _flat_frame(h: int, w: int) -> RgbdFrame:
    """A black frame 1 m deep: what the fake detectors and segmenters below look at."""
    return RgbdFrame(
        np.zeros((h, w, 3), np.uint8),
        np.full((h, w), 1.0, np.float32),
        CameraIntrinsics(150.0, 150.0, 80.0, 60.0, w, h),
    )


def test_perceive_joins_the_detectors_own_pixels_to_the_segmenters_masks() -> None:
    """``Detection.mask``: ORed into the decoded mask of its box (the target's, the objects');
    ``segment=False``: the mask is the answer and the segmenter is not asked."""
    from typing import Any, cast

    from app.config import load_config
    from app.perceive import PerceptionStack, perceive
    from perception.detection import Detection

    h, w = 120, 160
    frame = _flat_frame(h, w)
    bars = np.zeros((h, w), bool)
    bars[20:100, 10:150] = True  # the detector's rail, more than the segmenter keeps
    tube = np.zeros((h, w), bool)
    tube[50:70, 70:80] = True  # a piece the segmenter must not be asked about

    class Seg:
        decoded: list[tuple[float, ...]] = []

        def encode(self, image: Any) -> None:
            return None

        def decode(self, emb: Any, d: Detection) -> np.ndarray:
            self.decoded.append(d.box_xyxy)
            out = np.zeros((h, w), bool)
            out[20:40, 10:150] = True  # the bars' top faces only
            return out

    class Det:
        name = "fake"

        def detect(self, frame: Any, phrase: str, thr: float, role: str = "target") -> list:
            if role == "target":
                return [Detection((10.0, 20.0, 150.0, 100.0), 1.0, phrase, mask=bars)]
            if role == "nontarget":
                return [Detection((70.0, 50.0, 80.0, 70.0), 1.0, phrase, mask=tube, segment=False)]
            return []

    seg = Seg()
    res = perceive(frame, "railing", PerceptionStack(Det(), cast(Any, seg)), load_config())
    m = res.masks
    assert (m.target_raw == bars).all()  # the segmenter's top faces OR the detector's bars
    assert m.objects[tube].all() and not (m.target & tube).any()
    assert seg.decoded == [(10.0, 20.0, 150.0, 100.0)]  # the tube's box was never decoded
    with pytest.raises(ValueError, match="needs its mask"):
        Detection((0.0, 0.0, 1.0, 1.0), 1.0, "x", segment=False)


def test_a_detections_region_keeps_the_segmenters_mask_to_it() -> None:
    """``Detection.within``: the segmenter's mask for the box is cut to it before the
    detector's own pixels are ORed in (a rail's box spans the bed's side below it)."""
    from typing import Any, cast

    from app.config import load_config
    from app.perceive import PerceptionStack, perceive
    from perception.detection import Detection

    h, w = 120, 160
    frame = _flat_frame(h, w)
    bars = np.zeros((h, w), bool)
    bars[20:30, 10:150] = True
    band = np.zeros((h, w), bool)
    band[10:60, :] = True  # the rail's height band: the bed's side below it is not

    class Seg:
        def encode(self, image: Any) -> None:
            return None

        def decode(self, emb: Any, d: Detection) -> np.ndarray:
            out = np.zeros((h, w), bool)
            out[15:110, 5:155] = True  # the bars, the gap and the bed's side below
            return out

    class Det:
        name = "fake"

        def detect(self, frame: Any, phrase: str, thr: float, role: str = "target") -> list:
            if role == "target":
                return [Detection((10.0, 20.0, 150.0, 30.0), 1.0, phrase, mask=bars, within=band)]
            return []

    res = perceive(frame, "railing", PerceptionStack(Det(), cast(Any, Seg())), load_config())
    raw = res.masks.target_raw
    assert raw[bars].all() and not raw[~band].any()
    assert raw[15:60, 5:155].all()  # inside the band the segmenter's mask stands
    with pytest.raises(ValueError, match="within must be a 2-D bool"):
        Detection((0.0, 0.0, 1.0, 1.0), 1.0, "x", within=np.zeros((2, 2), np.uint8))
