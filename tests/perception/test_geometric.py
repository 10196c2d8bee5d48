"""The geometric detector on a synthetic scene with a known plane and known objects."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.config import GeometricDetectorConfig
from perception.geometric import GeometricDetector
from uvd.frame import CameraIntrinsics, RgbdFrame

pytestmark = pytest.mark.fast


def scene() -> RgbdFrame:
    """A camera 1 m above a table, tilted 30 deg; a box and a pencil on the table."""
    h, w = 240, 320
    k = CameraIntrinsics(300, 300, 160, 120, w, h)
    tilt = np.radians(30)
    n = np.array([0, np.cos(tilt), np.sin(tilt)])  # unit normal pointing away from the camera
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u, float)], axis=2)
    # plane: n . p = 1 (1 m from the camera)
    t = 1.0 / (rays @ n)
    depth = np.where(t > 0, t, np.nan)
    depth[90:140, 60:120] *= 0.93  # a box standing on the table (about 7 cm above)
    depth[150:154, 180:300] *= 0.97  # a thin pencil (about 3 cm)
    color = np.full((h, w, 3), 200, np.uint8)
    return RgbdFrame(color, depth.astype(np.float32), k)


def test_finds_plane_and_objects() -> None:
    f = scene()
    det = GeometricDetector(GeometricDetectorConfig(min_object_area_px=50))
    g = det.scene(f)
    assert abs(g.plane[3] - 1.0) < 0.01  # 1 m from the camera
    assert len(g.objects) == 2
    big, thin = g.objects
    assert big.box_xyxy == (60.0, 90.0, 120.0, 140.0)
    assert thin.width_px <= 5
    targets = det.detect(f, "table", 0.35)
    assert len(targets) == 1 and targets[0].score > 0.8
    pos = targets[0].points_xy[targets[0].point_labels == 1]
    neg = targets[0].points_xy[targets[0].point_labels == 0]
    assert len(pos) >= 20 and len(neg) == 2
    for x, y in pos.astype(int):  # no foreground prompt on or near an object
        assert not big.mask[max(0, y - 5) : y + 5, max(0, x - 5) : x + 5].any()
    strings = det.detect(f, "string", 0.2, role="fine")
    assert len(strings) == 1 and strings[0].box_xyxy[0] <= 180
    small = det.detect(f, "accessories", 0.2, role="fine")
    assert len(small) == 2  # both are under 20,000 px
    assert len(det.detect(f, "objects", 0.3, role="nontarget")) == 2


def test_camera_pose_rejects_walls() -> None:
    f = scene()
    T = np.eye(4)  # camera axes = base axes: the table normal is 30 deg from base -y, not z
    g = RgbdFrame(f.color, f.depth_m, f.intrinsics, T_base_camera=T)
    import pytest

    from uvd.errors import PerceptionError

    with pytest.raises(PerceptionError, match="horizontal"):
        GeometricDetector(GeometricDetectorConfig()).scene(g)


def _clear_scene(seen_on_object: float, seed: int = 0) -> RgbdFrame:
    """The table of :func:`scene` with a clear bottle lying on it: over its footprint only
    ``seen_on_object`` of the pixels, at random, get the bottle's depth (4 cm up), the others
    see through to the table (the simulated camera's model of a stereo camera on glass);
    and a seam one pixel wide, 2 cm up, across the table."""
    f = scene()
    rng = np.random.default_rng(seed)
    depth = f.depth_m.copy()
    foot = np.zeros(depth.shape, bool)
    foot[60:100, 180:280] = True
    hit = foot & (rng.random(depth.shape) < seen_on_object)
    depth[hit] *= 0.96
    depth[200, 20:300] *= 0.98
    depth += rng.normal(0.0, 0.0015, depth.shape).astype(np.float32)
    return RgbdFrame(f.color, depth, f.intrinsics)


@pytest.mark.parametrize("share", [0.3, 0.5])
def test_a_clear_object_is_found_by_the_scatter_of_its_depth(share: float) -> None:
    det = GeometricDetector(GeometricDetectorConfig(min_object_area_px=50))
    f = _clear_scene(share)
    objs = det.scene(f).objects
    foot = np.zeros(f.depth_m.shape, bool)
    foot[60:100, 180:280] = True
    clear = [o for o in objs if (o.mask & foot).sum() > 0.5 * o.area_px]
    assert len(clear) == 1
    assert (clear[0].mask & foot).sum() >= 0.9 * foot.sum()  # the whole footprint
    assert (clear[0].mask & ~foot).sum() <= 0.25 * foot.sum()  # a few pixels around it
    # the seam is a line, no blob: no object there
    assert not any(o.mask[200, 40:280].any() for o in objs)
    assert len(det.detect(f, "objects", 0.3, role="nontarget")) == len(objs)


def test_a_bare_noisy_table_has_no_clear_object() -> None:
    f = _clear_scene(0.0)
    g = GeometricDetector(GeometricDetectorConfig(min_object_area_px=50)).scene(f)
    assert len(g.objects) == 2  # the box and the pencil only


def test_a_clear_tube_over_a_bar_stands_proud_of_the_bars_local_surface() -> None:
    from perception.geometric import proud_of_bar

    rng = np.random.default_rng(1)
    h, w = 120, 400
    bar = np.zeros((h, w), bool)
    bar[40:80, :] = True  # a bar's face, slanted: depth grows 2 mm a pixel down
    depth = np.full((h, w), np.nan, np.float32)
    rows = np.arange(h, dtype=np.float32)[:, None]
    depth[bar] = np.broadcast_to(0.9 + 0.002 * (rows - 40), (h, w))[bar]
    tube = np.zeros((h, w), bool)
    tube[40:80, 200:212] = True  # a tube across it: a third of its pixels 8 mm nearer
    depth[tube & (rng.random((h, w)) < 0.35)] -= 0.008
    depth += rng.normal(0.0, 0.001, depth.shape).astype(np.float32)
    proud = proud_of_bar(depth, bar).proud
    assert (proud & tube).sum() >= 0.6 * tube.sum()
    # the slant itself is not proud: nothing beyond the density window's reach on the tube's
    # rim (3 px) is
    near = cv2.dilate(tube.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    assert not (proud & ~near).any()


def _bar_with(strip: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A slanted bar face with a strip across it: 'clear' (12 px, a third of its pixels 8 mm
    nearer, the rest the bar behind), 'flat' (20 px, all 20 mm nearer: a flat thing wider
    than the window) or 'step' (a post's edge: the bar's far half 20 mm deeper, the bar's
    own geometry)."""
    h, w = 120, 400
    bar = np.zeros((h, w), bool)
    bar[40:80, :] = True
    rows = np.arange(h, dtype=np.float32)[:, None]
    depth = np.full((h, w), np.nan, np.float32)
    depth[bar] = np.broadcast_to(0.9 + 0.002 * (rows - 40), (h, w))[bar]
    tube = np.zeros((h, w), bool)
    if strip == "clear":
        tube[40:80, 200:212] = True
        depth[tube & (rng.random((h, w)) < 0.35)] -= 0.008
    elif strip == "flat":
        tube[40:80, 200:220] = True
        depth[tube] -= 0.02
    else:
        tube[40:80, 203:209] = True  # where the step is
        depth[:, 206:] += 0.02
    depth += rng.normal(0.0, 0.001, depth.shape).astype(np.float32)
    return depth, bar, tube


@pytest.mark.parametrize("strip", ["clear", "flat", "step"])
def test_what_stands_proud_of_a_bar_is_kept_off_it_and_told_apart_by_its_median(
    strip: str,
) -> None:
    from perception.geometric import proud_of_bar

    depth, bar, tube = _bar_with(strip, np.random.default_rng(2))
    got = proud_of_bar(depth, bar)
    on = got.proud & tube
    assert on.sum() >= 0.6 * tube.sum()  # every kind stays off the target
    if strip == "clear":  # the bar seen through it: its median lies behind the mean
        assert (got.clear & on).sum() == on.sum()
    else:  # a step's median lies on the mean, a flat strip's too: neither is given to the
        # segmenter as an object (a step is the bar's own geometry)
        assert not (got.clear | got.solid).any()


def test_near_in_plan_is_what_lies_within_reach_of_the_part_seen_from_above() -> None:
    from perception.surfaces import near_in_plan

    h, w = 50, 100
    p = np.zeros((h, w, 3), np.float32)
    p[..., 0] = np.linspace(0.0, 1.0, w, dtype=np.float32)[None, :]
    p[..., 1] = np.linspace(-0.5, 0.5, h, dtype=np.float32)[:, None]
    p[..., 2] = 0.3
    p[0, 0] = np.nan  # no depth: never near
    part = np.zeros((h, w), bool)
    part[24:26, 20:80] = True  # a bar along x at y ~ 0, x 0.2 to 0.8
    near = near_in_plan(p, part, 0.15)
    x, y = p[..., 0], p[..., 1]
    inside = (np.abs(y) <= 0.12) & (x >= 0.23) & (x <= 0.77)
    far = (np.abs(y) >= 0.2) | (x <= 0.02) | (x >= 0.98)
    assert near[part].all() and near[inside].all()
    assert not near[far].any() and not near[0, 0]
