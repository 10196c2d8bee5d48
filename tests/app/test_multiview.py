"""Multi-view in the run (issue 21): --views, a view left out and named, the fused result."""

from __future__ import annotations

import dataclasses
import time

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


#: a 0.1 x 0.1 m patch of table top in the base frame (the scripted views' target)
TABLE_PTS = np.array([[0.8 + 0.01 * i, 0.01 * j, 0.0] for i in range(10) for j in range(10)])


def _scripted_mobile():
    """The mobile config for the scripted arm's inputs: no presence sensor, no arming delay."""
    cfg = load_config(PROJECT_HOME / "config" / "mobile.yaml")
    return cfg.model_copy(
        update={
            "robot": cfg.robot.model_copy(update={"presence_inputs": ()}),
            "run": cfg.run.model_copy(update={"arming_delay_s": 0.0}),
        }
    )


def _run_to_plan(cfg, arm, hooks, plan_next, log):
    """A machine over ``hooks`` and the scripted ``arm``, with ``plan_next`` in place of
    Views.plan_next, ticked until PLAN or FAULT (60 s at most); closed, returned."""
    from app.machine import Machine, State
    from app.multiview import Views
    from tests.app.test_machine import Bus

    orig = Views.plan_next
    Views.plan_next = plan_next  # type: ignore[method-assign]
    try:
        m = Machine(cfg, arm, hooks, Bus(), "r", "dry", log)
        deadline = time.monotonic() + 60
        while m.state not in (State.PLAN, State.FAULT) and time.monotonic() < deadline:
            m.tick()
            time.sleep(0.002)
    finally:
        Views.plan_next = orig  # type: ignore[method-assign]
        m.close()
    return m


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
    pts = TABLE_PTS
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


def test_an_object_seen_through_the_target_gets_no_object_vote() -> None:
    """A rail's bars with the mattress seen between them: the object mask holds both the
    mattress (farther than the bars around it) and a tube on a bar (nearer): only the tube
    votes object."""
    from app.multiview import BEHIND_M, Views
    from perception.clouds import Cloud
    from planning.planner import build_arm
    from uvd.geometry import look_at

    cfg = load_config(PROJECT_HOME / "config" / "bed-rail.yaml")
    mv = Views(cfg, build_arm(cfg.planning))
    T = look_at((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    res = _result(T, np.zeros((0, 3)))
    h, w = res.frame.height, res.frame.width
    depth = np.full((h, w), 0.7, np.float32)
    bars = np.zeros((h, w), bool)
    bars[10:16], bars[30:36] = True, True
    depth[~bars] = 1.0  # the mattress, 0.3 m behind the bars
    depth[12:14, 20:24] = 0.68  # a tube lying on the upper bar
    omask = np.zeros((h, w), bool)
    omask[16:30] = True  # the detector's colour outliers: the mattress between the bars
    omask[12:14, 20:24] = True
    tpix = np.flatnonzero(bars & ~omask)
    npix = np.flatnonzero(~bars | omask)
    pts = np.zeros((h * w, 3))
    res = dataclasses.replace(
        res,
        frame=dataclasses.replace(res.frame, depth_m=depth),
        masks=dataclasses.replace(res.masks, objects=omask),
        target_cloud=Cloud(pts[tpix], tpix, "base"),
        nontarget_cloud=Cloud(pts[npix], npix, "base"),
    )
    assert (res.masks.object_mask == omask).all()
    flags = mv._object_flags(res)
    votes = np.zeros(h * w, bool)
    votes[npix[flags]] = True
    assert votes.reshape(h, w)[12:14, 20:24].all()  # the tube: nearer than the bar
    assert not votes.reshape(h, w)[16:30].any()  # the mattress: BEHIND_M farther at least
    assert 1.0 - 0.7 > BEHIND_M


def test_a_further_view_whose_capture_fails_is_left_out_and_the_run_goes_on() -> None:
    from types import SimpleNamespace

    from app.machine import Hooks, State
    from app.multiview import Views
    from planning.viewpoints import Viewpoint
    from tests.app.test_machine import ScriptedArm
    from uvd.errors import DriverError

    cfg, pts = _scripted_mobile(), TABLE_PTS

    class TwoViews(Hooks):
        def __init__(self) -> None:
            self.poses: list[np.ndarray] = []
            self.selected: object = None

        def capture(self, T_base_camera: np.ndarray) -> object:
            self.poses.append(T_base_camera)
            if len(self.poses) == 2:
                raise DriverError("camera: no frame within 2 s")
            return _result(T_base_camera, pts).frame

        def perceive(self, frame: object) -> object:
            return _result(frame.T_base_camera, pts)

        def select(self, perception: object) -> object:
            self.selected = perception
            n = np.tile([0.0, 0.0, 1.0], (3, 1))
            return SimpleNamespace(points=pts[:3], normals=n, nontarget_down=np.zeros((0, 3)))

    planned: list[int] = []

    def plan_next(self: Views, q_now: np.ndarray) -> Viewpoint | None:
        planned.append(len(self.records))
        self.goal, self.arrived = None, False
        if len(self.records) == 1:  # one further view: the arm turned a little
            q = np.asarray(q_now) + np.array([0.05, 0, 0, 0, 0, 0])
            T = self.arm.pose(q, "camera")
            self.goal = Viewpoint(T[:3, 3], T[:3, 3] + T[:3, 2], q, T, 0.2)
        return self.goal

    arm = ScriptedArm(cfg)
    hooks = TwoViews()
    m = _run_to_plan(cfg, arm, hooks, plan_next, lambda _s: None)
    assert m.state == State.PLAN, [t.reason for t in m.transitions]
    assert len(hooks.poses) == 2 and len(arm.streams) == 2  # home, then the move to view 2
    assert not np.allclose(hooks.poses[0], hooks.poses[1])
    v = m.work.views
    assert v is not None and v["used"] == 1
    assert v["left_out"] == [{"index": 2, "reason": "capture failed: camera: no frame within 2 s"}]
    assert "fused" in hooks.selected.frame.source  # selection ran on the fused view
    reasons = [t.reason for t in m.transitions]
    assert any("view 2 left out: capture failed" in r for r in reasons)
    assert not m.work.lamp and arm.lamp_calls and not any(arm.lamp_calls)


def test_the_views_rims_are_fused_for_the_dose_less_what_an_object_holds() -> None:
    """Each view's rim (what its target mask's erosion cut off) joins the dose's surface of
    the fused result; a rim point where a view saw an object stays out (the buffer holds
    against an object seen in one view only)."""
    from app.multiview import Views
    from app.select_stage import dose_points
    from perception.clouds import Cloud
    from planning.planner import build_arm
    from uvd.geometry import look_at

    cfg = load_config(PROJECT_HOME / "config" / "mobile.yaml")
    mv = Views(cfg, build_arm(cfg.planning))
    T = look_at((0.35, 0.0, 0.8), (0.85, 0.0, 0.0))
    top = np.array([[0.8 + 0.01 * i, 0.01 * j, 0.0] for i in range(10) for j in range(10)])
    rim = np.array([[0.8 + 0.01 * i, 0.105, 0.0] for i in range(10)])  # past one edge
    phone = np.array([[0.805 + 0.01 * i, -0.02, 0.004] for i in range(3)])  # an object there
    mv.start(T)
    assert mv.add(dataclasses.replace(_result(T, top), rim_points=rim[:5]), 12.0)
    mv.start(T)
    seen = dataclasses.replace(
        _result(T, top),
        rim_points=np.vstack([rim[5:], phone]),  # a rim the second view's objects overlap
        nontarget_cloud=Cloud(phone, np.arange(3, dtype=np.int64), "base"),
        masks=dataclasses.replace(_result(T, top).masks, objects=np.ones((48, 64), bool)),
    )
    assert mv.add(seen, 12.0)
    fused = mv.fused_result("white table")
    assert fused.rim_points is not None
    got = fused.rim_points
    assert np.min(np.linalg.norm(got[:, None] - rim[None], axis=2), axis=1).max() < 0.005
    assert len(got) >= 8  # the rim of both views (thinned to the map's voxels)
    d = np.linalg.norm(got[:, None] - phone[None], axis=2)
    assert d.min() > 0.008, "a rim point where a view saw an object"
    dp = dose_points(fused, cfg)
    assert dp is not None and len(dp) == len(fused.target_cloud) + len(got)


def test_pipelined_views_are_perceived_during_the_move_and_a_failed_one_is_left_out() -> None:
    """With a scout (the geometric detector's depth-only target), the first view is
    perceived in full; for a further view the next is chosen from its scout and its full
    perception starts before the move to the next view. The last view by count (4 of 4) is
    not scouted: its perception starts at once and the views before it are fused meanwhile.
    View 2's perception fails after the arm left it, view 3's scout sees no target (no
    perception started for it): both are left out, named, and the run goes on with views 1
    and 4."""
    from types import SimpleNamespace

    from app.machine import Hooks, State
    from app.multiview import Views
    from app.perceive import ScoutClouds
    from perception.clouds import Cloud
    from planning.viewpoints import Viewpoint
    from tests.app.test_machine import ScriptedArm
    from uvd.errors import PerceptionError

    cfg, pts = _scripted_mobile(), TABLE_PTS
    arm = ScriptedArm(cfg)

    class Pipelined(Hooks):
        def __init__(self) -> None:
            self.frames: list[object] = []
            self.started_at_streams: list[int] = []
            self.events: list[tuple[str, int]] = []
            self.selected: object = None

        def pipelined(self) -> bool:
            return True

        def capture(self, T_base_camera: np.ndarray) -> object:
            f = _result(T_base_camera, pts).frame
            self.frames.append(f)
            return f

        def perceive(self, frame: object) -> object:
            assert len(self.frames) == 1, "a scouted view is perceived through perceive_later"
            return _result(frame.T_base_camera, pts)

        def scout(self, frame: object) -> ScoutClouds:
            empty = Cloud(np.zeros((0, 3)), np.zeros(0, np.int64), "base")
            assert len(self.frames) < 4, "the last view is not scouted"
            if len(self.frames) == 3:  # the third view sees no target
                return ScoutClouds(empty, empty, 3.0)
            r = _result(frame.T_base_camera, pts)
            return ScoutClouds(r.target_cloud, empty, 3.0)

        def perceive_later(self, frame: object):
            index = len(self.frames)
            self.started_at_streams.append(len(arm.streams))
            self.events.append(("start", index))

            def wait() -> object:
                self.events.append(("wait", index))
                time.sleep(0.2)
                if index == 2:
                    raise PerceptionError("the perception process died (test)")
                return _result(frame.T_base_camera, pts)

            return wait

        def select(self, perception: object) -> object:
            self.selected = perception
            n = np.tile([0.0, 0.0, 1.0], (3, 1))
            return SimpleNamespace(points=pts[:3], normals=n, nontarget_down=np.zeros((0, 3)))

    def plan_next(self: Views, q_now: np.ndarray) -> Viewpoint | None:
        self.goal, self.arrived = None, False
        if len(self.records) in (1, 2, 3):  # three further views, the arm turning a little each
            q = np.asarray(q_now) + np.array([0.05, 0, 0, 0, 0, 0])
            T = self.arm.pose(q, "camera")
            self.goal = Viewpoint(T[:3, 3], T[:3, 3] + T[:3, 2], q, T, 0.2)
        return self.goal

    hooks, lines = Pipelined(), []
    m = _run_to_plan(cfg, arm, hooks, plan_next, lines.append)
    assert m.state == State.PLAN, [t.reason for t in m.transitions]
    # view 2's perception started with HOME and the move to view 2 streamed: before the move
    # to view 3; view 3's scout saw no target: no perception started for it; view 4's after
    # the move to it, and view 2's was waited for (fused) after view 4's started
    assert hooks.started_at_streams == [2, 4] and len(arm.streams) == 4
    assert hooks.events == [("start", 2), ("start", 4), ("wait", 2), ("wait", 4)]
    v = m.work.views
    assert v is not None and v["used"] == 2 and v["pipelined"]
    assert v["left_out"] == [
        {"index": 2, "reason": "perception failed: the perception process died (test)"},
        {"index": 3, "reason": "no target found for 'white table'"},
    ]
    assert [r["scout_ms"] for r in v["views"]] == [None, 3.0, 3.0, None]
    # the last view waited for both perceptions (0.2 s each, in turn): its PERCEIVE shows it
    assert v["views"][3]["exposed_ms"] >= 390.0
    views = v["views"]
    exposed = sum(r["exposed_ms"] + r["capture_wait_ms"] for r in views)
    one = float(np.median([r["perceive_ms"] for r in views if r["used"]]))
    assert v["overhead_s_per_extra_view"] == pytest.approx((exposed - one) / 1e3 / 3, abs=2e-3)
    assert v["overhead_s_per_extra_view"] >= 0.39 / 3
    # each left-out view named once in the run's log
    assert sum("view 2 left out: perception failed" in s for s in lines) == 1
    assert sum("view 3 left out: no target found" in s for s in lines) == 1
    assert "fused" in hooks.selected.frame.source


def test_a_view_whose_perception_still_runs_is_neither_avoided_nor_left_out(monkeypatch) -> None:
    """A scouted view waits for its full perception until the last view: meanwhile the next
    views' choice must not avoid poses framed like it (that is for views that gave nothing)
    and views.json must not list it left out; a view whose scout saw no target is both."""
    import app.multiview as mvmod
    from app.perceive import ScoutClouds
    from perception.clouds import Cloud
    from planning.planner import build_arm
    from uvd.geometry import look_at

    cfg = load_config(PROJECT_HOME / "config" / "mobile.yaml")
    mv = mvmod.Views(cfg, build_arm(cfg.planning))
    avoided: list[tuple[np.ndarray, ...]] = []
    real = mvmod.plan_views

    def spy(*a: object, **k: object) -> object:
        avoided.append(k["avoid"])  # type: ignore[arg-type]
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(mvmod, "plan_views", spy)
    pts = TABLE_PTS
    empty = Cloud(np.zeros((0, 3)), np.zeros(0, np.int64), "base")
    q = np.asarray(cfg.planning.home_q, np.float64)
    T1, T2, T3 = (look_at((0.35, y, 0.8), (0.85, y, 0.0)) for y in (0.0, -0.4, 0.4))
    mv.start(T1)
    assert mv.add(_result(T1, pts), 12.0)
    mv.start(T2)
    r2 = _result(T2, pts)
    waited: list[int] = []
    assert mv.scouted(
        ScoutClouds(r2.target_cloud, empty, 2.0), r2.frame, lambda: waited.append(2) or r2
    )
    mv.plan_next(q)
    assert avoided[-1] == () and mv.summary()["left_out"] == [] and not waited
    mv.start(T3)
    r3 = _result(T3, np.zeros((0, 3)))
    assert not mv.scouted(ScoutClouds(empty, empty, 2.0), r3.frame, None)
    mv.plan_next(q)
    assert len(avoided[-1]) == 1 and np.allclose(avoided[-1][0], T3)
    assert mv.summary()["left_out"] == [{"index": 3, "reason": "no target found for 'white table'"}]
    mv.collect()
    assert waited == [2] and [r.used for r in mv.records] == [True, True, False]
