"""Viewpoints over a target larger than one frame: the cells, the greedy cover, reachability."""

from __future__ import annotations

import numpy as np
import pytest

from planning.capture import capture_configuration
from planning.config import PlanningConfig
from planning.planner import build_arm, build_world
from planning.viewpoints import View, in_frustum, plan_views, surface_cells
from uvd.frame import CameraIntrinsics

pytestmark = pytest.mark.fast

K = CameraIntrinsics(615.0, 615.0, 319.5, 239.5, 640, 480)
EYE, AT = (0.35, 0.0, 0.8), (0.85, 0.0, 0.0)


def first_view(table: tuple[float, float, float, float]):
    """The arm at the capture pose, the view from it, and the table's points in that view
    (a grid on z = 0 over ``table``: x0, x1, y0, y1) with the ones on the frame's border."""
    cfg = PlanningConfig()
    arm = build_arm(cfg)
    world = build_world(arm, cfg, None)
    q = capture_configuration(arm, world, EYE, AT, np.asarray(cfg.home_q))
    T = arm.pose(q, "camera")
    v = View(T, K)
    x0, x1, y0, y1 = table
    gx, gy = np.meshgrid(np.arange(x0, x1, 0.005), np.arange(y0, y1, 0.005))
    p = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    seen = in_frustum(p, v, margin=0.0)
    inner = in_frustum(p, v, margin=0.02)
    return arm, world, q, v, p[seen], (seen & ~inner)[seen]


def test_a_table_wider_than_the_frame_gets_views_toward_its_unseen_ends() -> None:
    arm, world, q, v, pts, edge = first_view((0.5, 1.1, -0.6, 0.6))
    assert edge.any() and pts[:, 1].max() < 0.55  # the frame cuts the table off at both ends
    cells = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    assert cells.unseen_m2 > 0.05
    assert np.allclose(cells.normal, [0, 0, 1], atol=1e-6)
    # candidates lie beyond the frame, in reach, never nearer the base than 0.4 m
    c = cells.centers[cells.candidate]
    assert (np.linalg.norm(c, axis=1) <= 1.3).all()
    assert (np.linalg.norm(c[:, :2], axis=1) >= 0.4 - 1e-9).all()
    assert not in_frustum(c, v, margin=0.0).any()
    vp = plan_views(cells, v, 1, 4, 0.01, arm, world, q)
    assert 1 <= len(vp.views) <= 3
    assert vp.unseen_after_m2 < cells.unseen_m2
    gains = [w.gain_m2 for w in vp.views]
    assert gains == sorted(gains, reverse=True)  # greedy: each adds no more than the last
    ys = [w.target[1] for w in vp.views[:2]]
    assert max(ys) > 0.3 and min(ys) < -0.3  # one toward each end
    for w in vp.views:
        assert not world.in_collision(w.q)  # reachable and collision-free
        assert np.allclose(arm.pose(w.q, "camera"), w.T_base_camera)
        assert np.allclose(w.T_base_camera[:3, 3], w.eye, atol=1e-4)


def test_a_table_inside_the_frame_needs_no_more_views() -> None:
    arm, world, q, v, pts, edge = first_view((0.62, 1.0, -0.25, 0.25))
    assert not edge.any()
    cells = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    assert cells.unseen_m2 == 0.0 and cells.observed_m2 > 0.1
    vp = plan_views(cells, v, 1, 4, 0.01, arm, world, q)
    assert vp.views == () and vp.unseen_after_m2 == 0.0


def test_max_views_and_min_gain_stop_the_cover() -> None:
    arm, world, q, v, pts, edge = first_view((0.5, 1.1, -0.6, 0.6))
    cells = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    assert len(plan_views(cells, v, 1, 2, 0.0, arm, world, q).views) == 1
    assert plan_views(cells, v, 4, 4, 0.0, arm, world, q).views == ()
    assert plan_views(cells, v, 1, 4, 10.0, arm, world, q).views == ()


def test_cells_out_of_reach_are_no_candidates() -> None:
    arm, world, q, v, pts, edge = first_view((0.5, 1.1, -0.6, 0.6))
    full = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    short = surface_cells(pts, edge, [v], np.zeros(3), 0.9)
    assert short.unseen_m2 < full.unseen_m2
    assert (np.linalg.norm(short.centers[short.candidate], axis=1) <= 0.9).all()


def test_each_view_is_scored_with_the_roll_it_is_taken_at() -> None:
    arm, world, q, v, pts, edge = first_view((0.5, 1.1, -0.6, 0.6))
    cells = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    vp = plan_views(cells, v, 1, 2, 0.01, arm, world, q)
    (w,) = vp.views
    normals = np.tile(cells.normal, (len(cells.centers), 1))
    sees = in_frustum(cells.centers, View(w.T_base_camera, K), normals)
    todo = cells.candidate & ~cells.seen
    assert w.gain_m2 == pytest.approx(np.count_nonzero(sees & todo) * cells.cell_area_m2)


def test_a_view_framed_like_one_that_gave_nothing_is_not_taken() -> None:
    arm, world, q, v, pts, edge = first_view((0.5, 1.1, -0.6, 0.6))
    cells = surface_cells(pts, edge, [v], np.zeros(3), 1.3)
    (w,) = plan_views(cells, v, 1, 2, 0.01, arm, world, q).views
    (w2,) = plan_views(cells, v, 1, 2, 0.01, arm, world, q, avoid=(w.T_base_camera,)).views
    a, b = w.T_base_camera, w2.T_base_camera
    # not framed alike anywhere (nor the same frame upside down: a roll of 180 deg)
    assert not (abs(a[:3, 0] @ b[:3, 0]) > 0.96 and a[:3, 2] @ b[:3, 2] > 0.96)
    assert w2.gain_m2 <= w.gain_m2


def test_a_steep_target_is_looked_at_from_the_first_views_side_not_level() -> None:
    """A rail's bars fit a vertical plane: further views keep the first view's direction
    (from above), none looks level along the plane's normal."""
    from planning.viewpoints import candidate_poses

    cfg = PlanningConfig()
    arm = build_arm(cfg)
    world = build_world(arm, cfg, None)
    q = capture_configuration(arm, world, (0.3, 0.0, 0.65), (0.66, 0.0, -0.05), cfg.home_q)
    v = View(arm.pose(q, "camera"), K)
    gy, gz = np.meshgrid(np.arange(-1.0, 1.0, 0.005), np.arange(-0.15, 0.05, 0.005))
    p = np.stack([np.full(gy.size, 0.62), gy.ravel(), gz.ravel()], axis=1)
    seen = in_frustum(p, v, margin=0.0)
    edge = (seen & ~in_frustum(p, v, margin=0.02))[seen]
    cells = surface_cells(p[seen], edge, [v], np.zeros(3), 1.3)
    assert abs(cells.normal[2]) < 0.2 and cells.unseen_m2 > 0
    poses = candidate_poses(cells, v)
    assert poses
    for eye, tgt in poses:
        d = (tgt - eye) / np.linalg.norm(tgt - eye)
        assert np.allclose(d, v.T_base_camera[:3, 2], atol=1e-9)  # the first view's axis
