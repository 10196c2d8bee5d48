"""Perception on the two real frames, judged against the hand annotations in tests/data."""

from __future__ import annotations

import numpy as np
import pytest

from tests.annotations import load, scores

pytestmark = pytest.mark.fast

FRAMES = ["table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox"]


@pytest.mark.parametrize("name", FRAMES)
def test_objects_excluded_and_surface_kept(perceived, name: str) -> None:
    r = perceived[name]
    ann = load(name)
    s = scores(ann, r.masks.target, r.masks.nontarget)
    for obj in ann.objects:
        assert s[f"{obj}: outside target"] >= 0.95, (obj, s)
        assert s[f"{obj}: inside non-target"] >= 0.70, (obj, s)
    assert s["surface in target"] >= 0.90, s


@pytest.mark.parametrize("name", FRAMES)
def test_clouds_come_from_the_masks(perceived, frames, name: str) -> None:
    r, f = perceived[name], frames[name]
    for cloud, mask in ((r.target_cloud, r.masks.target), (r.nontarget_cloud, r.masks.nontarget)):
        assert len(cloud) > 1000 and cloud.frame_name == "camera"
        v, u = np.divmod(cloud.pixel_index, f.width)
        assert mask[v, u].all()
        assert np.allclose(cloud.points[:, 2], f.depth_m[v, u])
        assert np.isfinite(cloud.points).all()
    assert not np.intersect1d(r.target_cloud.pixel_index, r.nontarget_cloud.pixel_index).size


def test_every_box_decoded_once_and_image_encoded_once(frames, stack) -> None:
    from app.config import load_config
    from app.perceive import perceive

    calls = {"encode": 0, "decode": 0}
    seg = stack.segmenter
    enc, dec = seg.encode, seg.decode

    def count_enc(*a):
        calls["encode"] += 1
        return enc(*a)

    def count_dec(*a):
        calls["decode"] += 1
        return dec(*a)

    seg.encode, seg.decode = count_enc, count_dec
    try:
        r = perceive(frames["milk_cartoon_all_small_clorox"], "floor", stack, load_config())
    finally:
        seg.encode, seg.decode = enc, dec
    boxes = {d.box_xyxy for d in r.target_detections + r.fine_detections + r.nontarget_detections}
    assert calls["encode"] == 1
    assert calls["decode"] == len(boxes)


def test_camera_pose_puts_clouds_in_base_frame(frames, stack) -> None:
    from app.config import load_config
    from app.perceive import perceive
    from uvd.frame import RgbdFrame

    from perception.config import GeometricDetectorConfig
    from perception.geometric import analyse

    f = frames["table_scene_mug_stereo_textured"]
    # a pose that puts the table level: base z along the table's normal (the geometric
    # detector's surface kinds read the base frame), the camera 1 m above the base's origin
    n = analyse(f, GeometricDetectorConfig()).plane[:3]  # toward the camera
    e1 = np.cross([0.0, 1.0, 0.0], n)
    e1 /= np.linalg.norm(e1)
    T = np.eye(4)
    T[:3, :3] = np.stack([e1, np.cross(n, e1), n])  # rows: base axes in the camera frame
    T[:3, 3] = [0.5, 0.0, 1.0]
    g = RgbdFrame(f.color, f.depth_m, f.intrinsics, T_base_camera=T)
    r = perceive(g, "table", stack, load_config())
    assert r.target_cloud.frame_name == "base"
    v, u = np.divmod(r.target_cloud.pixel_index[:100], f.width)
    cam = g.points_camera()[v, u]
    assert np.allclose(r.target_cloud.points[:100], cam @ T[:3, :3].T + T[:3, 3], atol=1e-6)
