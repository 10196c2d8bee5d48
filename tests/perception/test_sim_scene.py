"""Perception and selection on the simulated kiosk scene, scored against its ground-truth
labels: the flat objects (a phone lying down, eyeglasses) must be kept out like the tall ones."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from app.config import PROJECT_HOME, load_config
from app.perceive import build_stack, perceive
from app.select_stage import select
from drivers.sim_camera import TARGET
from planning.capture import capture_configuration
from planning.planner import build_arm, build_world

# the whole perception and selection of a rendered kiosk scene: an integration test
pytestmark = pytest.mark.slow


def wrist_camera_pose(cfg: Any) -> NDArray[np.float64]:
    """The wrist camera's pose (base frame) at the config's capture viewpoint, by IK."""
    arm = build_arm(cfg.planning)
    q = capture_configuration(
        arm,
        build_world(arm, cfg.planning, None),
        cfg.run.capture.look_from_m,
        cfg.run.capture.look_at_m,
        np.asarray(cfg.planning.home_q),
    )
    pose: NDArray[np.float64] = arm.pose(q, "camera")
    return pose


def run_kiosk(color_outliers: bool = True):
    from app.sim_source import SimCameraSource

    cfg = load_config(PROJECT_HOME / "config" / "kiosk.yaml")
    if not color_outliers:
        g = cfg.perception.detector.geometric.model_copy(update={"color_outliers": False})
        det = cfg.perception.detector.model_copy(update={"geometric": g})
        cfg = cfg.model_copy(
            update={"perception": cfg.perception.model_copy(update={"detector": det})}
        )
    cam = SimCameraSource(cfg)
    frame = cam.capture(wrist_camera_pose(cfg))
    labels = cam.cam.last_labels
    res = perceive(frame, cfg.run.prompt, build_stack(cfg), cfg)
    sel, _ = select(res, cfg)
    return cfg, frame, labels, res, sel


@pytest.fixture(scope="module")
def kiosk():
    return run_kiosk()


def test_every_object_is_out_of_the_target_and_buffered(kiosk) -> None:
    cfg, frame, labels, res, sel = kiosk
    objects = sorted(set(np.unique(labels)) - {0, TARGET})
    assert len(objects) == 3  # thermometer, phone, eyeglasses
    assert len(sel.points) >= 5  # the free table is still cleaned (9 on the kiosk tray)
    cam_pts = frame.points_camera()
    T = np.asarray(frame.T_base_camera)
    for lab in objects:
        m = labels == lab
        # at most 2% of an object's pixels in the target mask (its rim, where depth and colour blur)
        assert (res.masks.target & m).sum() <= 0.02 * m.sum(), lab
        p = cam_pts[m & frame.valid_depth()]
        p = p @ T[:3, :3].T + T[:3, 3]
        d, _ = cKDTree(p).query(sel.points)
        # every cleaning point keeps the buffer from the object's true points, less a
        # centimetre (the non-target points are the 10 mm voxels of what the camera saw)
        assert d.min() >= cfg.selection.buffer - cfg.selection.voxel_nontarget_m, lab


def test_without_the_colour_cue_depth_still_keeps_the_flat_phone_out() -> None:
    """The phone (8 mm) is under ``min_object_height_m`` (10 mm), but over the scatter test's
    max(5 mm, 4 x the plane's noise): depth alone keeps it out of the target (it needed the
    colour cue before issue 20's clear-object test)."""
    _, _, labels, res, _ = run_kiosk(color_outliers=False)
    phone = labels == 3
    assert phone.sum() > 1000
    assert (res.masks.target & phone).sum() <= 0.02 * phone.sum()
