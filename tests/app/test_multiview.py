"""Multi-view in the run (issue 21): --views, a view left out and named, the fused result."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import PROJECT_HOME, load_config
from uvd.errors import ConfigError

pytestmark = pytest.mark.fast


def test_views_flag_sets_multi_view_and_refuses_what_cannot_be() -> None:
    from app.run_cmd import with_views

    cfg = load_config(PROJECT_HOME / "config" / "kiosk.yaml")
    assert not cfg.run.capture.multi_view
    c3 = with_views(cfg, 3).run.capture
    assert c3.multi_view and c3.max_views == 3
    assert not with_views(cfg, 1).run.capture.multi_view
    assert with_views(cfg, None) is cfg
    for bad in (0, 13):
        with pytest.raises(ConfigError, match=f"--views {bad}: must be 1"):
            with_views(cfg, bad)


def test_shipped_multi_view_configs_load() -> None:
    for name, kind in (
        ("mobile", "table"),
        ("wide-table", "wide table"),
        ("bed-rail", "bed side rail"),
    ):
        cfg = load_config(PROJECT_HOME / "config" / f"{name}.yaml")
        assert cfg.run.capture.multi_view and cfg.run.capture.max_views == 4
        assert cfg.sim.scene.kind == kind


def _result(frame_pose: np.ndarray, target: np.ndarray):
    from app.perceive import PerceptionResult
    from perception.clouds import Cloud
    from perception.masks import MaskSet
    from uvd.frame import CameraIntrinsics, RgbdFrame

    h, w = 48, 64
    z = np.zeros((h, w), bool)
    frame = RgbdFrame(
        np.zeros((h, w, 3), np.uint8),
        np.ones((h, w), np.float32),
        CameraIntrinsics(60.0, 60.0, 31.5, 23.5, w, h),
        frame_pose,
    )
    pix = np.arange(len(target), dtype=np.int64)
    empty = Cloud(np.zeros((0, 3)), np.zeros(0, np.int64), "base")
    return PerceptionResult(
        frame,
        "white table",
        (),
        (),
        (),
        MaskSet(z, z, z, z, z, z, z, ()),
        Cloud(target, pix, "base"),
        empty,
        {},
    )


def test_a_view_without_target_is_left_out_and_named() -> None:
    from app.multiview import Views
    from planning.planner import build_arm
    from uvd.geometry import look_at

    cfg = load_config(PROJECT_HOME / "config" / "mobile.yaml")
    mv = Views(cfg, build_arm(cfg.planning))
    T = look_at((0.35, 0.0, 0.8), (0.85, 0.0, 0.0))
    mv.start(T)
    pts = np.array([[0.8 + 0.01 * i, 0.01 * j, 0.0] for i in range(10) for j in range(10)])
    assert mv.add(_result(T, pts), 12.0)
    mv.start(T)
    assert not mv.add(_result(T, np.zeros((0, 3))), 10.0)
    s = mv.summary()
    assert s["used"] == 1 and s["left_out"] == [
        {"index": 2, "reason": "no target found for 'white table'"}
    ]
    fused = mv.fused_result("white table")
    assert len(fused.target_cloud) > 0 and fused.frame.T_base_camera is not None
    assert mv.summary()["fusion"]["views"] == 1
