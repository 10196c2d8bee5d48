"""The run's views (issue 21): which further wrist-camera views to take, what each gave, and
the fused perception that selection then runs on as on one frame.

The machine (:mod:`app.machine`) drives it: after each view's perception, :meth:`Views.add`
(the view's clouds into the voxel map, or the view left out with its reason) and
:meth:`Views.plan_next` (the next best view over what is still unseen, or None); the moves
between views are planned by :func:`planning.planner.plan_transfer` and streamed like the
move to the capture pose. With the last view, :meth:`Views.fused_result` gives selection
its input.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig
from app.perceive import PerceptionResult, ScoutClouds
from perception.clouds import Cloud
from perception.fusion import NONTARGET, Fused, Observation, VirtualView, VoxelMap, virtual_view
from planning.planner import build_world
from planning.robot import ArmModel
from planning.viewpoints import View, Viewpoint, in_frustum, plan_views, surface_cells
from uvd.errors import UvdError
from uvd.frame import RgbdFrame

#: the fusion's voxel (m): finer than the cleaning points' spacing (50 to 70 mm) and the
#: dose samples' (10 mm), coarse enough that four views' points stay a fast sort
VOXEL_M = 0.004
#: target pixels this close to the frame's border are where the target may run on (px),
#: beyond the mask algebra's erosion of the target (perception.masks.target_erode_px)
EDGE_PX = 3
#: the collision scene of the moves between views: the first view's points thinned to this
SCENE_VOXEL_M = 0.02
#: an object-mask pixel this much farther than every target pixel near it (m), within this
#: window (px; about half the gap between a rail's bars at 0.7 m), lies behind the target:
#: no object vote (a rail's bars are 30 mm deep; what lies on a bar is nearer than it)
BEHIND_M = 0.025
BEHIND_WINDOW_PX = 61


@dataclass
class ViewRecord:
    """One view: index (1-based), the camera pose, what it gave, where its time went."""

    index: int
    T_base_camera: NDArray[np.float64] | None
    planned_gain_m2: float | None = None
    used: bool = False
    reason: str = ""
    target_points: int = 0
    nontarget_points: int = 0
    capture_ms: float = 0.0
    perceive_ms: float = 0.0
    fuse_ms: float = 0.0
    plan_next_ms: float = 0.0
    scout_ms: float | None = None  # pipelined: the depth-only scout the next view came from
    capture_wait_ms: float = 0.0  # of capture_ms, waiting behind the perception process
    exposed_ms: float = 0.0  # the machine in PERCEIVE for this view (not moving, capturing)
    told: bool = False  # the run's log has named it left out

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "used": self.used,
            "reason": self.reason,
            "T_base_camera": None
            if self.T_base_camera is None
            else np.round(self.T_base_camera, 6).tolist(),
            "planned_gain_m2": None
            if self.planned_gain_m2 is None
            else round(self.planned_gain_m2, 4),
            "target_points": self.target_points,
            "nontarget_points": self.nontarget_points,
            "capture_ms": round(self.capture_ms, 1),
            "perceive_ms": round(self.perceive_ms, 1),
            "fuse_ms": round(self.fuse_ms, 1),
            "plan_next_ms": round(self.plan_next_ms, 1),
            "scout_ms": None if self.scout_ms is None else round(self.scout_ms, 1),
            "capture_wait_ms": round(self.capture_wait_ms, 1),
            "exposed_ms": round(self.exposed_ms, 1),
        }


def observation(res: PerceptionResult, object_flags: NDArray[np.bool_]) -> Observation:
    """A view's perception as the voxel map takes it (base frame)."""
    f = res.frame
    if f.T_base_camera is None:
        raise ValueError("multi-view needs each frame's camera pose")
    rgb = f.color.reshape(-1, 3)
    tc, nc = res.target_cloud, res.nontarget_cloud
    return Observation(
        tc.points,
        rgb[tc.pixel_index],
        nc.points,
        rgb[nc.pixel_index],
        np.asarray(object_flags, bool),
        f.depth_m,
        np.asarray(f.T_base_camera, np.float64),
        f.intrinsics,
    )


@dataclass
class Views:
    """The views of one capture, at most ``cfg.run.capture.max_views``."""

    cfg: UvdConfig
    arm: ArmModel
    records: list[ViewRecord] = field(default_factory=list)
    goal: Viewpoint | None = None  # the next view to move to
    arrived: bool = False
    unseen_m2: float | None = None  # the estimate after the views planned so far
    observed_m2: float | None = None
    fused: Fused | None = None
    virtual: VirtualView | None = None
    rejected: list[str] = field(default_factory=list)
    #: further views scouted and perceived during the moves (the run's hooks say)
    pipelined: bool = False

    def __post_init__(self) -> None:
        self.map = VoxelMap(VOXEL_M)
        self._first: View | None = None
        self._pts: list[NDArray[np.float64]] = []
        self._edge: list[NDArray[np.bool_]] = []
        self._owner: list[int] = []
        self._views: list[View] = []
        self._scene: NDArray[np.float64] | None = None
        self._rims: list[NDArray[np.float64]] = []  # each used view's rim (the dose's surface)
        #: pipelined views whose full perception runs in the perception process meanwhile
        self._pending: list[tuple[ViewRecord, Callable[[], PerceptionResult]]] = []

    @property
    def max_views(self) -> int:
        return self.cfg.run.capture.max_views

    @property
    def planned(self) -> bool:
        """A view's target has been seen (in full or by a scout): further views can be
        chosen; False for the first view of a capture."""
        return self._first is not None

    @property
    def used(self) -> list[ViewRecord]:
        return [r for r in self.records if r.used]

    @property
    def scene_cloud(self) -> NDArray[np.float64] | None:
        """The first view's points, thinned: the collision scene of the moves between views."""
        return self._scene

    def start(self, T_base_camera: NDArray[np.float64] | None) -> ViewRecord:
        """A view is being captured from ``T_base_camera``."""
        r = ViewRecord(
            len(self.records) + 1,
            None if T_base_camera is None else np.asarray(T_base_camera, np.float64),
            None if self.goal is None else self.goal.gain_m2,
        )
        self.records.append(r)
        return r

    def leave_out(self, reason: str, record: ViewRecord | None = None) -> None:
        r = self.records[-1] if record is None else record
        r.used, r.reason = False, reason

    def add(
        self,
        res: PerceptionResult,
        perceive_ms: float,
        record: ViewRecord | None = None,
        plan: bool = True,
    ) -> bool:
        """A view's perception (the current view's unless ``record``) into the map, and with
        ``plan`` into what :meth:`plan_next` covers; False (and left out, with the reason)
        when it shows no target."""
        r = self.records[-1] if record is None else record
        r.perceive_ms = perceive_ms
        r.target_points, r.nontarget_points = len(res.target_cloud), len(res.nontarget_cloud)
        if not len(res.target_cloud):
            self.leave_out(f"no target found for '{self.cfg.run.prompt}'", r)
            return False
        t0 = time.perf_counter()
        self.map.add(observation(res, self._object_flags(res)))
        if plan:
            self._plan_from(res.frame, res.target_cloud, res.nontarget_cloud)
        if res.rim_points is not None and len(res.rim_points):
            self._rims.append(np.asarray(res.rim_points, np.float64))
        r.used = True
        r.fuse_ms = (time.perf_counter() - t0) * 1e3
        return True

    def scouted(
        self,
        scout: ScoutClouds,
        frame: RgbdFrame,
        later: Callable[[], PerceptionResult] | None,
    ) -> bool:
        """Pipelined: the current view's depth-only scout into what :meth:`plan_next`
        covers, and ``later`` (its full perception, started only when the scout saw the
        target) kept until :meth:`collect`; False (and left out) when the scout shows no
        target: the full perception, with the same detector, would find none either."""
        r = self.records[-1]
        r.scout_ms = scout.ms
        if not len(scout.target_cloud):
            self.leave_out(f"no target found for '{self.cfg.run.prompt}'")
            return False
        if later is None:
            raise ValueError("a scout that saw the target needs its perception started")
        self._plan_from(frame, scout.target_cloud, scout.nontarget_cloud)
        self._pending.append((r, later))
        return True

    def collect(self) -> None:
        """Wait for the pipelined views' perceptions and add them to the map (not to the
        views' plan: their scouts are in it); a view whose perception fails or shows no
        target is left out, named."""
        pending, self._pending = self._pending, []
        for r, wait in pending:
            try:
                res = wait()
            except UvdError as e:
                self.leave_out(f"perception failed: {e}", r)
                continue
            self.add(res, res.total_ms, r, plan=False)

    def _plan_from(self, f: RgbdFrame, target: Cloud, rest: Cloud) -> None:
        """A view's target points, their open edges and its frustum into what plan_next
        covers; the first view's points also make the moves' collision scene."""
        view = View(np.asarray(f.T_base_camera, np.float64), f.intrinsics)
        if self._first is None:
            self._first = view
            from selection.voxels import voxel_nearest_to_centroid

            sc = np.vstack([target.points, rest.points])
            sc = sc[np.isfinite(sc).all(axis=1)]
            self._scene = sc[voxel_nearest_to_centroid(sc, SCENE_VOXEL_M)] if len(sc) else None
        pix = target.pixel_index
        v, u = np.divmod(pix, f.width)
        b = EDGE_PX + self.cfg.perception.masks.target_erode_px
        edge = (u < b) | (v < b) | (u >= f.width - b) | (v >= f.height - b)
        step = max(1, len(pix) // 40000)  # the cells need a thinned cloud only
        self._pts.append(np.asarray(target.points)[::step])
        self._edge.append(edge[::step])
        self._owner.append(len(self._views))
        self._views.append(view)

    def _object_flags(self, res: PerceptionResult) -> NDArray[np.bool_]:
        """The view's non-target points its detections (the object mask) hold, less those
        the view saw *through* the target: farther than every target pixel within
        :data:`BEHIND_WINDOW_PX` by more than :data:`BEHIND_M` (the mattress between a rail's
        bars, the floor past a table's edge: behind the target, not on or over it; an object
        on the target is nearer than the target around it). Selection's other object rule,
        height over the target's plane, is applied once to the fused clouds (one plane for
        all views: a view's own plane fit, a rail seen from low down, would flag the
        mattress behind it)."""
        import cv2

        f, nc = res.frame, res.nontarget_cloud
        flags = np.asarray(res.masks.object_mask, bool).reshape(-1)[nc.pixel_index]
        tpix = res.target_cloud.pixel_index
        if not flags.any() or not len(tpix):
            return flags
        depth = np.nan_to_num(np.asarray(f.depth_m, np.float32), nan=0.0).reshape(-1)
        tdepth = np.zeros(f.height * f.width, np.float32)
        tdepth[tpix] = depth[tpix]
        k = np.ones((BEHIND_WINDOW_PX, BEHIND_WINDOW_PX), np.uint8)
        far = cv2.dilate(tdepth.reshape(f.height, f.width), k).reshape(-1)  # 0: no target near
        i = np.flatnonzero(flags)
        fp = far[nc.pixel_index[i]]
        behind = (fp > 0) & (depth[nc.pixel_index[i]] > fp + BEHIND_M)
        flags[i[behind]] = False
        return flags

    def plan_next(self, q_now: NDArray[np.float64]) -> Viewpoint | None:
        """The next view (the greedy set cover's best, re-planned over every view so far), or
        None: enough views, too little left unseen, or no reachable pose sees more."""
        t0 = time.perf_counter()
        self.goal, self.arrived = None, False
        if self._first is None or len(self.records) >= self.max_views:
            self._plan_ms(t0)
            return None
        pts = np.vstack(self._pts)
        edge = np.concatenate(self._edge)
        # a border point another view saw inside its frame is not an open edge
        owner = np.concatenate([np.full(len(p), i) for i, p in zip(self._owner, self._pts)])
        for i, v in enumerate(self._views):
            if edge.any():
                inside = in_frustum(pts[edge], v)
                e = np.flatnonzero(edge)
                edge[e[inside & (owner[e] != i)]] = False
        sc = self.cfg.selection
        cells = surface_cells(pts, edge, self._views, np.asarray(sc.reach_origin_m), sc.max_reach_m)
        world = build_world(self.arm, self.cfg.planning, self._scene)
        vp = plan_views(
            cells,
            self._first,
            len(self.records),
            self.max_views,
            self.cfg.run.capture.min_gain_m2,
            self.arm,
            world,
            np.asarray(q_now, np.float64),
            max_new=1,
            avoid=tuple(  # views left out, not those whose perception still runs
                r.T_base_camera
                for r in self.records
                if not r.used and r.reason and r.T_base_camera is not None
            ),
        )
        self.rejected += vp.rejected
        self.unseen_m2 = cells.unseen_m2 if not vp.views else vp.unseen_after_m2
        self.observed_m2 = cells.observed_m2
        self.goal = vp.views[0] if vp.views else None
        self._plan_ms(t0)
        return self.goal

    def _plan_ms(self, t0: float) -> None:
        if self.records:
            self.records[-1].plan_next_ms = (time.perf_counter() - t0) * 1e3

    def fused_result(self, prompt: str) -> PerceptionResult:
        """Every used view fused: a perception result over the virtual view's frame."""
        t0 = time.perf_counter()
        self.fused = self.map.fuse()
        if self._first is None:
            raise ValueError("no view was used")
        self.virtual = vv = virtual_view(self.fused, self._first.T_base_camera)
        ms = (time.perf_counter() - t0) * 1e3
        if self.records:
            self.records[-1].fuse_ms += ms  # the last view's time holds the fusion's
        return PerceptionResult(
            frame=vv.frame,
            prompt=prompt,
            target_detections=(),
            fine_detections=(),
            nontarget_detections=(),
            masks=vv.masks,
            target_cloud=vv.target_cloud,
            nontarget_cloud=vv.nontarget_cloud,
            stages_ms={"fuse": ms},
            rim_points=self._fused_rim(),
        )

    def _fused_rim(self) -> NDArray[np.float64] | None:
        """The views' rims (what each view's target erosion cut off), less what lies within
        a voxel of a point any view saw as an object (it stays non-target, as in the fusion),
        thinned to the map's voxels."""
        if not self._rims or self.fused is None:
            return None
        from scipy.spatial import cKDTree

        from selection.voxels import voxel_nearest_to_centroid

        rim = np.vstack(self._rims)
        rim = rim[np.isfinite(rim).all(axis=1)]
        f = self.fused
        obj = f.points[f.object & (f.label == NONTARGET)]
        if len(obj) and len(rim):
            d = cKDTree(obj).query(rim, distance_upper_bound=2 * f.voxel_m)[0]
            rim = rim[~np.isfinite(d)]
        return rim[voxel_nearest_to_centroid(rim, f.voxel_m)] if len(rim) else None

    def summary(self) -> dict[str, Any]:
        """views.json: each view, the fusion's counts, the unseen estimate."""
        return {
            "max_views": self.max_views,
            "views": [r.as_dict() for r in self.records],
            "used": len(self.used),
            "left_out": [  # not a pipelined view whose perception still runs
                {"index": r.index, "reason": r.reason}
                for r in self.records
                if not r.used and r.reason
            ],
            "voxel_m": VOXEL_M,
            "fusion": None if self.fused is None else self.fused.counts(),
            "hidden_in_virtual_view": None if self.virtual is None else self.virtual.hidden,
            "observed_m2": None if self.observed_m2 is None else round(self.observed_m2, 4),
            "unseen_estimate_m2": None if self.unseen_m2 is None else round(self.unseen_m2, 4),
            "rejected_poses": self.rejected[:20],
            "pipelined": self.pipelined or any(r.scout_ms is not None for r in self.records),
            "overhead_s_per_extra_view": self.overhead_s_per_extra_view(),
        }

    def overhead_s_per_extra_view(self) -> float | None:
        """What each view after the first added to the capture, on top of its capture and
        the move to it: the machine's time in PERCEIVE and the captures' waits behind the
        perception process, over every view, less one view's perception (a one-view run
        waits for that too: the median of the used views'), over the further views. None
        before the views were fused or with one view."""
        if self.fused is None or len(self.records) < 2:
            return None
        exposed = sum(r.exposed_ms + r.capture_wait_ms for r in self.records)
        own = [r.perceive_ms for r in self.used]
        one = float(np.median(own)) if own else 0.0
        return round(max(0.0, exposed - one) / 1e3 / (len(self.records) - 1), 3)
