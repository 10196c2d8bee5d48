"""Further wrist-camera viewpoints over a target larger than one frame (issue 21).

The target seen so far (its points in the base frame, cut at the arm's reach) is laid on a
grid of ``cell_m`` cells in its own least-squares plane. A cell is **seen** when its centre
lies inside a view's frustum (the image less a margin, in front of the camera, within the
depth range), **observed** when target points fall in it, and **unknown** when no view has
seen it. Where the target runs off the edge of a frame (``open_edge`` points: target pixels
on the image border), the surface is assumed to go on as it does on the seen side: an
unknown cell is a candidate when its mirror image through the nearest open-edge point is an
observed cell (a table continues as a table; a rail's bars continue along the rail, not
above or below it). Only candidate cells within ``max_reach_m`` of the reach origin, and no
nearer than :data:`MIN_REACH_M` to it horizontally (where the arm stands), count.

Candidate poses look at candidate cells from the first view's direction and from along the
plane's normal, at the first view's distance and nearer; each is scored by the candidate
area it would see (cells in its frustum facing it within 70 deg). The greedy set cover takes
the best-scoring pose whose arm configuration solves (IK, collision-free against the world
given) and repeats with the cells it sees marked seen, until ``max_views`` or the best gain
is under ``min_gain_m2``. Pure computation: numpy, the arm model and its collision world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from planning.collision import CollisionWorld
from planning.robot import ArmModel
from uvd.errors import PlanningError
from uvd.frame import CameraIntrinsics
from uvd.geometry import look_at

#: the share of the image each side left out of a frustum (the masks are least sure there)
FRUSTUM_MARGIN = 0.05
#: cells seen at more than this from the optical ray (deg) do not count
MAX_INCIDENCE_DEG = 70.0
#: depth range a cell counts as seen in (m)
DEPTH_RANGE_M = (0.2, 1.6)
#: a cell with fewer target points than this is not observed (stray pixels)
MIN_POINTS_PER_CELL = 3
#: no surface is assumed nearer the arm's base than this, horizontally (m): the arm stands
#: there (the paper's targets are 40 to 70 cm away)
MIN_REACH_M = 0.4
#: IK tries per greedy step (the best-scoring poses first; a pose's four rolls count apart)
IK_TRIES = 16
#: of the solved poses that gain at least this share of the best one's, the nearest move
#: (joint space, :data:`JOINT_WEIGHTS`) is taken: a roll of 90 deg that sees a little more
#: is not worth the base turning to the arm's other side (the plan starts from the last view)
NEAR_GAIN_SHARE = 0.8
#: poses solved at most per greedy step to choose among
NEAR_SOLVED = 4
#: joint weights of a move's cost (the wrist's moves weigh least), as the capture's
JOINT_WEIGHTS = np.array([3.0, 3.0, 2.0, 1.0, 1.0, 1.0])
#: the rolls about the optical axis each candidate pose is scored at (rad)
ROLLS_RAD = tuple(np.radians([0.0, 90.0, 180.0, 270.0]))
#: a candidate framed like a view that gave nothing (axis and image rows within this, deg)
#: is not taken: the same frame elsewhere along the target fails alike (a rail the detector
#: does not find when it runs along the image's width); the other roll is still a candidate
AVOID_DEG = 15.0
#: a plane whose normal is within this of the base's z is also looked at along its normal
MAX_NORMAL_TILT_DEG = 45.0


@dataclass(frozen=True)
class View:
    """A view taken: T_base_camera (4, 4) and its intrinsics."""

    T_base_camera: NDArray[np.float64]
    intrinsics: CameraIntrinsics


@dataclass(frozen=True)
class SurfaceCells:
    """The target's plane on a grid. centers (M, 3) base frame, m; normal (3,) unit, toward
    the first view's camera;
    cell_m the cells' side; observed (M,) target points fell in it; candidate (M,) unknown,
    assumed target, in reach; seen (M,) inside a view's frustum."""

    centers: NDArray[np.float64]
    normal: NDArray[np.float64]
    cell_m: float
    observed: NDArray[np.bool_]
    candidate: NDArray[np.bool_]
    seen: NDArray[np.bool_]

    @property
    def cell_area_m2(self) -> float:
        return self.cell_m**2

    @property
    def unseen_m2(self) -> float:
        """The estimated reachable target area no view has seen (m^2)."""
        return float(np.count_nonzero(self.candidate & ~self.seen)) * self.cell_area_m2

    @property
    def observed_m2(self) -> float:
        return float(np.count_nonzero(self.observed)) * self.cell_area_m2


@dataclass(frozen=True)
class Viewpoint:
    """A chosen view: the camera at ``eye`` looking at ``target`` (base frame, m), the arm's
    configuration ``q`` (6,) rad, the camera pose it gives, and the candidate area it was
    expected to see (m^2)."""

    eye: NDArray[np.float64]
    target: NDArray[np.float64]
    q: NDArray[np.float64]
    T_base_camera: NDArray[np.float64]
    gain_m2: float


@dataclass(frozen=True)
class ViewPlan:
    """The next views (best first), the cells after them, and why poses were turned down."""

    views: tuple[Viewpoint, ...]
    cells: SurfaceCells
    unseen_after_m2: float
    rejected: tuple[str, ...] = field(default_factory=tuple)


def in_frustum(
    points: NDArray[np.float64],
    view: View,
    normals: NDArray[np.float64] | None = None,
    margin: float = FRUSTUM_MARGIN,
) -> NDArray[np.bool_]:
    """Which ``points`` (N, 3) the view's camera images inside its frame less ``margin`` of
    each side, at a depth in :data:`DEPTH_RANGE_M`, facing it within
    :data:`MAX_INCIDENCE_DEG` when ``normals`` (N, 3) are given. Occlusion is not modelled."""
    T = np.asarray(view.T_base_camera, np.float64)
    k = view.intrinsics
    p = (np.asarray(points, np.float64) - T[:3, 3]) @ T[:3, :3]
    z = p[:, 2]
    ok = (z > DEPTH_RANGE_M[0]) & (z < DEPTH_RANGE_M[1])
    zs = np.where(ok, z, 1.0)
    u = k.fx * p[:, 0] / zs + k.cx
    v = k.fy * p[:, 1] / zs + k.cy
    mu, mv = margin * k.width, margin * k.height
    ok &= (u >= mu) & (u <= k.width - 1 - mu) & (v >= mv) & (v <= k.height - 1 - mv)
    if normals is not None:
        ray = np.asarray(points, np.float64) - T[:3, 3]
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
        cos = -(ray * np.asarray(normals, np.float64)).sum(axis=1)
        ok &= cos >= np.cos(np.radians(MAX_INCIDENCE_DEG))
    return ok


def _plane(
    points: NDArray[np.float64], toward: NDArray[np.float64] | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(centroid, unit normal) of the least-squares plane, the normal turned toward
    ``toward`` (the side the views look from; None: up, +z)."""
    sub = points[:: max(1, len(points) // 20000)]
    c = sub.mean(axis=0)
    _, _, vt = np.linalg.svd(sub - c, full_matrices=False)
    n = vt[2]
    side = np.array([0.0, 0.0, 1.0]) if toward is None else np.asarray(toward) - c
    if n @ side < 0:
        n = -n
    return c, n / np.linalg.norm(n)


def _basis(n: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    e1 = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def surface_cells(
    target_points: NDArray[np.float64],
    open_edge: NDArray[np.bool_],
    views: list[View],
    reach_origin: NDArray[np.float64],
    max_reach_m: float,
    cell_m: float = 0.05,
    extend_m: float = 0.6,
    min_reach_m: float = MIN_REACH_M,
) -> SurfaceCells:
    """The target's cells (see the module docstring). ``target_points`` (N, 3): every view's
    target points so far, base frame; ``open_edge`` (N,): the points on their own frame's
    border that no other view saw inside its frame; ``views``: the views taken."""
    p = np.asarray(target_points, np.float64)
    ok = np.isfinite(p).all(axis=1)
    origin = np.asarray(reach_origin, np.float64)
    ok &= np.linalg.norm(p - origin, axis=1) <= max_reach_m
    edge = np.asarray(open_edge, bool)[ok]
    p = p[ok]
    if len(p) < 3:
        z3 = np.zeros((0, 3))
        zb = np.zeros(0, bool)
        return SurfaceCells(z3, np.array([0.0, 0.0, 1.0]), cell_m, zb, zb.copy(), zb.copy())
    c, n = _plane(p, views[0].T_base_camera[:3, 3] if views else None)
    e1, e2 = _basis(n)
    uv = np.stack([(p - c) @ e1, (p - c) @ e2], axis=1)
    pad = extend_m + cell_m
    lo = uv.min(axis=0) - pad
    hi = uv.max(axis=0) + pad
    shape = np.ceil((hi - lo) / cell_m).astype(np.int64) + 1
    ij = np.floor((uv - lo) / cell_m).astype(np.int64)
    counts = np.zeros(tuple(shape), np.int64)
    np.add.at(counts, (ij[:, 0], ij[:, 1]), 1)
    observed_grid = counts >= MIN_POINTS_PER_CELL
    gi, gj = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    guv = np.stack([gi.ravel(), gj.ravel()], axis=1) * cell_m + lo + cell_m / 2
    centers = c + guv[:, :1] * e1 + guv[:, 1:] * e2
    observed = observed_grid.ravel()
    normals = np.tile(n, (len(centers), 1))
    seen = np.zeros(len(centers), bool)
    for v in views:
        seen |= in_frustum(centers, v, normals, margin=0.0)
    in_reach = (np.linalg.norm(centers - origin, axis=1) <= max_reach_m) & (
        np.linalg.norm((centers - origin)[:, :2], axis=1) >= min_reach_m
    )
    candidate = np.zeros(len(centers), bool)
    if edge.any():
        from scipy.spatial import cKDTree

        e_uv = uv[edge]
        d, j = cKDTree(e_uv).query(guv, distance_upper_bound=extend_m)
        near = np.isfinite(d) & ~seen & ~observed & in_reach
        # the mirror of the cell through its nearest open-edge point: observed?
        m = 2 * e_uv[j[near]] - guv[near]
        mij = np.floor((m - lo) / cell_m).astype(np.int64)
        inside = (mij >= 0).all(axis=1) & (mij < shape).all(axis=1)
        hit = np.zeros(len(m), bool)
        hit[inside] = observed_grid[mij[inside, 0], mij[inside, 1]]
        idx = np.flatnonzero(near)
        candidate[idx[hit]] = True
    keep = observed | candidate
    return SurfaceCells(
        centers[keep],
        n,
        cell_m,
        observed[keep],
        candidate[keep],
        seen[keep],
    )


def candidate_poses(
    cells: SurfaceCells, first: View, max_candidates: int = 60
) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """(eye, target) pairs: looking at candidate cells (thinned to ``max_candidates``) along
    the first view's direction and, for a plane within :data:`MAX_NORMAL_TILT_DEG` of
    horizontal, along its normal, at the first view's distance to the plane and at 0.8 of
    it. A steep plane (a rail's bars, seen as one plane) is looked at along the first view's
    direction only: along its normal the camera would look level, from the arm's base
    height, through the target at what lies behind it (a rail's mattress, whose colour the
    detector then takes for objects on the bars)."""
    todo = cells.centers[cells.candidate & ~cells.seen]
    if not len(todo):
        return []
    T = np.asarray(first.T_base_camera, np.float64)
    axis = T[:3, 2]
    n = cells.normal
    denom = float(axis @ -n)
    dist = float((T[:3, 3] - cells.centers.mean(axis=0)) @ n) / max(denom, 0.2)
    dist = float(np.clip(dist, 0.45, 1.2))
    looks = todo[:: max(1, int(np.ceil(len(todo) / max_candidates)))]
    backs = [-axis]
    if abs(float(n[2])) >= np.cos(np.radians(MAX_NORMAL_TILT_DEG)):
        backs.append(n)
    out = []
    for a in looks:
        for back in backs:
            for s in (1.0, 0.8):
                out.append((a + s * dist * back, a.copy()))
    return out


def _framed_alike(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Whether two camera poses (4, 4) frame the scene alike: optical axes and image rows
    within :data:`AVOID_DEG` (a roll of 180 deg is the same frame upside down), wherever the
    eyes are."""
    c = np.cos(np.radians(AVOID_DEG))
    return bool(a[:3, 2] @ b[:3, 2] >= c and abs(float(a[:3, 0] @ b[:3, 0])) >= c)


def view_configuration(
    arm: ArmModel,
    world: CollisionWorld,
    T_base_camera: NDArray[np.float64],
    q_prev: NDArray[np.float64],
) -> NDArray[np.float64]:
    """A collision-free configuration that puts the camera at ``T_base_camera`` exactly
    (roll included: the pose was scored with it), nearest ``q_prev`` in joint space (wrist
    moves weigh least); PlanningError when none solves."""
    from planning.ik import canonical_seeds, solve_flange_pose

    T_flange = np.asarray(T_base_camera, np.float64) @ np.linalg.inv(arm.T_flange_camera)
    weights = JOINT_WEIGHTS
    best, best_cost = None, np.inf
    for s in [np.asarray(q_prev, np.float64), *canonical_seeds(T_base_camera[:3, 3])]:
        r = solve_flange_pose(arm, T_flange, s)
        if not r.ok or world.in_collision(r.q):
            continue
        cost = float((weights * np.abs(r.q - q_prev)).sum())
        if cost < best_cost:
            best, best_cost = r.q, cost
    if best is None:
        raise PlanningError("viewpoint: no collision-free IK")
    return best


def plan_views(
    cells: SurfaceCells,
    first: View,
    taken: int,
    max_views: int,
    min_gain_m2: float,
    arm: ArmModel,
    world: CollisionWorld,
    q_start: NDArray[np.float64],
    max_new: int | None = None,
    avoid: tuple[NDArray[np.float64], ...] = (),
) -> ViewPlan:
    """The greedy set cover: up to ``max_views - taken`` further views (``max_new`` at most),
    each the best-gaining candidate pose that the arm reaches collision-free (IK seeded from
    the previous view's configuration), until the best gain is under ``min_gain_m2``.
    ``avoid``: camera poses (4, 4) already tried that gave nothing (a view left out): a
    candidate framed alike (:data:`AVOID_DEG`, wherever its eye) is not taken."""
    seen = cells.seen.copy()
    todo = cells.candidate.copy()
    area = cells.cell_area_m2
    normals = np.tile(cells.normal, (len(cells.centers), 1))
    # every candidate at each roll about its optical axis: the frame is 4:3, so a roll of 90
    # deg sees another footprint; the pose is solved with the roll it was scored at
    poses = [(e, t, look_at(e, t, r)) for e, t in candidate_poses(cells, first) for r in ROLLS_RAD]
    covers = [in_frustum(cells.centers, View(T, first.intrinsics), normals) for _, _, T in poses]
    chosen: list[Viewpoint] = []
    rejected: list[str] = []
    dead = {k for k, (_, _, T) in enumerate(poses) if any(_framed_alike(T, A) for A in avoid)}
    q_prev = np.asarray(q_start, np.float64)
    left = max_views - taken if max_new is None else min(max_new, max_views - taken)
    while left > 0 and poses:
        gains = np.array(
            [float(np.count_nonzero(cv & todo & ~seen)) * area for cv in covers], np.float64
        )
        gains[list(dead)] = -1.0
        order = np.argsort(-gains, kind="stable")
        if gains[order[0]] < max(min_gain_m2, area * 0.5):
            break
        picked = None
        solved: list[tuple[float, int, NDArray[np.float64]]] = []
        for k in order[:IK_TRIES]:
            if gains[k] < max(min_gain_m2, area * 0.5):
                break
            if solved and (
                gains[k] < NEAR_GAIN_SHARE * gains[solved[0][1]] or len(solved) >= NEAR_SOLVED
            ):
                break
            eye, tgt, T = poses[k]
            try:
                q = view_configuration(arm, world, T, q_prev)
            except PlanningError:
                dead.add(int(k))
                rejected.append(
                    f"eye {np.round(eye, 3).tolist()} -> {np.round(tgt, 3).tolist()}: "
                    "no collision-free IK"
                )
                continue
            solved.append((float((JOINT_WEIGHTS * np.abs(q - q_prev)).sum()), int(k), q))
        if solved:  # of the poses that see nearly as much as the best, the nearest move
            _, k, q = min(solved, key=lambda c: c[0])
            picked = (k, q)
        if picked is None:
            break
        k, q = picked
        eye, tgt, _ = poses[k]
        chosen.append(Viewpoint(eye, tgt, q, arm.pose(q, "camera"), float(gains[k])))
        seen |= covers[k]
        dead.add(k)
        q_prev = q
        left -= 1
    unseen = float(np.count_nonzero(todo & ~seen)) * area
    return ViewPlan(tuple(chosen), cells, unseen, tuple(rejected))
