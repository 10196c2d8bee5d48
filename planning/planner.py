"""Cleaning points -> a timed, collision-checked joint trajectory with a lamp schedule.

1. lamp targets on the normals at the standoff;
2. visiting order (TSP or zigzag) over the lamp positions, from the lamp's home position;
3. IK along the order, each solve seeded by the previous one (canonical seeds when that
   fails); points with no collision-free solution are listed with the reason;
4. strokes: runs of neighbouring waypoints (gap <= ``stroke_max_gap_m``, joint step
   <= ``stroke_max_joint_step_rad``, straight joint segment collision-free);
5. each stroke: a C2 spline through its configurations, checked densely, timed by TOPPRA
   with the lamp speed cap; between strokes and from/to home: retreat along the normal,
   a joint path (straight or OMPL), approach along the normal, each segment a Ruckig move;
6. the pieces sampled at ``sample_hz``; the lamp on only on stroke samples where the lamp
   is within the standoff tolerance over the target and facing it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from planning.collision import Box, CollisionWorld
from planning.config import PlanningConfig
from planning.ik import IkResult, LampIk, canonical_seeds, nearest_turn
from planning.ordering import path_length, tsp, zigzag
from planning.paths import joint_path
from planning.robot import ArmModel, arm_spec
from planning.timing import MARGIN, Piece, dwell_piece, move_piece, stroke_piece
from planning.waypoints import LampTarget, lamp_targets
from uvd.errors import PlanningError
from uvd.lamp_rule import rule_many

if TYPE_CHECKING:  # (imported where used: they load the compiled kernels)
    from planning.dose import DoseReport, LampModel
    from planning.dose_lp import LpResult


@dataclass(frozen=True)
class Waypoint:
    target: LampTarget
    q: NDArray[np.float64]
    pose: NDArray[np.float64]  # 4x4 lamp pose reached
    index: int  # into the input points


@dataclass(frozen=True)
class Trajectory:
    """Sampled at a fixed rate. t (N,), q, qd, qdd (N, 6), lamp (N,) bool."""

    t: NDArray[np.float64]
    q: NDArray[np.float64]
    qd: NDArray[np.float64]
    qdd: NDArray[np.float64]
    lamp: NDArray[np.bool_]

    @property
    def duration_s(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0


@dataclass
class Plan:
    arm: ArmModel
    waypoints: list[Waypoint]
    unreachable: list[tuple[int, str]]
    strokes: list[list[int]]  # indices into waypoints
    ordering: str
    tour_length_m: float
    trajectory: Trajectory
    timings_ms: dict[str, float] = field(default_factory=dict)
    transition_s: float = 0.0  # time outside strokes: approach, retreat, travel, home
    #: per waypoint (same order): the trajectory time after which its dose is delivered (the
    #: lamp has passed half-way to the next waypoint of its stroke, or left the stroke).
    #: A stream stopped at t has disinfected exactly the waypoints with done_t <= t.
    waypoint_done_t: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    dose: DoseReport | None = None  # when cfg.dose.enabled


class StrokeUnreachable(PlanningError):
    """One stroke cannot be flown: no collision-free path to it, its approach or retreat
    along the normal collides, or its spline leaves the checked segments into a collision.
    :func:`plan` drops that stroke (its points become unreachable, with this reason), or
    splits it (``split_after``), and lays the others again; the plan still fails when no
    stroke is left or the way home fails."""

    def __init__(
        self,
        stroke: int,
        message: str,
        split_after: int | None = None,
        origin: NDArray[np.float64] | None = None,
    ) -> None:
        super().__init__(message)
        self.stroke = stroke
        #: a spline collision between two of the stroke's waypoints: the stroke is split
        #: after its waypoint ``split_after`` (an index into the stroke) instead of dropped
        self.split_after = split_after
        #: for a stroke with no path to it: the configuration the path was to start from
        self.origin = origin

    def __reduce__(self) -> tuple[Any, ...]:
        # picklable with its fields (the planner's process sends it to the run)
        return (type(self), (self.stroke, str(self), self.split_after, self.origin))


def build_arm(cfg: PlanningConfig) -> ArmModel:
    return ArmModel(
        arm_spec(cfg.robot),
        np.asarray(cfg.T_flange_lamp, np.float64),
        np.asarray(cfg.T_flange_camera, np.float64),
        cfg.lamp_diameter_m,
        cfg.lamp_length_m,
    )


def build_world(
    arm: ArmModel, cfg: PlanningConfig, cloud: NDArray[np.float64] | None
) -> CollisionWorld:
    boxes = [Box(o.name, o.size_m, o.transform()) for o in cfg.obstacles]
    return CollisionWorld(arm, boxes, cloud, cfg.collision_resolution_m)


def lamp_on_mask(
    arm: ArmModel,
    q: NDArray[np.float64],
    targets: list[LampTarget],
    cfg: PlanningConfig,
    lateral_m: float = 0.1,
    keep_out: NDArray[np.float64] | None = None,
    keep_out_m: float = 0.0,
) -> NDArray[np.bool_]:
    """True where the lamp is over a target point's surface at the standoff (within the
    tolerance) and facing it (within the angle), for each configuration in ``q``, and its
    footprint (the lamp centre projected along its axis by the standoff) is at least
    ``keep_out_m`` from every ``keep_out`` point: a stroke between two cleaning points may
    pass over an object lying between them, and the lamp is then off."""
    from scipy.spatial import cKDTree

    if not targets or len(q) == 0:
        return np.zeros(len(q), bool)
    poses = arm.poses(q, "lamp")  # once, for both tests
    p, z = poses[:, :3, 3], poses[:, :3, 2]
    clear = np.ones(len(q), bool)
    if keep_out is not None and len(keep_out) and keep_out_m > 0:
        foot = p + cfg.standoff_m * z
        d, _ = cKDTree(keep_out).query(foot, distance_upper_bound=keep_out_m)
        clear = ~(d < keep_out_m)
    pts = np.array([t.point for t in targets])
    nrm = np.array([t.normal for t in targets])
    _, j = cKDTree(pts).query(p)
    # the rule itself is uvd.lamp_rule's, the one the driver applies to the measured pose
    rule = rule_many(
        p,
        z,
        pts[j],
        nrm[j],
        cfg.standoff_m,
        cfg.lamp_on_tolerance_m,
        cfg.lamp_on_angle_deg,
        lateral_m,
    )
    on: NDArray[np.bool_] = clear & rule
    return on


@dataclass(frozen=True)
class PlanContext:
    """What every stage of :func:`plan` works in: the settings, the arm with its collision
    world and IK solver, and the scaled joint limits (``vel`` (6,) rad/s, ``acc`` (6,)
    rad/s^2)."""

    cfg: PlanningConfig
    arm: ArmModel
    world: CollisionWorld
    ik: LampIk
    vel: NDArray[np.float64]
    acc: NDArray[np.float64]

    @classmethod
    def build(
        cls, cfg: PlanningConfig, arm: ArmModel | None, cloud: NDArray[np.float64] | None
    ) -> PlanContext:
        arm = arm or build_arm(cfg)
        return cls(
            cfg,
            arm,
            build_world(arm, cfg, cloud),
            LampIk(arm),
            arm.max_vel * cfg.velocity_scale,
            arm.max_acc * cfg.acceleration_scale,
        )

    def move(self, qa: NDArray[np.float64], qb: NDArray[np.float64], where: str) -> Piece:
        """A rest-to-rest joint move (Ruckig) within the scaled limits."""
        return move_piece(qa, qb, self.vel, self.acc, self.cfg.max_jerk_rad_s3, where)


@dataclass
class StrokeTiming:
    """The plan's pieces in order and what the dose timing re-times in them: per stroke, the
    index of its lamp piece in ``pieces``, its joint knots (None: a lone point's dwell) and
    the lamp's speed cap at each knot in m/s (a dwell: its one time in s)."""

    pieces: list[Piece]
    waypoints: list[Waypoint]
    strokes: list[list[int]]
    piece_at: list[int] = field(default_factory=list)
    knots: list[NDArray[np.float64] | None] = field(default_factory=list)
    speed: list[NDArray[np.float64]] = field(default_factory=list)
    #: per stroke (absent: on throughout), the share of each knot's time the dose programme
    #: wants the lamp on (``planning.dose_lp``); the sampler switches it off where the share,
    #: interpolated between knots as the dose is, is under a half
    on_share: dict[int, NDArray[np.float64]] = field(default_factory=dict)

    def starts(self) -> NDArray[np.float64]:
        """Each piece's start time and the end of the last, (n + 1,) s."""
        return np.concatenate([[0.0], np.cumsum([p.duration for p in self.pieces])])

    def retime(
        self, si: int, arm: ArmModel, vel: NDArray[np.float64], acc: NDArray[np.float64]
    ) -> None:
        """Stroke ``si``'s lamp piece again from its speeds (in place)."""
        k, qs = self.piece_at[si], self.knots[si]
        if qs is None:
            self.pieces[k] = dwell_piece(
                self.waypoints[self.strokes[si][0]].q, float(self.speed[si][0])
            )
        else:
            self.pieces[k] = stroke_piece(
                qs, arm, self.speed[si], vel, acc, f"stroke {si + 1}", self.pieces[k].accel_scale
            )


class _Laps:
    """The stages' times (ms) of one plan, each from the end of the one before (a stage run
    again, as when a stroke is dropped and the strokes are laid again, adds up)."""

    def __init__(self, progress: Callable[[str, float], None] | None = None) -> None:
        self.ms: dict[str, float] = {}
        self._t0 = time.perf_counter()
        self._progress = progress

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self._t0) * 1e3  # a stage run again adds
        self._t0 = now
        if self._progress is not None:
            self._progress(name, self.ms[name])


def checked_inputs(
    points: NDArray[np.float64], normals: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The points and normals as (N, 3) float arrays; PlanningError when their counts differ,
    a value is not finite or a normal has length zero."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    if len(points) != len(normals):
        raise PlanningError(f"{len(points)} points but {len(normals)} normals")
    if not np.isfinite(points).all() or not np.isfinite(normals).all():
        raise PlanningError("points and normals must be finite numbers")
    if len(points) and (np.linalg.norm(normals, axis=1) < 1e-9).any():
        raise PlanningError("a normal of length zero: every point needs a direction")
    return points, normals


def end_configurations(
    ctx: PlanContext, start_q: NDArray[np.float64] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(home, start): ``home_q`` and the start (``start_q``, default home), each checked free
    of collision (PlanningError naming the colliding pair)."""
    world = ctx.world
    home = np.asarray(ctx.cfg.home_q, np.float64)
    if world.in_collision(home):
        pair = world.colliding_pair(home)
        raise PlanningError(
            f"home_q is in collision ({pair[0]} with {pair[1]})"
            if pair
            else "home_q is in collision"
        )
    start = home if start_q is None else np.asarray(start_q, np.float64).reshape(6)
    if start_q is not None and world.in_collision(start):
        pair = world.colliding_pair(start)
        raise PlanningError(
            f"the start configuration is in collision ({pair[0]} with {pair[1]})"
            if pair
            else "the start configuration is in collision"
        )
    return home, start


def visiting_order(
    cfg: PlanningConfig, lamp_pos: NDArray[np.float64], home_lamp: NDArray[np.float64]
) -> tuple[NDArray[np.int64], float]:
    """The order of the lamp positions (N, 3) from ``home_lamp`` (``cfg.ordering``: TSP, or
    zigzag rows at the stroke spacing) and the strokes' largest gap (m):
    ``stroke_max_gap_m``, else 1.6 times the median nearest-neighbour distance (0.1 for a
    single point)."""
    if cfg.ordering == "tsp":
        order = tsp(lamp_pos, start=home_lamp)
    else:
        spacing = cfg.stroke_max_gap_m / 1.6 if cfg.stroke_max_gap_m else 0.07
        if cfg.stroke_max_gap_m is None and len(lamp_pos) >= 2:
            from scipy.spatial import cKDTree

            spacing = float(np.median(cKDTree(lamp_pos).query(lamp_pos, k=2)[0][:, 1]))
        order = zigzag(lamp_pos, spacing, start=home_lamp)
    if cfg.stroke_max_gap_m is not None:
        gap = cfg.stroke_max_gap_m
    elif len(lamp_pos) >= 2:
        from scipy.spatial import cKDTree

        nn, _ = cKDTree(lamp_pos).query(lamp_pos, k=2)
        gap = 1.6 * float(np.median(nn[:, 1]))
    else:
        gap = 0.1
    return order, gap


def solve_waypoints(
    ctx: PlanContext,
    targets: list[LampTarget],
    order: NDArray[np.int64],
    start: NDArray[np.float64],
) -> tuple[list[Waypoint], list[tuple[int, str]]]:
    """IK along the order, each solve seeded by the previous solution (the canonical seeds
    when that fails or collides): the waypoints reached, and the points (index, reason)
    with no collision-free solution."""
    arm, ik, world = ctx.arm, ctx.ik, ctx.world
    waypoints: list[Waypoint] = []
    unreachable: list[tuple[int, str]] = []
    seed = start
    for i in order:
        tg = targets[i]
        res = ik.solve(tg.position, tg.axis, seed)
        tried = [res]
        if not res.ok or world.in_collision(res.q):
            for s in canonical_seeds(tg.position):
                r2 = ik.solve(tg.position, tg.axis, s)
                tried.append(r2)
                if r2.ok and not world.in_collision(r2.q):
                    # at the turns nearest the arm's last configuration, not the seed's
                    res = replace(r2, q=nearest_turn(r2.q, seed, arm.lower, arm.upper))
                    break
        if res.ok and not world.in_collision(res.q):
            waypoints.append(Waypoint(tg, res.q, arm.pose(res.q, "lamp"), int(i)))
            seed = res.q
        else:
            unreachable.append((int(i), _unreachable_reason(ctx, tg, tried)))
    return waypoints, unreachable


def _unreachable_reason(ctx: PlanContext, tg: LampTarget, tried: list[IkResult]) -> str:
    """Why no solution in ``tried`` (the IK results for ``tg``) is a waypoint."""
    ok = [r for r in tried if r.ok]
    if ok:
        pair = ctx.world.colliding_pair(ok[0].q)
        return (
            f"every IK solution collides ({pair[0]} with {pair[1]})"
            if pair
            else "every IK solution collides"
        )
    reach = float(np.linalg.norm(tg.position - np.array([0.0, 0.0, ctx.arm.spec.dh["d"][0]])))
    return f"no IK solution (lamp {reach:.2f} m from the shoulder); {tried[0].reason}"


def group_strokes(ctx: PlanContext, waypoints: list[Waypoint], gap: float) -> list[list[int]]:
    """Runs of neighbouring, directly connectable waypoints (indices into ``waypoints``):
    each next one within ``gap`` of the last, a joint step within
    ``stroke_max_joint_step_rad``, and the straight joint segment between them free."""
    cfg = ctx.cfg
    strokes: list[list[int]] = []
    for k, w in enumerate(waypoints):
        if strokes:
            prev = waypoints[strokes[-1][-1]]
            near = np.linalg.norm(w.target.position - prev.target.position) <= gap
            step = np.abs(w.q - prev.q).max() <= cfg.stroke_max_joint_step_rad
            if near and step and ctx.world.segment_free(prev.q, w.q, cfg.check_step_rad):
                strokes[-1].append(k)
                continue
        strokes.append([k])
    return strokes


def sweep_start(cfg: PlanningConfig, gap: float) -> tuple[float, LampModel | None, float]:
    """(the points' spacing in m: what each point stands for, at most the lamp's diameter;
    the lamp model, None without the dose model; the strokes' first lamp speed in m/s: the
    speed cap, or slower, the sweep speed that doses the rows' worst point)."""
    spacing = min(gap / 1.6, cfg.lamp_diameter_m)
    v0 = cfg.max_lamp_speed_m_s
    dc = cfg.dose
    if not dc.enabled:
        return spacing, None, v0
    from planning.dose import LampModel, sweep_speed

    lamp_model = LampModel.from_reference(
        cfg.lamp_diameter_m, dc.irradiance_mW_cm2, dc.reference_distance_m
    )
    v0 = min(v0, sweep_speed(lamp_model, cfg.standoff_m, spacing, dc.required_mJ_cm2 * dc.margin))
    return spacing, lamp_model, v0


def retreat_q(ctx: PlanContext, w: Waypoint) -> NDArray[np.float64]:
    """The configuration ``retreat_m`` above waypoint ``w`` along its normal (the lamp's axis
    kept), or ``w.q`` when there is no room."""
    up = w.target.position + ctx.cfg.retreat_m * w.target.normal
    r = ctx.ik.solve(up, w.target.axis, w.q)
    if not r.ok or ctx.world.in_collision(r.q):
        return w.q  # no room to retreat: leave straight from the waypoint
    return r.q


#: A stroke's approach that OMPL did not find in ``ompl_time_s`` is tried once more with this
#: many times that before the stroke is dropped (:class:`StrokeUnreachable`).
APPROACH_RETRY = 3.0


def travel(
    ctx: PlanContext,
    pieces: list[Piece],
    qa: NDArray[np.float64],
    qb: NDArray[np.float64],
    where: str,
    time_s: float | None = None,
) -> None:
    """Append the moves of a collision-free joint path from ``qa`` to ``qb`` (straight or
    OMPL, ``time_s`` or ``ompl_time_s``) to ``pieces``."""
    cfg = ctx.cfg
    t_ompl = cfg.ompl_time_s if time_s is None else time_s
    path = joint_path(ctx.world, qa, qb, t_ompl, cfg.check_step_rad, cfg.seed, where)
    for a, b in zip(path[:-1], path[1:], strict=True):
        if np.abs(b - a).max() > 1e-9:
            pieces.append(ctx.move(a, b, where))


def joinable_low(
    ctx: PlanContext,
    a: Waypoint,
    b: Waypoint,
    keep_out: NDArray[np.float64] | None,
    keep_out_m: float,
) -> bool:
    """Whether the end of one stroke (``a``) may go straight to the start of the next
    (``b``) at the standoff, the lamp off: lamp positions within ``planning.join_low_m`` and
    normals within 10 degrees of each other, the lamp's footprint along the way no nearer a
    keep-out point than the buffer (never low over an object), and the straight joint
    segment collision-free at the checker's step."""
    cfg = ctx.cfg
    if cfg.join_low_m <= 0:
        return False
    pa, pb = a.target.position, b.target.position
    if np.linalg.norm(pb - pa) > cfg.join_low_m or float(a.target.normal @ b.target.normal) < (
        np.cos(np.radians(10.0))
    ):
        return False
    if keep_out is not None and len(keep_out) and keep_out_m > 0:
        from scipy.spatial import cKDTree

        n = max(2, int(np.ceil(np.linalg.norm(pb - pa) / 0.01)) + 1)
        f = np.linspace(0.0, 1.0, n)[:, None]
        foot = (1 - f) * a.target.point + f * b.target.point
        d, _ = cKDTree(keep_out).query(foot, distance_upper_bound=keep_out_m)
        if (d < keep_out_m).any():
            return False
    return bool(ctx.world.segment_free(a.q, b.q, cfg.check_step_rad))


def lay_pieces(
    ctx: PlanContext,
    waypoints: list[Waypoint],
    strokes: list[list[int]],
    start: NDArray[np.float64],
    back_off: bool,
    home: NDArray[np.float64],
    spacing: float,
    v0: float,
    keep_out: NDArray[np.float64] | None = None,
    keep_out_m: float = 0.0,
) -> StrokeTiming:
    """Every piece of the plan in order: a back-off along the lamp axis from a start near a
    surface (``back_off``); per stroke the approach (a joint path to above its first
    waypoint, then along the normal), its lamp piece (a spline through its knots at the
    speed cap ``v0``, or a lone point's dwell of ``spacing / v0``), the retreat along the
    normal; the joint path home. Two strokes :func:`joinable_low` are joined by one straight
    move at the standoff, the lamp off, instead of retreat, path and approach."""
    cfg, world = ctx.cfg, ctx.world
    timing = StrokeTiming([], waypoints, strokes)
    pieces = timing.pieces
    where_q = start
    if back_off:
        off = back_off_q(ctx.arm, ctx.ik, world, start, cfg)
        if off is not None:
            pieces.append(ctx.move(start, off, "back off"))
            where_q = off
    joined = False  # the stroke before ended with a low join to this one's first waypoint
    for si, stroke in enumerate(strokes):
        first, last = waypoints[stroke[0]], waypoints[stroke[-1]]
        if not joined:
            above = retreat_q(ctx, first)
            n0 = len(pieces)
            try:
                travel(ctx, pieces, where_q, above, f"stroke {si + 1}: approach")
            except PlanningError:
                # once more with APPROACH_RETRY times the OMPL time before the stroke is
                # given up (the whole plan's re-plans no longer come: the plan succeeds)
                del pieces[n0:]
                try:
                    travel(
                        ctx, pieces, where_q, above, f"stroke {si + 1}: approach",
                        cfg.ompl_time_s * APPROACH_RETRY,
                    )  # fmt: skip
                except PlanningError as e:
                    raise StrokeUnreachable(si, str(e), origin=where_q) from None
            if np.abs(first.q - above).max() > 1e-9:
                if not world.segment_free(above, first.q, cfg.check_step_rad):
                    raise StrokeUnreachable(
                        si, f"stroke {si + 1}: the approach along the normal collides"
                    )
                pieces.append(ctx.move(above, first.q, f"stroke {si + 1}: approach"))
        timing.piece_at.append(len(pieces))
        if len(stroke) > 1:
            qs = stroke_knots([waypoints[k] for k in stroke], ctx.ik)
            timing.knots.append(qs)
            timing.speed.append(np.full(len(qs), v0))
            pieces.append(
                stroke_piece(qs, ctx.arm, timing.speed[-1], ctx.vel, ctx.acc, f"stroke {si + 1}")
            )
        else:  # a lone point: rest over it as long as a sweep would spend on it
            timing.knots.append(None)
            timing.speed.append(np.array([spacing / v0]))
            pieces.append(dwell_piece(first.q, spacing / v0))
        nxt = waypoints[strokes[si + 1][0]] if si + 1 < len(strokes) else None
        joined = nxt is not None and joinable_low(ctx, last, nxt, keep_out, keep_out_m)
        if joined and nxt is not None:
            pieces.append(ctx.move(last.q, nxt.q, f"stroke {si + 1}: join low"))
            where_q = nxt.q
            continue
        up = retreat_q(ctx, last)
        if np.abs(up - last.q).max() > 1e-9:
            if not world.segment_free(last.q, up, cfg.check_step_rad):
                raise StrokeUnreachable(
                    si, f"stroke {si + 1}: the retreat along the normal collides"
                )
            pieces.append(ctx.move(last.q, up, f"stroke {si + 1}: retreat"))
        where_q = up
    travel(ctx, pieces, where_q, home, "return home")
    return timing


class Sampler:
    """The trajectory of a :class:`StrokeTiming` as it is now, called again after every
    re-timing: the pieces sampled at ``sample_hz`` and the lamp on where
    :func:`lamp_on_mask` allows it on stroke samples. The first call checks the stroke
    samples for collisions; the dose timing re-times strokes along the same splines (the
    same geometry, other times), so later trajectories pass through the checked paths."""

    def __init__(
        self,
        ctx: PlanContext,
        timing: StrokeTiming,
        home: NDArray[np.float64],
        gap: float,
        keep_out: NDArray[np.float64] | None,
        keep_out_m: float,
    ) -> None:
        self.ctx, self.timing, self.home = ctx, timing, home
        self.gap, self.keep_out, self.keep_out_m = gap, keep_out, keep_out_m
        self.checked = False

    def __call__(self) -> Trajectory:
        ctx = self.ctx
        tr = sample_pieces(self.timing.pieces, ctx.cfg.sample_hz, self.home)
        if not self.checked:
            check_stroke_samples(ctx.world, tr, self.timing.pieces, ctx.cfg, self.timing)
            self.checked = True
        on = lamp_on_mask(
            ctx.arm,
            tr.q[tr.lamp],
            [w.target for w in self.timing.waypoints],
            ctx.cfg,
            self.gap,
            self.keep_out,
            self.keep_out_m,
        )
        lamp = tr.lamp.copy()
        lamp[np.flatnonzero(tr.lamp)[~on]] = False
        if self.timing.on_share:
            _programme_off(self.timing, tr.t, tr.q, lamp)
        return Trajectory(tr.t, tr.q, tr.qd, tr.qdd, lamp)


def _programme_off(
    timing: StrokeTiming, t: NDArray[np.float64], q: NDArray[np.float64], lamp: NDArray[np.bool_]
) -> None:
    """The dose programme's lamp-off intervals (``timing.on_share``) applied to a sampled
    trajectory's lamp schedule, in place: off only, never on."""
    from planning.dose_lp import ON_SHARE_MIN

    piece_of = np.searchsorted(timing.starts(), t, side="right") - 1
    for si, share in timing.on_share.items():
        sel = np.flatnonzero(lamp & (piece_of == timing.piece_at[si]))
        qs = timing.knots[si]
        if not len(sel):
            continue
        if qs is None:  # a dwell: one group
            if share[0] < ON_SHARE_MIN:
                lamp[sel] = False
            continue
        k0, k1, f = knot_share(qs, q[sel])
        lamp[sel[(1.0 - f) * share[k0] + f * share[k1] < ON_SHARE_MIN]] = False


def flown_length(waypoints: list[Waypoint], strokes: list[list[int]]) -> float:
    """The lamp's tour over the waypoints flown, in the order flown (strokes, then their
    waypoints), m: unreachable and dropped points are not part of it (they were counted
    before, so a plan that dropped a stroke reported the tour it did not fly)."""
    flown = [i for st in strokes for i in st]
    if len(flown) < 2:
        return 0.0
    pos = np.array([waypoints[i].target.position for i in flown], np.float64)
    return path_length(pos, np.arange(len(flown)))


def plan(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    cfg: PlanningConfig,
    cloud: NDArray[np.float64] | None = None,
    arm: ArmModel | None = None,
    start_q: NDArray[np.float64] | None = None,
    keep_out: NDArray[np.float64] | None = None,
    keep_out_m: float = 0.0,
    surface: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    nontarget_samples: NDArray[np.float64] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> Plan:
    """Plan the disinfection of ``points`` (base frame) with outward unit ``normals``,
    starting at ``start_q`` (default ``home_q``; a start near a surface first backs the lamp
    off along its axis) and ending at ``home_q``. The lamp stays off wherever its footprint
    comes within ``keep_out_m`` of a ``keep_out`` point (the non-target cloud).

    The stages, each timed in ``Plan.timings_ms``: setup (:class:`PlanContext`), ordering
    (:func:`end_configurations`, :func:`visiting_order`), ik (:func:`solve_waypoints`),
    strokes (:func:`group_strokes`), paths_and_timing (:func:`lay_pieces`), sampling
    (:class:`Sampler`), dose (:func:`dose_timing`, with the dose model). ``progress`` is
    told each stage's name and time (ms) as it ends (``uvd plan`` shows long plans')."""
    lap = _Laps(progress)
    points, normals = checked_inputs(points, normals)
    ctx = PlanContext.build(cfg, arm, cloud)
    lap("setup")
    home, start = end_configurations(ctx, start_q)
    targets = lamp_targets(points, normals, cfg.standoff_m)
    home_lamp = ctx.arm.pose(start, "lamp")[:3, 3]
    lamp_pos = np.array([t.position for t in targets]).reshape(-1, 3)
    order, gap = visiting_order(cfg, lamp_pos, home_lamp)
    lap("ordering")
    waypoints, unreachable = solve_waypoints(ctx, targets, order, start)
    lap("ik")
    strokes = group_strokes(ctx, waypoints, gap)
    lap("strokes")
    spacing, lamp_model, v0 = sweep_start(cfg, gap)
    last_origin: NDArray[np.float64] | None = None  # where the last no-path failure began
    while True:
        try:
            timing = lay_pieces(
                ctx, waypoints, strokes, start, start_q is not None, home, spacing, v0,
                keep_out, keep_out_m,
            )  # fmt: skip
            lap("paths_and_timing")
            sampler = Sampler(ctx, timing, home, gap, keep_out, keep_out_m)
            traj = sampler()
            lap("sampling")
            break
        except StrokeUnreachable as e:
            # a spline that collides between two waypoints: the stroke is split there (two
            # strokes, each with its approach and retreat); a stroke that cannot be flown:
            # its points are unreachable, the others are laid again (the run then says which
            # points were left and why); none left: the plan fails as a whole, and the
            # machine's re-plans try again
            si = e.stroke
            if e.split_after is not None:
                st, j = strokes[si], e.split_after
                strokes = [*strokes[:si], st[: j + 1], st[j + 1 :], *strokes[si + 1 :]]
                lap("paths_and_timing")
                continue
            if e.origin is not None:
                if last_origin is not None and np.allclose(e.origin, last_origin, atol=1e-9):
                    # a second stroke in a row with no path from the same place: that place
                    # may be what is boxed in (the stroke before ends there); when home
                    # cannot be reached from it either, that stroke goes instead
                    if not _reaches(ctx, e.origin, home):
                        if si == 0:
                            raise PlanningError(
                                f"no path from the start configuration ({e})"
                            ) from None
                        si -= 1
                        e = StrokeUnreachable(si, f"stroke {si + 1}: no path on from its end ({e})")
                last_origin = e.origin
            if len(strokes) <= 1:
                raise e from None
            waypoints, strokes = drop_stroke(waypoints, strokes, si, str(e), unreachable)
            lap("paths_and_timing")
    dose_report = None
    if lamp_model is not None and waypoints:
        from planning.dose import tangent_samples

        if surface is None:
            surface = tangent_samples(
                np.array([w.target.point for w in waypoints]),
                np.array([w.target.normal for w in waypoints]),
                spacing / 2,
                cfg.dose.sample_spacing_m,
            )
        inputs = DoseInputs(
            lamp_model,
            surface,
            nontarget_samples if nontarget_samples is not None else keep_out,
            keep_out,
        )
        settings = DoseTimingConfig.from_planning(cfg, spacing, ctx.vel, ctx.acc, keep_out_m)
        traj, dose_report = dose_timing(traj, sampler, timing, ctx.arm, inputs, settings)
        lap("dose")
    done_t = waypoint_done_times(traj, timing.pieces, timing.piece_at, strokes, waypoints)
    return Plan(
        arm=ctx.arm,
        waypoints=waypoints,
        unreachable=unreachable,
        strokes=strokes,
        ordering=cfg.ordering,
        tour_length_m=flown_length(waypoints, strokes),
        trajectory=traj,
        timings_ms=lap.ms,
        transition_s=float(sum(pc.duration for pc in timing.pieces if pc.kind == "move")),
        waypoint_done_t=done_t,
        dose=dose_report,
    )


def _reaches(ctx: PlanContext, qa: NDArray[np.float64], qb: NDArray[np.float64]) -> bool:
    """Whether a collision-free joint path from ``qa`` to ``qb`` is found (straight or OMPL)."""
    cfg = ctx.cfg
    try:
        joint_path(ctx.world, qa, qb, cfg.ompl_time_s, cfg.check_step_rad, cfg.seed, "check")
    except PlanningError:
        return False
    return True


def drop_stroke(
    waypoints: list[Waypoint],
    strokes: list[list[int]],
    si: int,
    why: str,
    unreachable: list[tuple[int, str]],
) -> tuple[list[Waypoint], list[list[int]]]:
    """The waypoints and strokes without stroke ``si``; its points appended to
    ``unreachable`` with ``why``."""
    bad = set(strokes[si])
    unreachable.extend((waypoints[k].index, why) for k in strokes[si])
    keep = [k for k in range(len(waypoints)) if k not in bad]
    new_index = {old: new for new, old in enumerate(keep)}
    return (
        [waypoints[k] for k in keep],
        [[new_index[k] for k in s] for j, s in enumerate(strokes) if j != si],
    )


@dataclass(frozen=True)
class DoseTimingConfig:
    """The settings of :func:`dose_timing`, built once from the planning configuration
    (:meth:`from_planning`) with the plan's point spacing and scaled joint limits."""

    required_mJ_cm2: float  # the dose D every reachable sample needs
    margin: float  # the speeds aim at D times this
    sample_spacing_m: float  # of the non-target samples (and the area per sample)
    time_step_s: float  # between the lamp-on samples of the dose map
    max_iterations: int  # speed corrections after the first dose map
    speed_solver: str  # 'lp' (the linear programme first) or 'iterative'
    sample_hz: float  # of the trajectory
    standoff_m: float
    lamp_radius_m: float
    max_lamp_speed_m_s: float
    spacing_m: float  # the cleaning points' spacing: what each point stands for
    keep_out_m: float  # samples this near a keep-out point are not the target's
    vel: NDArray[np.float64]  # (6,) rad/s, the scaled joint limits of the re-timed strokes
    acc: NDArray[np.float64]  # (6,) rad/s^2
    object_max_fraction: float | None = None  # of D, on the non-target samples (lp only)
    #: with the bound: the programme may switch the lamp off (without a bound it is not tried:
    #: measured on the kiosk tray, the programme then never wants the lamp off)
    lamp_off: bool = True
    #: the target samples that must get the dose: farther than this from a keep-out point and
    #: within the lamp's radius of a cleaning point; None: the paper's rule, the samples the
    #: cleaning points stand for outside the buffer (``keep_out_m``)
    required_margin_m: float | None = None

    @classmethod
    def from_planning(
        cls,
        cfg: PlanningConfig,
        spacing_m: float,
        vel: NDArray[np.float64],
        acc: NDArray[np.float64],
        keep_out_m: float = 0.0,
    ) -> DoseTimingConfig:
        dc = cfg.dose
        return cls(
            required_mJ_cm2=dc.required_mJ_cm2,
            margin=dc.margin,
            sample_spacing_m=dc.sample_spacing_m,
            time_step_s=dc.time_step_s,
            max_iterations=dc.max_iterations,
            speed_solver=dc.speed_solver,
            sample_hz=cfg.sample_hz,
            standoff_m=cfg.standoff_m,
            lamp_radius_m=cfg.lamp_diameter_m / 2,
            max_lamp_speed_m_s=cfg.max_lamp_speed_m_s,
            spacing_m=spacing_m,
            keep_out_m=keep_out_m,
            object_max_fraction=dc.object_max_fraction,
            lamp_off=dc.lamp_off_intervals,
            required_margin_m=dc.required_margin_m,
            vel=vel,
            acc=acc,
        )


@dataclass(frozen=True)
class DoseInputs:
    """What the dose is computed over: the lamp model, the target surface samples (points,
    unit normals: (N, 3) each), the non-target points (dosed only to report it) and the
    keep-out points (their buffer is not the target's)."""

    lamp: LampModel
    surface: tuple[NDArray[np.float64], NDArray[np.float64]]
    nontarget: NDArray[np.float64] | None
    keep_out: NDArray[np.float64] | None


def dose_timing(
    traj: Trajectory,
    schedule: Callable[[], Trajectory],
    timing: StrokeTiming,
    arm: ArmModel,
    inputs: DoseInputs,
    dc: DoseTimingConfig,
) -> tuple[Trajectory, DoseReport]:
    """Dose-constrained timing: the strokes start at the sweep speed that doses the rows'
    worst point (``sweep_speed``); with the ``lp`` solver, every knot's speed is set at once
    (:func:`lp_speeds`); then, from the dose map of the whole lamp-on trajectory, every
    target sample still under the dose slows the knots of the stroke that passes nearest it
    (the TOPPRA lamp-speed cap at those knots, so the rest of the stroke keeps its speed),
    or lengthens the dwell of a lone point, until every reachable sample has it. ``timing``
    is re-timed in place; ``schedule`` samples it."""
    from planning.dose import DoseReport
    from planning.dose import dose_map_compiled as dose_map

    D = dc.required_mJ_cm2
    lamp = inputs.lamp
    pts, nrm = (np.asarray(a, np.float64) for a in inputs.surface)
    nt = _nontarget_samples(inputs.nontarget, dc.sample_spacing_m)
    reach = _reachable(pts, timing.waypoints, inputs.keep_out, dc)
    stride = max(1, int(round(dc.time_step_s * dc.sample_hz)))
    dt = stride / dc.sample_hz
    v_start = float(
        max(
            (sp.max() for q_, sp in zip(timing.knots, timing.speed, strict=True) if q_ is not None),
            default=dc.spacing_m / max(float(timing.speed[0][0]), 1e-9),
        )
    )
    lp = None
    spilled = np.zeros(len(pts), bool)  # left under D by the spill bound
    if dc.speed_solver == "lp":
        spill = (
            (nt, np.tile([0.0, 0.0, 1.0], (len(nt), 1)), D * dc.object_max_fraction)
            if dc.object_max_fraction is not None and len(nt)
            else None
        )
        lp = lp_speeds(
            traj, timing, arm, lamp, pts[reach], nrm[reach], stride, dt, v_start, dc, spill
        )
        if lp is not None:
            traj = schedule()
            if lp.yielded is not None:
                spilled[np.flatnonzero(reach)[lp.yielded]] = True
    # the correction loop doses what the programme left short by its model, not what it left
    # short for the spill bound
    correct = reach & ~spilled
    # a correction slows the knots near a short sample by the shortfall to this power. After
    # the programme the shortfalls are small (under 3%, where acceleration rounds the speed
    # changes) and one strong correction ends them (measured on the benchmark table: gain 5,
    # one correction, lamp time +0.2%; gain 1 needs six). Alone, the iterative loop's first
    # maps are far off and a strong gain over-slows (gain 3 there: 23% more lamp time).
    gain = 5.0 if lp is not None else 1.0
    it = 0
    for it in range(dc.max_iterations + 1):
        idx = np.flatnonzero(traj.lamp)[::stride]
        poses = arm.poses(traj.q[idx], "lamp") if len(idx) else np.zeros((0, 4, 4))
        dose = dose_map(lamp, poses, dt, pts, nrm)
        short = np.flatnonzero(correct & (dose < D))
        if len(short) == 0 or it == dc.max_iterations or len(idx) == 0:
            break
        factor = _slow_down_factors(traj, timing, idx, poses, pts, dose, short, gain, dc)
        if not factor:
            break
        touched = _apply_factors(timing, factor, v_start, dc.spacing_m)
        for si in touched:
            timing.retime(si, arm, dc.vel, dc.acc)
        if not touched:
            break
        traj = schedule()
    # every way out of the loop leaves ``poses`` and ``dose`` of the final trajectory
    nt_dose = (
        dose_map(lamp, poses, dt, nt, np.tile([0.0, 0.0, 1.0], (len(nt), 1)))
        if len(nt)
        else np.zeros(0)
    )
    area = dc.sample_spacing_m**2
    report = DoseReport(
        required=D,
        samples=pts,
        normals=nrm,
        dose=dose,
        reachable=reach,
        sample_area_m2=area,
        nontarget_dose=nt_dose,
        lower_bound_s=D * float(reach.sum()) * area / lamp.power_on_plane,
        lamp_on_s=float(traj.lamp.sum()) / dc.sample_hz,
        iterations=it,
        solver="lp" if lp is not None else "iterative",
        lp_ms=lp.solve_ms if lp is not None else 0.0,
        spill_bound_mJ_cm2=(
            D * dc.object_max_fraction
            if dc.object_max_fraction is not None and lp is not None and lp.yielded is not None
            else None
        ),
        short_by_spill=spilled,
    )
    return traj, report


def _nontarget_samples(
    nontarget: NDArray[np.float64] | None, spacing_m: float
) -> NDArray[np.float64]:
    """The non-target points thinned to one per voxel of ``spacing_m`` ((0, 3) for none)."""
    if nontarget is None or not len(nontarget):
        return np.zeros((0, 3))
    from selection.voxels import voxel_nearest_to_centroid

    nt = np.asarray(nontarget, np.float64)
    return nt[voxel_nearest_to_centroid(nt, spacing_m)]


def _reachable(
    pts: NDArray[np.float64],
    waypoints: list[Waypoint],
    keep_out: NDArray[np.float64] | None,
    dc: DoseTimingConfig,
) -> NDArray[np.bool_]:
    """The samples that must get the dose. With ``required_margin_m`` (the default): every
    sample under the lamp's disc from some cleaning point and farther than the margin from
    every keep-out point: the free surface up to the objects, the dose model deciding how
    the lamp doses what lies between the buffer and them. Without: the paper's rule, the
    samples the cleaning points stand for (a voxel's half-diagonal) outside the buffer (the
    buffer zone not cleaned by design)."""
    from scipy.spatial import cKDTree

    wp = np.array([w.target.point for w in waypoints])
    radius = dc.lamp_radius_m
    if dc.required_margin_m is None:
        within, margin = min(dc.spacing_m * np.sqrt(2) / 2, radius), dc.keep_out_m
    else:
        within, margin = radius, dc.required_margin_m
    reach: NDArray[np.bool_] = cKDTree(wp).query(pts)[0] <= within + 1e-9
    if keep_out is not None and len(keep_out) and margin > 0:
        near = cKDTree(keep_out).query(pts, distance_upper_bound=margin)[0]
        reach &= ~(near < margin)
    return reach


def _slow_down_factors(
    traj: Trajectory,
    timing: StrokeTiming,
    idx: NDArray[np.int64],
    poses: NDArray[np.float64],
    pts: NDArray[np.float64],
    dose: NDArray[np.float64],
    short: NDArray[np.int64],
    gain: float,
    dc: DoseTimingConfig,
) -> dict[tuple[int, int], float]:
    """(stroke, knot) -> how much slower: each short sample (``short``, into ``pts``) slows
    the knot of the lamp-on sample whose footprint passes nearest it, and that knot's
    neighbours, by its shortfall to the power ``gain`` (at most 3x); samples no pass
    covers with the lamp's disc are left (slowing cannot help)."""
    from scipy.spatial import cKDTree

    D = dc.required_mJ_cm2
    radius = dc.lamp_radius_m
    starts = timing.starts()
    foot = poses[:, :3, 3] + dc.standoff_m * poses[:, :3, 2]
    dist, j = cKDTree(foot).query(pts[short])
    factor: dict[tuple[int, int], float] = {}
    piece_of = np.searchsorted(starts, traj.t[idx[j]], side="right") - 1
    for sample_k, (d_, jj, pc) in enumerate(zip(dist, j, piece_of, strict=True)):
        if d_ > radius or pc not in timing.piece_at:
            continue  # no pass under the lamp's disc: slowing cannot help
        si = timing.piece_at.index(int(pc))
        qs = timing.knots[si]
        knot = 0 if qs is None else int(np.argmin(np.abs(qs - traj.q[idx[jj]]).max(axis=1)))
        f = min(3.0, (D * dc.margin / max(dose[short[sample_k]], 1e-3 * D)) ** gain)
        # the lamp doses a point over the stretch of pass within its radius of it: slow the
        # nearest knot and its neighbours (knots are a quarter spacing apart; measured on the
        # benchmark table: 1 knot each side wastes the least lamp time)
        n_k = 1 if qs is None else len(qs)
        reach_k = 1
        for kk in range(max(0, knot - reach_k), min(n_k, knot + reach_k + 1)):
            factor[(si, kk)] = max(factor.get((si, kk), 1.0), f)
    return factor


def _apply_factors(
    timing: StrokeTiming, factor: dict[tuple[int, int], float], v_start: float, spacing: float
) -> set[int]:
    """Slow the knots (lengthen the dwells) by ``factor``, never slower than a tenth of the
    sweep speed (or a dwell ten times longer: a sample the model cannot dose there stays
    short, and is reported); the strokes whose speeds changed."""
    touched = set()
    for (si, knot), f in factor.items():
        if timing.knots[si] is None:
            new = min(timing.speed[si][0] * f, 10.0 * spacing / v_start)
        else:
            new = max(timing.speed[si][knot] / f, v_start / 10.0)
        at = knot if timing.knots[si] is not None else 0
        if new != timing.speed[si][at]:
            timing.speed[si][at] = new
            touched.add(si)
    return touched


def knot_share(
    qs: NDArray[np.float64], q: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """For configurations ``q`` on the joint path through the knots ``qs``: the knots before
    and after each (k0, k1 = k0 + 1, or both the end knot) and the fraction f of the way
    from k0 to k1, by projection on the nearer of the two segments at the nearest knot."""
    from scipy.spatial import cKDTree

    n = len(qs)
    k = cKDTree(qs).query(q)[1]
    fwd0 = np.minimum(k, n - 2)
    bwd0 = np.maximum(k - 1, 0)
    ff, df = _on_segments(qs, q, fwd0)
    fb, db = _on_segments(qs, q, bwd0)
    use_f = df <= db
    k0 = np.where(use_f, fwd0, bwd0)
    f = np.where(use_f, ff, fb)
    return k0, np.minimum(k0 + 1, n - 1), f


def _on_segments(
    qs: NDArray[np.float64], q: NDArray[np.float64], seg0: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each configuration of ``q`` projected on the knot segment from ``qs[seg0]`` to the
    next knot (the end knot's segment is a point): the fraction along it in [0, 1] and the
    distance to it."""
    n = len(qs)
    a, b = qs[seg0], qs[np.minimum(seg0 + 1, n - 1)]
    d = b - a
    f = np.clip(((q - a) * d).sum(axis=1) / np.maximum((d * d).sum(axis=1), 1e-18), 0.0, 1.0)
    return f, np.linalg.norm(a + f[:, None] * d - q, axis=1)


def lp_speeds(
    traj: Trajectory,
    timing: StrokeTiming,
    arm: ArmModel,
    lamp: LampModel,
    pts: NDArray[np.float64],
    nrm: NDArray[np.float64],
    stride: int,
    dt: float,
    v_start: float,
    dc: DoseTimingConfig,
    spill: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None,
) -> LpResult | None:
    """Every knot's lamp speed (and every lone point's dwell) at once from the linear
    programme of ``planning.dose_lp``, then the strokes re-timed with them (in place:
    ``timing``'s pieces and speeds). The same bounds as the correction loop: no faster than
    the speed cap, no slower than a tenth of the sweep speed, no dwell over ten sweeps'.
    None (nothing changed) when there is no lamp-on sample, no sample, or no solution."""
    from planning.dose_lp import lp_time_scales

    idx = np.flatnonzero(traj.lamp)[::stride]
    if len(idx) == 0 or len(pts) == 0:
        return None
    poses = arm.poses(traj.q[idx], "lamp")
    piece_of = np.searchsorted(timing.starts(), traj.t[idx], side="right") - 1
    group = np.full(len(idx), -1, np.int64)
    group_b = np.zeros(len(idx), np.int64)
    frac_b = np.zeros(len(idx))
    # each sample's time at the reference pace: where the reference is slower than its cap
    # (speeding up and slowing down at a stroke's ends) the model takes the cap's time, so it
    # never counts on time that a faster cap would not keep
    nxt = np.minimum(idx + 1, len(traj.q) - 1)
    speed = (
        np.linalg.norm(arm.poses(traj.q[nxt], "lamp")[:, :3, 3] - poses[:, :3, 3], axis=1)
        * dc.sample_hz
    )
    dts = np.full(len(idx), dt)
    first: list[int] = []
    lo: list[NDArray[np.float64]] = []
    hi: list[NDArray[np.float64]] = []
    n = 0
    for si, qs in enumerate(timing.knots):
        sel = np.flatnonzero(piece_of == timing.piece_at[si])
        first.append(n)
        if qs is None:  # a dwell: its group's w stretches the dwell time
            group[sel] = group_b[sel] = n
            lo.append(np.array([0.05]))
            hi.append(np.array([10.0 * dc.spacing_m / v_start / float(timing.speed[si][0])]))
            n += 1
            continue
        v_ref = timing.speed[si]
        if len(sel):
            k0, k1, f = knot_share(qs, traj.q[idx[sel]])
            group[sel], group_b[sel], frac_b[sel] = n + k0, n + k1, f
            # TOPPRA's cap there (pace linear)
            cap = MARGIN / ((1.0 - f) / v_ref[k0] + f / v_ref[k1])
            dts[sel] = dt * np.minimum(1.0, speed[sel] / cap)
        lo.append(v_ref / dc.max_lamp_speed_m_s)
        hi.append(v_ref / (v_start / 10.0))
        n += len(qs)
    keep = group >= 0
    w_lo, w_hi = np.concatenate(lo), np.concatenate(hi)
    res = lp_time_scales(
        pts,
        nrm,
        poses[keep],
        dts[keep],
        group[keep],
        group_b[keep],
        frac_b[keep],
        n,
        np.minimum(w_lo, w_hi),
        w_hi,
        lamp.radius_m,
        lamp.radiance,
        dc.required_mJ_cm2 * dc.margin,
        spill,
        dc.lamp_off,
    )
    if res is None:
        return None
    timing.on_share.clear()
    for si, qs in enumerate(timing.knots):
        g = first[si]
        if res.on_fraction is not None:
            share = res.on_fraction[g : g + (1 if qs is None else len(qs))]
            if (share < 1.0 - 1e-6).any():
                timing.on_share[si] = share.copy()
        if qs is None:
            timing.speed[si][0] = float(timing.speed[si][0]) * res.scale[g]
        else:
            timing.speed[si][:] = timing.speed[si] / res.scale[g : g + len(qs)]
        timing.retime(si, arm, dc.vel, dc.acc)
    return res


def waypoint_done_times(
    traj: Trajectory,
    pieces: list[Piece],
    stroke_piece_at: list[int],
    strokes: list[list[int]],
    waypoints: list[Waypoint],
) -> NDArray[np.float64]:
    """When each waypoint's dose is complete: half-way (in time) from its arrival to the next
    waypoint of the stroke; the end of the stroke's lamp piece for the last (and lone) one."""
    from scipy.spatial import cKDTree

    starts = np.concatenate([[0.0], np.cumsum([p.duration for p in pieces])])
    out = np.zeros(len(waypoints))
    for si, stroke in enumerate(strokes):
        k = stroke_piece_at[si]
        t0, t1 = starts[k], starts[k + 1]
        sel = np.flatnonzero((traj.t >= t0 - 1e-9) & (traj.t <= t1 + 1e-9))
        arrive = []
        lo = 0
        qs = traj.q[sel]
        tree = cKDTree(qs) if len(stroke) > 4 else None
        for wi in stroke:  # the stroke passes its waypoints in order: search forward only
            j = -1
            if tree is not None:
                # the nearest samples at or after the last arrival (the 16 nearest hold it
                # unless the path comes back near this configuration later)
                _, cand = tree.query(waypoints[wi].q, k=min(16, len(qs)))
                fwd = np.atleast_1d(cand)[np.atleast_1d(cand) >= lo]
                if len(fwd):
                    j = int(fwd[0])
            if j < 0:
                d = np.abs(qs[lo:] - waypoints[wi].q).max(axis=1)
                j = lo + int(np.argmin(d))
            arrive.append(float(traj.t[sel[j]]))
            lo = j
        for n, wi in enumerate(stroke):
            out[wi] = (arrive[n] + arrive[n + 1]) / 2 if n + 1 < len(stroke) else float(t1)
    return out


def back_off_q(
    arm: ArmModel, ik: LampIk, world: CollisionWorld, q: NDArray[np.float64], cfg: PlanningConfig
) -> NDArray[np.float64] | None:
    """A configuration with the lamp ``retreat_m`` back along its own axis (away from the
    surface it may be facing), reachable by a free straight joint segment; None if the
    lamp is not near anything, or there is no room."""
    pose = arm.pose(q, "lamp")
    if (
        cfg.retreat_m <= 0
        or world.point_clearance(pose[:3, 3]) > cfg.retreat_m + cfg.lamp_diameter_m / 2
    ):
        return None
    up = pose[:3, 3] - cfg.retreat_m * pose[:3, 2]
    r = ik.solve(up, pose[:3, 2], q)
    if not r.ok or world.in_collision(r.q) or not world.segment_free(q, r.q, cfg.check_step_rad):
        return None
    return r.q


def plan_transfer(
    q_from: NDArray[np.float64],
    q_to: NDArray[np.float64],
    cfg: PlanningConfig,
    cloud: NDArray[np.float64] | None = None,
    arm: ArmModel | None = None,
) -> Trajectory:
    """A lamp-off move between two configurations: back off along the lamp axis when near a
    surface, then a collision-free joint path (straight or OMPL), each segment a Ruckig move,
    sampled at ``sample_hz``. Used for the moves to the capture pose and home."""
    arm = arm or build_arm(cfg)
    world = build_world(arm, cfg, cloud)
    qa, qb = np.asarray(q_from, np.float64).reshape(6), np.asarray(q_to, np.float64).reshape(6)
    vel, acc = arm.max_vel * cfg.velocity_scale, arm.max_acc * cfg.acceleration_scale
    pieces: list[Piece] = []
    off = back_off_q(arm, LampIk(arm), world, qa, cfg) if not world.in_collision(qa) else None
    if off is not None:
        pieces.append(move_piece(qa, off, vel, acc, cfg.max_jerk_rad_s3, "back off"))
        qa = off
    path = joint_path(world, qa, qb, cfg.ompl_time_s, cfg.check_step_rad, cfg.seed, "transfer")
    for a, b in zip(path[:-1], path[1:], strict=True):
        if np.abs(b - a).max() > 1e-9:
            pieces.append(move_piece(a, b, vel, acc, cfg.max_jerk_rad_s3, "transfer"))
    if not pieces:
        pieces.append(dwell_piece(qb, 2.0 / cfg.sample_hz))
    traj = sample_pieces(pieces, cfg.sample_hz, qb)
    return Trajectory(traj.t, traj.q, traj.qd, traj.qdd, np.zeros(len(traj.t), bool))


#: Where, along each straight lamp segment of a stroke, extra spline knots are put: a cubic
#: spline through the waypoints alone swings wide of the straight lines at every corner.
KNOT_FRACTIONS = (0.1, 0.5, 0.9)


#: Waypoints closer than this (lamp travel, m) get no extra knots between them: the spline's
#: swing off a segment grows with the segment's length, and below this it stays well inside
#: ``lamp_on_tolerance_m``; dense plans (thousands of points) then have a quarter of the
#: knots and of TOPPRA's grid. Every segment of a plan at the paper's 70 mm spacing is longer.
KNOT_MIN_SEGMENT_M = 0.03


def stroke_knots(ws: list[Waypoint], ik: LampIk) -> NDArray[np.float64]:
    """Joint knots of a stroke: the waypoints, and IK solutions on the straight lamp line
    between neighbours (the lamp's axis interpolated), each seeded by the previous knot
    (on segments of at least ``KNOT_MIN_SEGMENT_M``)."""
    out = [ws[0].q]
    for a, b in zip(ws[:-1], ws[1:], strict=True):
        if np.linalg.norm(b.target.position - a.target.position) < KNOT_MIN_SEGMENT_M:
            out.append(b.q)
            continue
        for f in KNOT_FRACTIONS:
            pos = (1 - f) * a.target.position + f * b.target.position
            ax = (1 - f) * a.target.axis + f * b.target.axis
            r = ik.solve(pos, ax / np.linalg.norm(ax), out[-1])
            if r.ok:
                out.append(r.q)
        out.append(b.q)
    return np.asarray(out)


def sample_pieces(pieces: list[Piece], hz: float, home: NDArray[np.float64]) -> Trajectory:
    """Sample the concatenated pieces every 1/hz s (each piece evaluated on the global grid);
    samples of stroke pieces are the lamp's candidates."""
    dt = 1.0 / hz
    total = float(sum(p.duration for p in pieces))
    n = int(np.ceil(total / dt - 1e-9)) + 1
    # exactly every dt; the last sample holds the final rest state
    grid = np.asarray(np.arange(n) * dt, np.float64)
    q, qd, qdd = np.tile(home, (n, 1)), np.zeros((n, 6)), np.zeros((n, 6))
    lamp = np.zeros(n, bool)
    t0 = 0.0
    for k, p in enumerate(pieces):
        end = t0 + p.duration if k < len(pieces) - 1 else np.inf
        sel = np.flatnonzero((grid >= t0 - 1e-12) & (grid <= end + 1e-12))
        if len(sel):
            a, b, c = p.sample(grid[sel] - t0)
            q[sel], qd[sel], qdd[sel] = a, b, c
            lamp[sel] = p.kind == "stroke"
        t0 += p.duration
    return Trajectory(grid, q, qd, qdd, lamp)


def check_stroke_samples(
    world: CollisionWorld,
    traj: Trajectory,
    pieces: list[Piece],
    cfg: PlanningConfig,
    timing: StrokeTiming | None = None,
) -> None:
    """The splines of strokes leave the checked straight segments slightly: check them.
    With ``timing`` a collision names its stroke and the two waypoints it lies between
    (:class:`StrokeUnreachable` with ``split_after``)."""
    idx = np.flatnonzero(traj.lamp)
    starts = np.cumsum([0.0] + [p.duration for p in pieces])
    for k in idx[:: max(1, int(cfg.sample_hz // 50))]:
        if world.in_collision(traj.q[k]):
            pair = world.colliding_pair(traj.q[k])
            what = (
                f"stroke spline at t={traj.t[k]:.2f} s collides ({pair[0]} with {pair[1]})"
                if pair
                else "stroke collides"
            )
            piece = int(np.searchsorted(starts, traj.t[k] + 1e-12, side="right")) - 1
            if timing is not None and piece in timing.piece_at:
                si = timing.piece_at.index(piece)
                stroke = timing.strokes[si]
                split = None
                if len(stroke) > 1:  # between the waypoints nearest the colliding sample
                    lamp = world.arm.pose(traj.q[k], "lamp")[:3, 3]
                    pos = np.array([timing.waypoints[w].target.position for w in stroke])
                    j = int(np.argmin(np.linalg.norm(pos - lamp, axis=1)))
                    if j == len(stroke) - 1 or (
                        j > 0
                        and np.linalg.norm(pos[j - 1] - lamp) < np.linalg.norm(pos[j + 1] - lamp)
                    ):
                        j -= 1
                    split = j
                raise StrokeUnreachable(si, f"stroke {si + 1}: its {what}", split)
            raise PlanningError(what)
