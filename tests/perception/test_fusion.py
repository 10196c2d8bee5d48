"""The multi-view voxel map: votes, the non-target rule, the virtual view selection runs on."""

from __future__ import annotations

import numpy as np
import pytest

from perception.fusion import DROPPED, NONTARGET, TARGET, Observation, VoxelMap, virtual_view
from uvd.frame import CameraIntrinsics
from uvd.geometry import look_at

pytestmark = pytest.mark.fast

K = CameraIntrinsics(300.0, 300.0, 79.5, 59.5, 160, 120)


def render(T: np.ndarray, planes: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """The depth (H, W) a pinhole at T sees of horizontal rectangles (z, [x0, x1, y0, y1]):
    the nearest hit per pixel (NaN: none)."""
    v, u = np.mgrid[0 : K.height, 0 : K.width].astype(np.float64)
    d_cam = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=2)
    d = d_cam @ T[:3, :3].T
    o = T[:3, 3]
    depth = np.full(u.shape, np.nan)
    for z, (x0, x1, y0, y1) in planes:
        t = (z - o[2]) / d[..., 2]
        p = o + d * t[..., None]
        hit = (
            (t > 0) & (p[..., 0] >= x0) & (p[..., 0] <= x1) & (p[..., 1] >= y0) & (p[..., 1] <= y1)
        )
        depth = np.where(hit & ~(depth < t), t, depth)  # camera z of d is 1: t is the depth
    return depth.astype(np.float32)


def points(T: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(mask & np.isfinite(depth))
    z = depth[v, u].astype(np.float64)
    p = np.stack([(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z], axis=1)
    return p @ T[:3, :3].T + T[:3, 3]


TABLE = (0.0, np.array([0.5, 1.1, -0.4, 0.4]))
BOX = (0.05, np.array([0.78, 0.84, -0.03, 0.03]))  # an object 50 mm tall on the table


def view(eye: tuple[float, float, float], box_as_target: bool) -> Observation:
    """A view of the table with the box on it; ``box_as_target``: this view's masks got the
    box wrong (labelled it target), as a view that cut it off at its border might."""
    T = look_at(eye, (0.8, 0.0, 0.0))
    depth = render(T, [TABLE, BOX])
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    p_all = points(T, depth, np.ones(depth.shape, bool))
    on_box = (p_all[:, 2] > 0.04).reshape(-1)
    valid = np.isfinite(depth).reshape(-1)
    flat = np.zeros(depth.size, bool)
    flat[np.flatnonzero(valid)] = on_box
    box_px = flat.reshape(depth.shape)
    tmask = np.isfinite(depth) & (~box_px | box_as_target)
    nmask = np.isfinite(depth) & box_px & (not box_as_target)
    tp, npts = points(T, depth, tmask), points(T, depth, nmask)
    return Observation(
        tp,
        np.full((len(tp), 3), 200, np.uint8),
        npts,
        np.full((len(npts), 3), 50, np.uint8),
        np.ones(len(npts), bool),
        depth,
        T,
        K,
    )


def label_at(f, p: tuple[float, float, float]) -> int:
    d = np.linalg.norm(f.points - np.asarray(p), axis=1)
    return int(f.label[int(np.argmin(d))])


def test_an_object_seen_as_non_target_in_one_view_only_stays_non_target() -> None:
    m = VoxelMap(0.01)
    m.add(view((0.45, 0.0, 0.7), box_as_target=False))  # sees the box as an object
    m.add(view((0.8, 0.3, 0.7), box_as_target=True))  # two views call it target
    m.add(view((0.8, -0.3, 0.7), box_as_target=True))
    f = m.fuse()
    top = (0.81, 0.0, 0.05)
    i = int(np.argmin(np.linalg.norm(f.points - np.asarray(top), axis=1)))
    assert f.votes_target[i] >= 1 and f.votes_nontarget[i] == 1
    assert f.label[i] == NONTARGET and f.object[i]
    assert label_at(f, (0.6, 0.2, 0.0)) == TARGET  # the table around it
    assert f.counts()["views"] == 3


def test_target_votes_count_one_per_view_and_seen_free_drops_a_stray_voxel() -> None:
    a = view((0.45, 0.0, 0.7), False)
    b = view((0.8, 0.3, 0.7), False)
    # a stray target point floating 0.2 m over the table in view a only; view b sees the
    # table through where it floats
    stray = np.array([[0.7, 0.1, 0.2]])
    a = Observation(
        np.vstack([a.target, stray]),
        np.vstack([a.target_rgb, [[1, 2, 3]]]).astype(np.uint8),
        a.nontarget,
        a.nontarget_rgb,
        a.nontarget_object,
        a.depth_m,
        a.T_base_camera,
        a.intrinsics,
    )
    m = VoxelMap(0.01)
    m.add(a)
    m.add(b)
    f = m.fuse()
    i = int(np.argmin(np.linalg.norm(f.points - stray[0], axis=1)))
    assert np.linalg.norm(f.points[i] - stray[0]) < 1e-9
    assert f.votes_target[i] == 1 and f.votes_free[i] == 1 and f.label[i] == DROPPED
    j = int(np.argmin(np.linalg.norm(f.points - np.array([0.7, 0.1, 0.0]), axis=1)))
    assert f.votes_target[j] == 2 and f.votes_free[j] == 0 and f.label[j] == TARGET
    assert f.votes_target.max() <= 2  # one vote per view however many points a view put in


def test_virtual_view_holds_every_kept_voxel_once_with_its_pixel() -> None:
    m = VoxelMap(0.01)
    m.add(view((0.45, 0.0, 0.7), False))
    m.add(view((0.8, 0.3, 0.7), False))
    f = m.fuse()
    vv = virtual_view(f, m.observations[0].T_base_camera)
    h, w = vv.frame.height, vv.frame.width
    tc, nc = vv.target_cloud, vv.nontarget_cloud
    pix = np.concatenate([tc.pixel_index, nc.pixel_index])
    assert len(np.unique(pix)) == len(pix) and pix.min() >= 0 and pix.max() < h * w
    kept = int(np.count_nonzero(f.label != DROPPED))
    assert len(tc) + len(nc) + vv.hidden == kept
    assert vv.masks.target.reshape(-1)[tc.pixel_index].all()
    assert vv.masks.object_mask.reshape(-1)[nc.pixel_index].all()
    # the clouds re-project to their pixels through the virtual camera
    T, k = vv.frame.T_base_camera, vv.frame.intrinsics
    p = (tc.points - T[:3, 3]) @ T[:3, :3]
    u = np.rint(k.fx * p[:, 0] / p[:, 2] + k.cx).astype(np.int64)
    v = np.rint(k.fy * p[:, 1] / p[:, 2] + k.cy).astype(np.int64)
    assert np.array_equal(v * w + u, tc.pixel_index)
    assert np.allclose(vv.frame.depth_m.reshape(-1)[tc.pixel_index], p[:, 2], atol=1e-5)


def test_an_empty_map_fuses_to_nothing() -> None:
    f = VoxelMap(0.01).fuse()
    assert len(f.points) == 0 and f.counts()["voxels"] == 0
    with pytest.raises(ValueError, match="voxel_m"):
        VoxelMap(0.0)
