"""The planner on the benchmark table: limits, collisions, lamp schedule, pose accuracy."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from planning.collision import Box, CollisionWorld
from planning.config import BoxObstacle, DoseConfig, PlanningConfig
from planning.ik import LampIk, canonical_seeds
from planning.planner import Plan, build_arm, lamp_on_mask, plan
from uvd.errors import PlanningError

pytestmark = pytest.mark.fast

TABLE = BoxObstacle(name="table", size_m=(0.6, 1.2, 0.05), center_m=(0.8, 0.0, -0.026))


def table_points(
    spacing: float = 0.07, x0: float = 0.5, depth: float = 0.6, width: float = 1.2
) -> np.ndarray:
    xs = np.arange(x0 + spacing / 2, x0 + depth, spacing)
    ys = np.arange(-width / 2 + spacing / 2, width / 2, spacing)
    x, y = np.meshgrid(xs, ys)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


@pytest.fixture(scope="module", params=["zigzag", "tsp"])
def planned(request) -> tuple[Plan, PlanningConfig, np.ndarray]:
    pts = table_points()
    cfg = PlanningConfig(obstacles=(TABLE,), ordering=request.param)
    return plan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), cfg), cfg, pts


def test_every_point_visited_or_listed(planned) -> None:
    p, _, pts = planned
    seen = sorted([w.index for w in p.waypoints] + [i for i, _ in p.unreachable])
    assert seen == list(range(len(pts)))
    assert len(p.waypoints) >= 0.9 * len(pts)
    assert all(reason for _, reason in p.unreachable)


def test_samples_within_limits(planned) -> None:
    p, cfg, _ = planned
    tr, arm = p.trajectory, p.arm
    assert np.allclose(np.diff(tr.t), 1.0 / cfg.sample_hz, atol=1e-9)
    assert (tr.q >= arm.lower - 1e-9).all() and (tr.q <= arm.upper + 1e-9).all()
    assert (np.abs(tr.qd) <= arm.max_vel * (1 + 1e-6)).all()
    assert (np.abs(tr.qdd) <= arm.max_acc * (1 + 1e-6)).all()
    assert np.allclose(tr.q[0], cfg.home_q) and np.allclose(tr.q[-1], cfg.home_q, atol=1e-6)
    assert np.allclose(tr.qd[[0, -1]], 0.0, atol=1e-6)


def test_no_collision_at_any_sample(planned) -> None:
    p, cfg, _ = planned
    world = CollisionWorld(p.arm, [Box(o.name, o.size_m, o.transform()) for o in cfg.obstacles])
    bad = [k for k in range(0, len(p.trajectory.t), 5) if world.in_collision(p.trajectory.q[k])]
    assert not bad, p.trajectory.t[bad[:5]]


def test_lamp_on_only_at_standoff_facing_the_target(planned) -> None:
    p, cfg, pts = planned
    tr = p.trajectory
    assert tr.lamp.sum() > 0.5 * len(tr.t)
    poses = p.arm.poses(tr.q[tr.lamp], "lamp")
    height = poses[:, 2, 3]  # the table top is z = 0, its normal +z
    assert (np.abs(height - cfg.standoff_m) <= 0.005).all()
    assert (-poses[:, 2, 2] >= np.cos(np.radians(5.0))).all()
    xy = poses[:, :2, 3]
    assert (
        (xy[:, 0] > 0.5 - 0.01).all()
        and (xy[:, 0] < 1.1 + 0.01).all()
        and (np.abs(xy[:, 1]) < 0.61).all()
    )


def test_waypoint_poses_within_1mm_and_1deg(planned) -> None:
    p, cfg, _ = planned
    for w in p.waypoints:
        pose = p.arm.pose(w.q, "lamp")
        assert np.linalg.norm(pose[:3, 3] - w.target.position) < 1e-3
        assert np.degrees(np.arccos(np.clip(pose[:3, 2] @ w.target.axis, -1, 1))) < 1.0


def test_ik_round_trips_and_seeds() -> None:
    arm = build_arm(PlanningConfig())
    ik = LampIk(arm)
    rng = np.random.default_rng(3)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 6)
        t = arm.pose(q, "lamp")
        r = ik.solve(t[:3, 3], t[:3, 2], q + rng.normal(0, 0.05, 6))
        assert r.ok
        back = arm.pose(r.q, "lamp")
        assert np.linalg.norm(back[:3, 3] - t[:3, 3]) < 1e-4 and back[:3, 2] @ t[:3, 2] > np.cos(
            1e-3
        )
    far = ik.solve(
        np.array([2.5, 0.0, 0.0]),
        np.array([0.0, 0.0, -1.0]),
        canonical_seeds(np.array([2.5, 0, 0]))[0],
    )
    assert not far.ok and "no IK solution" in far.reason


def test_ik_returns_the_turn_of_each_joint_nearest_its_seed() -> None:
    """Seeded from a multi-view run's last view (2026-12-25), the solve converged with four
    joints a full turn (2 pi) from the seed: the same arm shape, but no path from the start
    to it was found in four plan attempts (FAULT strokeunreachable, the lamp never on). Each
    joint now comes back at the turn nearest the seed, and the plan from there succeeds."""
    from planning.ik import nearest_turn

    cfg = PlanningConfig(obstacles=(TABLE,), dose=DoseConfig(enabled=False))
    arm = build_arm(cfg)
    # the run's numbers in full: the solve's course depends on their last digits
    start = np.array([-1.6122464373361578, -1.8230764639429624, 1.5626711221895924] + [
        -1.3366710325148004, -2.1283360523245785, -0.04984701792467537])  # fmt: skip
    pos = np.array([0.5370882439920227, 0.4735697179519052, 0.03865908099029118])
    axis = np.array([-0.001137999790072629, -0.006860998734348251, -0.9999758155339784])
    r = LampIk(arm).solve(pos, axis, start)
    assert r.ok and np.abs(r.q - start).max() < np.pi
    lamp = arm.pose(r.q, "lamp")
    assert np.linalg.norm(lamp[:3, 3] - pos) < 1e-4
    # the turns: nearest the reference within the limits, else the turn on the other side,
    # else unchanged; the pose never changes
    lo, hi = arm.lower, arm.upper
    q = np.array([5.12, -4.17, 3.76, 4.71, 0.1, 6.2])
    ref = np.array([-1.16, 2.11, -2.52, -1.57, 0.1, -6.2])
    out = nearest_turn(q, ref, lo, hi)
    assert np.allclose(out, [5.12 - 2 * np.pi, -4.17 + 2 * np.pi, 3.76 - 2 * np.pi] + [
        4.71 - 2 * np.pi, 0.1, 6.2 - 2 * np.pi])  # fmt: skip
    assert np.allclose(arm.pose(out, "lamp"), arm.pose(q, "lamp"), atol=1e-9)
    # the elbow turns +-pi at most (a real UR10e's forearm meets its upper arm past that)
    assert arm.lower[2] == -np.pi and arm.upper[2] == np.pi
    narrow = nearest_turn(np.array([3.0]), np.array([-3.0]), np.array([-3.2]), np.array([3.2]))
    assert np.allclose(narrow, [3.0])  # 3 - 2 pi = -3.28 is outside the limits: kept
    # a patch at the far end of the table planned from that start: one stroke, flown
    xs = np.array([0.54, 0.60, 0.66])
    pts = np.stack([xs, np.full(3, 0.47), np.zeros(3)], axis=1)
    p = plan(pts, np.tile([0.0, 0.0, 1.0], (3, 1)), cfg, start_q=start)
    assert not p.unreachable and len(p.waypoints) == 3
    assert all(np.abs(w.q - start).max() < np.pi for w in p.waypoints)


def test_unreachable_points_are_listed_with_reasons() -> None:
    pts = np.array([[0.8, 0.0, 0.0], [2.0, 0.0, 0.0]])
    p = plan(pts, np.tile([0.0, 0.0, 1.0], (2, 1)), PlanningConfig(obstacles=(TABLE,)))
    assert [w.index for w in p.waypoints] == [0]
    assert p.unreachable[0][0] == 1 and "no IK solution" in p.unreachable[0][1]
    assert p.tour_length_m == 0.0  # one point flown: no tour (the unreachable one not in it)


def test_bad_inputs() -> None:
    cfg = PlanningConfig()
    with pytest.raises(PlanningError, match="normals"):
        plan(np.zeros((3, 3)), np.zeros((2, 3)), cfg)
    with pytest.raises(PlanningError, match="finite"):
        plan(np.array([[np.nan, 0, 0]]), np.array([[0, 0, 1.0]]), cfg)
    with pytest.raises(PlanningError, match="length zero"):
        plan(np.array([[0.8, 0, 0]]), np.array([[0, 0, 0.0]]), cfg)
    blocked = PlanningConfig(
        obstacles=(BoxObstacle(name="wall", size_m=(3, 3, 3), center_m=(0, 0, 0)),)
    )
    with pytest.raises(PlanningError, match="home_q is in collision"):
        plan(np.array([[0.8, 0, 0]]), np.array([[0, 0, 1.0]]), blocked)


def test_lamp_mask_rejects_wrong_height() -> None:
    cfg = PlanningConfig()
    arm = build_arm(cfg)
    ik = LampIk(arm)
    from planning.waypoints import lamp_targets

    tg = lamp_targets(np.array([[0.8, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]), cfg.standoff_m)
    q_ok = ik.solve(tg[0].position, tg[0].axis, canonical_seeds(tg[0].position)[0]).q
    q_high = ik.solve(tg[0].position + [0, 0, 0.01], tg[0].axis, q_ok).q
    q_tilt = ik.solve(tg[0].position, np.array([np.sin(0.2), 0, -np.cos(0.2)]), q_ok).q
    assert lamp_on_mask(arm, np.array([q_ok, q_high, q_tilt]), tg, cfg).tolist() == [
        True,
        False,
        False,
    ]


def test_ur10_plans_too() -> None:
    pts = table_points(0.14)
    cfg = PlanningConfig(robot="ur10", obstacles=(TABLE,))
    p = plan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), cfg)
    assert len(p.waypoints) >= 0.8 * len(pts)
    assert p.trajectory.lamp.any()
    world = CollisionWorld(p.arm, [Box(o.name, o.size_m, o.transform()) for o in cfg.obstacles])
    assert not any(world.in_collision(p.trajectory.q[k]) for k in range(0, len(p.trajectory.t), 25))


def test_perceived_scene_is_an_obstacle() -> None:
    """A box-shaped object cloud next to the points: no sample of the lamp or arm enters it."""
    pts = table_points(0.07, x0=0.6, depth=0.3, width=0.4)
    xs, ys, zs = np.meshgrid(
        np.linspace(0.7, 0.76, 7), np.linspace(-0.03, 0.03, 7), np.linspace(0.0, 0.12, 13)
    )
    obj = np.stack([xs.ravel(), ys.ravel(), zs.ravel()], axis=1)
    keep = np.min(np.linalg.norm(pts[:, None, :2] - obj[None, :, :2], axis=2), axis=1) > 0.1
    cfg = PlanningConfig(obstacles=(TABLE,))
    p = plan(pts[keep], np.tile([0.0, 0.0, 1.0], (int(keep.sum()), 1)), cfg, cloud=obj)
    world = CollisionWorld(p.arm, [], obj, cfg.collision_resolution_m)
    assert not any(world.in_collision(p.trajectory.q[k]) for k in range(0, len(p.trajectory.t), 5))
    assert len(p.waypoints) > 0


def test_lamp_stays_off_over_keep_out_points_and_waypoint_times_are_ordered() -> None:
    # one row of points 70 mm apart; a (flat) object lies beside the middle of the row, 50 mm
    # off its line: the stroke passes it, and the lamp must be off while its footprint is
    # within the 70 mm buffer of the object
    xs = np.arange(0.55, 1.0, 0.07)
    pts = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], axis=1)
    obj = np.array([[0.76, 0.05, 0.004]])
    # without dose timing, so both plans move alike (with it, the lamp's pauses change the speeds)
    cfg = PlanningConfig(obstacles=(TABLE,), ordering="zigzag", dose=DoseConfig(enabled=False))
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    free = plan(pts, nrm, cfg)
    kept = plan(pts, nrm, cfg, keep_out=obj, keep_out_m=0.07)
    arm, tr = kept.arm, kept.trajectory
    foot = arm.poses(tr.q[tr.lamp], "lamp")
    foot = foot[:, :3, 3] + cfg.standoff_m * foot[:, :3, 2]
    assert np.linalg.norm(foot - obj, axis=1).min() >= 0.07
    assert 0 < kept.trajectory.lamp.sum() < free.trajectory.lamp.sum()
    assert np.array_equal(
        free.trajectory.q, kept.trajectory.q
    )  # same motion, only the lamp differs
    # a waypoint's dose is complete in order along its stroke, and before the trajectory ends
    d = kept.waypoint_done_t
    assert len(d) == len(kept.waypoints) and (np.diff(d) > 0).all() and d[-1] <= tr.duration_s


def test_start_near_the_surface_backs_off_first() -> None:
    pts = table_points(depth=0.21, width=0.21)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    cfg = PlanningConfig(obstacles=(TABLE,))
    first = plan(pts, nrm, cfg)
    start = first.waypoints[0].q  # the lamp hovering 38 mm over the table
    p = plan(pts[1:], nrm[1:], cfg, start_q=start)
    arm, tr = p.arm, p.trajectory
    assert np.allclose(tr.q[0], start) and np.allclose(tr.q[-1], cfg.home_q, atol=1e-6)
    lamp = arm.poses(tr.q[:400], "lamp")[:, :3, 3]
    rise = lamp[:, 2] - lamp[0, 2]
    k = int(np.argmax(rise >= cfg.retreat_m - 1e-3))
    assert k > 0 and np.abs(lamp[: k + 1, :2] - lamp[0, :2]).max() < 0.005  # straight up first


def _between_strokes_max_height(p: Plan, arm) -> float:  # noqa: ANN001
    """The lamp's highest point between the end of the first lamp-on run and the start of
    the last one."""
    on = np.flatnonzero(p.trajectory.lamp)
    gaps = np.flatnonzero(np.diff(on) > 1)
    assert len(gaps) >= 1, "expected two lamp-on runs"
    a, b = on[gaps[0]], on[gaps[0] + 1]
    z = arm.poses(p.trajectory.q[a:b], "lamp")[:, 2, 3]
    return float(z.max())


def test_near_strokes_are_joined_low_unless_an_object_lies_between() -> None:
    # two clusters of a row, 115 mm apart: two strokes (gap > 1.6 x 70 mm) within join_low_m
    xs = [0.60, 0.67, 0.74, 0.855, 0.925, 0.995]
    pts = np.array([[x, 0.0, 0.0] for x in xs])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    cfg = PlanningConfig(obstacles=(TABLE,), ordering="zigzag", dose=DoseConfig(enabled=False))
    arm = build_arm(cfg)
    low = plan(pts, nrm, cfg)
    assert not low.unreachable
    # joined at the standoff: never near the 80 mm retreat
    assert _between_strokes_max_height(low, arm) < cfg.standoff_m + 0.02
    obj = np.array([[0.80, 0.0, 0.01]])
    lifted = plan(pts, nrm, cfg, keep_out=obj, keep_out_m=0.03)
    assert _between_strokes_max_height(lifted, arm) > cfg.standoff_m + cfg.retreat_m - 0.01
    assert lifted.trajectory.duration_s > low.trajectory.duration_s
    off = plan(pts, nrm, cfg.model_copy(update={"join_low_m": 0.0}))
    assert _between_strokes_max_height(off, arm) > cfg.standoff_m + cfg.retreat_m - 0.01
    # no collision anywhere on the joined plan (the table is an obstacle)
    world = CollisionWorld(low.arm, [Box(o.name, o.size_m, o.transform()) for o in cfg.obstacles])
    assert not any(world.in_collision(q) for q in low.trajectory.q[::25])


def _paths_failing(monkeypatch: pytest.MonkeyPatch, fails: Callable[[str], bool]) -> None:
    """The planner's joint paths, but OMPL gives up on every query whose ``where`` ``fails``."""
    import planning.planner as planner

    real = planner.joint_path

    def some_fail(world, qa, qb, time_s, step, seed, where):  # noqa: ANN001, ANN202
        if fails(where):
            raise PlanningError(f"{where}: OMPL (RRTConnect) found no collision-free path")
        return real(world, qa, qb, time_s, step, seed, where)

    monkeypatch.setattr(planner, "joint_path", some_fail)


def test_a_stroke_with_no_path_to_it_is_dropped_and_its_points_listed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No collision-free path to one stroke (OMPL gave up): that stroke's points are
    unreachable, with the reason, and the rest is planned and flown (the whole plan used to
    fail: three of ``uvd eval``'s five targets ended in a planning FAULT so). With a single
    stroke, nothing is left: the plan fails."""

    xs = [0.60, 0.67, 0.74, 0.855, 0.925, 0.995]
    pts = np.array([[x, 0.0, 0.0] for x in xs])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    cfg = PlanningConfig(
        obstacles=(TABLE,), ordering="zigzag", join_low_m=0.0, dose=DoseConfig(enabled=False)
    )
    whole = plan(pts, nrm, cfg)
    assert len(whole.strokes) == 2 and not whole.unreachable
    second = {whole.waypoints[k].index for k in whole.strokes[1]}
    _paths_failing(monkeypatch, lambda where: where.startswith("stroke 2: approach"))
    p = plan(pts, nrm, cfg)
    assert len(p.strokes) == 1 and {w.index for w in p.waypoints} == set(range(6)) - second
    # the tour is the kept stroke's: 0.60 to 0.74 m along x (the dropped one not counted)
    assert p.tour_length_m == pytest.approx(0.14, abs=1e-6)
    assert whole.tour_length_m > p.tour_length_m + 0.14
    assert {i for i, _ in p.unreachable} == second
    assert all("stroke 2: approach" in why for _, why in p.unreachable)
    # the lamp is on over the kept stroke's points only
    arm = build_arm(cfg)
    lit = np.array([arm.pose(q, "lamp")[:3, 3] for q in p.trajectory.q[p.trajectory.lamp]])
    kept_x = pts[[w.index for w in p.waypoints], 0]
    assert len(lit) and (lit[:, 0] > kept_x.min() - 0.04).all()
    assert (lit[:, 0] < kept_x.max() + 0.04).all()
    assert np.allclose(p.trajectory.q[-1], cfg.home_q, atol=1e-6)
    assert len(p.waypoint_done_t) == len(p.waypoints)

    _paths_failing(monkeypatch, lambda where: "approach" in where)
    with pytest.raises(PlanningError, match="approach"):
        plan(pts, nrm, cfg)


def test_a_stroke_whose_spline_collides_between_two_waypoints_is_split_there(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The stroke's spline meets an obstacle between its 2nd and 3rd waypoints (here a
    small ball the lamp's centre may not come within 8 mm of, half-way between them): the
    stroke is split there into two, each with its approach and retreat, and every point is
    still planned (dropping the whole stroke left 57 of the white tabletop's 67 points
    unreachable for one colliding sample)."""
    from planning.collision import CollisionWorld

    xs = [0.60, 0.65, 0.70, 0.75, 0.80]
    pts = np.array([[x, 0.0, 0.0] for x in xs])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    cfg = PlanningConfig(
        obstacles=(TABLE,), ordering="zigzag", join_low_m=0.0, dose=DoseConfig(enabled=False)
    )
    whole = plan(pts, nrm, cfg)
    assert len(whole.strokes) == 1 and not whole.unreachable
    order = [whole.waypoints[k].target.position for k in whole.strokes[0]]
    ball = (order[1] + order[2]) / 2
    real = CollisionWorld.in_collision

    def with_ball(self, q):  # noqa: ANN001, ANN202
        lamp = self.arm.pose(q, "lamp")[:3, 3]
        return bool(np.linalg.norm(lamp - ball) < 0.008) or real(self, q)

    monkeypatch.setattr(CollisionWorld, "in_collision", with_ball)
    p = plan(pts, nrm, cfg)
    assert not p.unreachable and len(p.waypoints) == len(pts)
    assert len(p.strokes) == 2 and sorted(len(s) for s in p.strokes) == [2, 3]
    arm = build_arm(cfg)
    near = [np.linalg.norm(arm.pose(q, "lamp")[:3, 3] - ball) for q in p.trajectory.q[::5]]
    assert min(near) >= 0.008


def test_a_stroke_error_crosses_a_process_boundary_with_its_fields() -> None:
    """The planner runs in its own process in a run: its errors are pickled to the run. A
    StrokeUnreachable that did not survive that came out as 'the planner process died'."""
    import pickle

    from planning.planner import StrokeUnreachable

    e = StrokeUnreachable(2, "stroke 3: approach: no path", 4, np.arange(6.0))
    back = pickle.loads(pickle.dumps(e))
    assert isinstance(back, PlanningError) and str(back) == "stroke 3: approach: no path"
    assert back.stroke == 2 and back.split_after == 4
    assert back.origin is not None and np.array_equal(back.origin, np.arange(6.0))


def test_two_strokes_with_no_path_from_one_place_drop_the_stroke_that_ends_there(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No path on from the end of the first stroke (to the second, to the third, or home):
    that end is what is boxed in, so after the second failure from it the first stroke goes
    (its points unreachable) and the rest is flown from the start. Without the rule the last
    stroke left would have had no way home: the whole plan failed."""

    xs = [0.60, 0.67, 0.855, 0.925, 1.11, 1.18]  # three 2-point strokes
    pts = np.array([[x, 0.0, 0.0] for x in xs])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    cfg = PlanningConfig(
        obstacles=(TABLE,), ordering="zigzag", join_low_m=0.0, dose=DoseConfig(enabled=False)
    )
    whole = plan(pts, nrm, cfg)
    assert len(whole.strokes) == 3 and not whole.unreachable
    first = {whole.waypoints[k].index for k in whole.strokes[0]}
    _paths_failing(
        monkeypatch, lambda where: where.startswith("stroke 2: approach") or where == "check"
    )
    p = plan(pts, nrm, cfg)
    assert len(p.strokes) == 1 and len(p.waypoints) == 2
    why = dict(p.unreachable)
    assert len(why) == 4 and all("no path on from its end" in why[i] for i in first), why
