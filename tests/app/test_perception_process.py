"""Perception and selection in their own process (app.perception_process): the same result as
in this process on a real frame, and a child killed mid-perception is a PerceptionError after
which the next frame gets a new child."""

from __future__ import annotations

import os
import signal
import threading
import time
from typing import Any

import numpy as np
import pytest

from app.config import PROJECT_HOME, load_config
from app.perceive import build_stack, perceive
from app.perception_process import PerceptionProcess
from app.select_stage import select
from drivers.frame_files import load_frame
from tests.perception.test_sim_scene import wrist_camera_pose
from uvd.errors import PerceptionError

pytestmark = pytest.mark.slow

FRAME = PROJECT_HOME / "tests" / "data" / "pcl" / "table_scene_mug_stereo_textured.pcd"


def _setup() -> tuple[Any, Any]:
    cfg = load_config(str(PROJECT_HOME / "config" / "kiosk.yaml"))
    return cfg, load_frame(str(FRAME), T_base_camera=cfg.camera.transform())


def test_the_child_perceives_and_selects_what_this_process_does() -> None:
    cfg, frame = _setup()
    stack = build_stack(cfg)
    here = perceive(frame, cfg.run.prompt, stack, cfg)
    sel_here, _ = select(here, cfg)
    pp = PerceptionProcess(cfg)
    try:
        there, info, _load_ms = pp.perceive(frame)
        sel_there, ms = pp.select(there)
    finally:
        pp.close()
    assert info == stack.info() and info.model_files
    assert np.array_equal(there.masks.target, here.masks.target) and here.masks.target.any()
    assert np.array_equal(there.masks.nontarget, here.masks.nontarget)
    np.testing.assert_array_equal(there.target_cloud.points, here.target_cloud.points)
    np.testing.assert_allclose(sel_there.points, sel_here.points, atol=1e-12)
    assert len(sel_there.points) > 0 and ms > 0.0


def test_a_child_killed_mid_perception_is_a_perception_error_and_the_next_frame_works() -> None:
    cfg, frame = _setup()
    pp = PerceptionProcess(cfg, load=False)
    try:
        box: dict[str, BaseException | object] = {}

        def job() -> None:
            try:
                box["out"] = pp.perceive(frame)
            except BaseException as e:  # noqa: BLE001 - handed to the test
                box["out"] = e

        th = threading.Thread(target=job)
        th.start()
        deadline = time.monotonic() + 60
        while pp.pid() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        pid = pp.pid()
        assert pid is not None
        time.sleep(1.0)  # inside the models' load or the perception (seconds)
        os.kill(pid, signal.SIGKILL)
        th.join(60)
        assert isinstance(box.get("out"), PerceptionError), box
        assert "perception process died" in str(box["out"])
        res, _, _ = pp.perceive(frame)
        assert res.masks.target.any() and pp.pid() not in (None, pid)
    finally:
        pp.close()


def test_a_dry_runs_camera_renders_in_the_child_what_it_renders_here() -> None:
    from app.perception_process import ChildSimCamera
    from app.sim_source import SimCameraSource

    cfg = load_config(str(PROJECT_HOME / "config" / "mobile.yaml"))
    here = SimCameraSource(cfg)
    pp = PerceptionProcess(cfg, sim_camera=True)
    try:
        cam = ChildSimCamera(pp, cfg)
        pose = np.asarray(
            cfg.camera.transform() if cfg.camera.mount == "fixed" else wrist_camera_pose(cfg)
        )
        a, b = here.capture(pose), cam.capture(pose)
    finally:
        pp.close()
    assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True) and np.array_equal(a.color, b.color)
    assert np.isfinite(a.depth_m).any()
    np.testing.assert_array_equal(a.T_base_camera, b.T_base_camera)
    # the coverage's true geometry: the same objects as the camera renders
    assert [o.name for o in cam.scene] == [o.name for o in here.scene] and cam.scene


def test_a_queued_perception_whose_child_died_leaves_the_restarted_child_alone() -> None:
    """Pipelined views: a view's queued perception dies with its child; the next view's scout
    starts a new child before the first is waited for. The wait on the dead job is a
    PerceptionError and the new child (models loaded) keeps serving: no third child."""
    cfg, frame = _setup()
    pp = PerceptionProcess(cfg, load=False)
    try:
        dead = pp._submit(os._exit, 3)  # the child dies on it
        deadline = time.monotonic() + 60
        while not dead.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert dead.done()
        sc = pp.scout(frame)  # a new child: the old pool is broken
        assert len(sc.target_cloud)
        new_pid = pp.pid()
        assert new_pid is not None
        with pytest.raises(PerceptionError, match="perception process died"):
            pp._wait(dead, PerceptionError, "perception")
        assert pp._pool is not None and pp.pid() == new_pid
        assert len(pp.scout(frame).target_cloud) and pp.pid() == new_pid
    finally:
        pp.close()
