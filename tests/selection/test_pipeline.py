"""Algorithm 1 end to end: against Open3D, its safety properties, and degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from selection.config import SelectionConfig
from selection.pipeline import CloudIn, Selection, select_cleaning_points, select_open3d
from selection.voxels import voxel_cells
from tests.annotations import load, object_points
from uvd.errors import SelectionError

pytestmark = pytest.mark.fast

FRAMES = ["table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox"]
CFG = SelectionConfig()


def clouds(perceived, name):
    r = perceived[name]
    return (
        CloudIn(r.target_cloud.points, r.target_cloud.pixel_index),
        CloudIn(r.nontarget_cloud.points, r.nontarget_cloud.pixel_index),
        (r.frame.height, r.frame.width),
        r.frame.intrinsics.fx,
    )


def check_properties(
    sel: Selection, target: CloudIn, nontarget: CloudIn, cfg: SelectionConfig
) -> None:
    """What every result must satisfy, whatever the input."""
    # every cleaning point is a point of the input target cloud, with its pixel
    assert np.array_equal(sel.points, target.points[sel.target_index])
    assert np.array_equal(sel.pixel_index, target.pixel_index[sel.target_index])
    # none lies within the buffer of any down-sampled non-target point...
    if len(sel.points) and len(sel.nontarget_down):
        d, _ = cKDTree(sel.nontarget_down).query(sel.points)
        assert d.min() >= cfg.buffer
    # ...and the down-sampled non-target points are real non-target points
    if len(sel.nontarget_down):
        d, _ = cKDTree(nontarget.points[np.isfinite(nontarget.points).all(axis=1)]).query(
            sel.nontarget_down
        )
        assert d.max() == 0.0
    # no two share a v_t voxel; nothing beyond reach
    cells = {tuple(c) for c in voxel_cells(sel.points, cfg.voxel_target_m, sel.target_grid_lo)}
    assert len(cells) == len(sel.points)
    if len(sel.points):
        r = np.linalg.norm(sel.points - np.asarray(cfg.reach_origin_m), axis=1)
        assert r.max() <= cfg.max_reach_m
        assert np.allclose(np.linalg.norm(sel.normals, axis=1), 1.0)
    assert sel.normals.shape == sel.points.shape


@pytest.mark.slow  # Open3D's reference pipeline in full on both frames (half a minute)
@pytest.mark.parametrize("name", FRAMES)
def test_exact_path_equals_open3d_reference(perceived, name: str) -> None:
    t, nt, shape, fx = clouds(perceived, name)
    cfg = SelectionConfig(sor_method="exact")
    ours = select_cleaning_points(t, nt, shape, np.zeros(3), fx, cfg)
    ref_idx, ref_normals = select_open3d(t, nt, np.zeros(3), cfg)
    assert len(ours.target_index) > 0
    assert np.array_equal(np.sort(ours.target_index), np.sort(ref_idx))
    a, b = ours.normals[np.argsort(ours.target_index)], ref_normals[np.argsort(ref_idx)]
    cos = (a * b).sum(axis=1)
    assert (cos > 0).all()  # both face the camera
    # the same neighbourhood (all inliers within normal_radius_m; uvd samples it through its
    # pixel window): measured 0.16 deg (mug) and 1.31 deg (carpet) apart at most
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 3.0
    check_properties(ours, t, nt, cfg)


@pytest.mark.parametrize("name", FRAMES)
def test_image_path_properties_and_closeness_to_open3d(perceived, name: str) -> None:
    t, nt, shape, fx = clouds(perceived, name)
    ours = select_cleaning_points(t, nt, shape, np.zeros(3), fx, CFG)
    check_properties(ours, t, nt, CFG)
    ref_idx, _ = select_open3d(t, nt, np.zeros(3), CFG)
    # the approximate SOR flips a few boundary points; a voxel holding one then may pick
    # another nearest-to-centroid point, but the voxels chosen are nearly all the same. The
    # ones that differ (carpet: 9 of 134, measured) are voxels at the buffer's edge whose
    # chosen point falls on the other side of the 70 mm rule; the buffer itself is checked
    # above (never weaker than exact)
    mine = {tuple(c) for c in voxel_cells(ours.points, CFG.voxel_target_m, ours.target_grid_lo)}
    theirs = {
        tuple(c) for c in voxel_cells(t.points[ref_idx], CFG.voxel_target_m, ours.target_grid_lo)
    }
    assert len(mine & theirs) / len(mine | theirs) >= 0.9
    d, _ = cKDTree(t.points[ref_idx]).query(ours.points)
    # and almost every cleaning point has the reference's within a voxel (carpet: 130 of 132;
    # the other two sit in buffer-edge voxels the reference dropped)
    assert np.median(d) < 0.005 and (d < CFG.voxel_target_m).mean() >= 0.97
    # every cleaning point faces the camera
    assert ((ours.normals * -ours.points).sum(axis=1) > 0).all()


@pytest.mark.parametrize("name", FRAMES)
def test_buffer_holds_against_the_annotated_objects(perceived, frames, name: str) -> None:
    """The default filter keeps every cleaning point at least v_t - v_nt from the objects."""
    t, nt, shape, fx = clouds(perceived, name)
    sel = select_cleaning_points(t, nt, shape, np.zeros(3), fx, CFG)
    f = frames[name]
    obj = object_points(load(name), f.points_camera(), f.valid_depth())
    d, _ = cKDTree(obj).query(sel.points)
    assert d.min() >= CFG.voxel_target_m - CFG.voxel_nontarget_m, d.min()


def organized(seed: int, h: int = 36, w: int = 48) -> tuple[CloudIn, CloudIn]:
    """A random organized cloud: a tilted noisy plane (target) with random blobs on it."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    z = 0.6 + 0.004 * v + rng.normal(0, 0.002, (h, w))
    z[rng.random((h, w)) < 0.05] = np.nan
    blob = np.zeros((h, w), bool)
    for _ in range(rng.integers(0, 4)):
        cy, cx, r = rng.integers(0, h), rng.integers(0, w), rng.integers(1, 6)
        blob |= (v - cy) ** 2 + (u - cx) ** 2 <= r * r
    z[blob] -= 0.05
    pts = np.stack([(u - w / 2) * z / 60.0, (v - h / 2) * z / 60.0, z], axis=2).reshape(-1, 3)
    idx = np.arange(h * w)
    ti, ni = idx[~blob.ravel()], idx[blob.ravel()]
    return CloudIn(pts[ti], ti), CloudIn(pts[ni], ni)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 100_000),
    method=st.sampled_from(["image", "exact"]),
    vt=st.floats(0.01, 0.1),
    reach=st.floats(0.3, 1.5),
)
def test_properties_on_random_clouds(seed: int, method: str, vt: float, reach: float) -> None:
    t, nt = organized(seed)
    cfg = SelectionConfig(
        sor_method=method,
        voxel_target_m=vt,
        voxel_nontarget_m=min(0.01, vt),
        max_reach_m=reach,
        sor_nb_neighbors=30,
        sor_calib_samples=50,
    )
    sel = select_cleaning_points(t, nt, (36, 48), np.zeros(3), 60.0, cfg)
    check_properties(sel, t, nt, cfg)


def test_degenerate_inputs() -> None:
    t, nt = organized(3)
    none = CloudIn(np.zeros((0, 3)), np.zeros(0, np.int64))
    assert len(select_cleaning_points(none, nt, (36, 48), np.zeros(3), 60.0, CFG).points) == 0
    far = SelectionConfig(max_reach_m=0.1)  # everything beyond reach
    assert len(select_cleaning_points(t, nt, (36, 48), np.zeros(3), 60.0, far).points) == 0
    all_nan = CloudIn(np.full((5, 3), np.nan), np.arange(5))
    assert len(select_cleaning_points(all_nan, nt, (36, 48), np.zeros(3), 60.0, CFG).points) == 0
    s = select_cleaning_points(t, none, (36, 48), np.zeros(3), 60.0, CFG)  # nothing to avoid
    assert len(s.points) > 0 and len(s.nontarget_down) == 0
    with_nan = CloudIn(np.vstack([t.points, [[np.nan, 0, 0]]]), np.append(t.pixel_index, 0))
    check_properties(
        select_cleaning_points(with_nan, nt, (36, 48), np.zeros(3), 60.0, CFG), with_nan, nt, CFG
    )
    with pytest.raises(SelectionError, match="N x 3"):
        CloudIn(np.zeros((4, 2)), np.zeros(4, np.int64))
    with pytest.raises(SelectionError, match="one entry per point"):
        CloudIn(np.zeros((4, 3)), np.zeros(3, np.int64))
