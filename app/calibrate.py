"""``uvd calibrate hand-eye`` / ``uvd calibrate check``: the wrist camera's mount from a
ChArUco board, real or dry.

The arm visits an automatic set of viewpoints around the board (``calibration.*``): each
one solved by IK for the camera with the nominal mount, collision-checked, and reached by a
planned, checked, streamed motion (:func:`planning.planner.plan_transfer` and the driver's
stream checks, as every uvd motion), lamp off throughout. At each the arm is let settle,
the camera captures, and the joints are read again: the flange pose is uvd's FK of the
measured joints. Detection (:mod:`perception.charuco`) and the solvers
(:mod:`planning.handeye`) are pure; this module drives, collects and writes.

A dry run starts the controller simulator as ``uvd run --dry-run`` does and renders the
simulated scene (the table and a ChArUco board at ``calibration.board_center_m`` moved by
``sim.board_offset_m``) from the camera's TRUE pose: FK of the simulator's joints and
``sim.T_flange_camera_true``, so that a dry calibration can find a mount uvd's model does
not have.

Exit codes: 0 calibrated / check within ``calibration.check_max_mm``; 2 bad input (too few
usable views, too little rotation spread, a board that does not match); 3 the check's
spread is over the limit.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import html
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from app.config import DEFAULT_CONFIG, UvdConfig, load_config
from perception.charuco import BoardSpec, Detection, detect, draw_detection, guess_dictionary
from planning.handeye import (
    HandEyeResult,
    Viewpoint,
    board_points_base,
    mount_error,
    point_spread_mm,
    rotation_spread_deg,
    solve_hand_eye,
    viewpoint_candidates,
    viewpoint_configurations,
)
from uvd.errors import ConfigError, DriverError, PlanningError

if TYPE_CHECKING:
    from drivers.arm import UrRtdeArm
    from drivers.ursim.launch import SimulatorProcess
    from planning.robot import ArmModel
    from uvd.frame import RgbdFrame

Say = Callable[[str], None]


def board_spec(cfg: UvdConfig) -> BoardSpec:
    b = cfg.calibration.board
    return BoardSpec(
        b.squares_x, b.squares_y, b.square_m, b.marker_m, b.dictionary, b.legacy_pattern
    )


def true_mount(cfg: UvdConfig) -> NDArray[np.float64]:
    """The simulated camera's mount: ``sim.T_flange_camera_true``, else planning's."""
    m = cfg.sim.T_flange_camera_true
    return np.asarray(m if m is not None else cfg.planning.T_flange_camera, np.float64)


def fixed_truth(cfg: UvdConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A dry fixed camera's truth: (``T_flange_board``, ``T_base_camera``), the ``sim``
    values, else the configured ones."""
    fb = cfg.sim.T_flange_board_true or cfg.calibration.T_flange_board
    bc = cfg.sim.T_base_camera_true or cfg.camera.T_base_camera
    if bc is None:
        raise ConfigError("camera.T_base_camera: a fixed camera needs its rough pose (4x4)")
    return np.asarray(fb, np.float64), np.asarray(bc, np.float64)


def calibration_scene(cfg: UvdConfig) -> list[Any]:
    """The dry run's scene: the table (its objects cleared, as a user clears it to
    calibrate) and the board where it really lies."""
    from drivers.meshes import charuco_board
    from drivers.sim_camera import hospital_table_scene

    sc, c, b = cfg.sim.scene, cfg.calibration, cfg.calibration.board
    center = np.asarray(c.board_center_m) + np.asarray(cfg.sim.board_offset_m)
    board = charuco_board(
        (b.squares_x, b.squares_y),
        b.square_m,
        b.marker_m,
        cfg.sim.board_dictionary or b.dictionary,
        b.legacy_pattern,
        (float(center[0]), float(center[1]), float(center[2])),
        float(np.radians(cfg.sim.board_yaw_deg)),
    )
    return [
        *hospital_table_scene(sc.table_center_m, sc.table_top_z_m, sc.table_size_m, False),
        board,
    ]


@dataclass
class View:
    """One captured view: where it was meant to be, where the arm measured it was, what the
    camera saw."""

    name: str
    viewpoint: Viewpoint
    q: NDArray[np.float64]  # measured at the capture, rad
    T_base_flange: NDArray[np.float64]
    frame: RgbdFrame | None  # None: not reached (no collision-free path there)
    detection: Detection
    still_rad: float  # the largest joint change across the capture, rad


@dataclass
class Session:
    """The arm (and in a dry run the simulator) and the camera, for the calibration moves.
    ``arm_model``: the run's model of the arm (``app.preflight.arm_model``: planning's DH
    with ``robot.kinematics``), whose FK of the measured joints is the flange pose."""

    cfg: UvdConfig
    dry: bool
    log_dir: Path
    arm_model: ArmModel
    sim: SimulatorProcess | None = None
    arm: UrRtdeArm | None = None
    camera: Any = None
    moves: list[dict[str, float]] = field(default_factory=list)

    def q(self) -> NDArray[np.float64]:
        if self.arm is None:
            raise DriverError("not connected")
        return np.asarray(self.arm.state().q, np.float64)

    def move_to(self, q: NDArray[np.float64], what: str) -> None:
        """A planned, collision-checked move (lamp off) streamed with the run's checks."""
        from app.preflight import stream_checks
        from planning.planner import plan_transfer

        if self.arm is None:
            raise DriverError("not connected")
        q_now = self.q()
        t0 = time.monotonic()
        pc = self.cfg.planning
        slow = pc.model_copy(
            update={"velocity_scale": pc.velocity_scale * self.cfg.calibration.velocity_scale}
        )
        traj = plan_transfer(q_now, q, slow, None, self.arm_model)
        if traj.lamp.any():
            raise DriverError(f"{what}: a calibration move with the lamp on (refused)")
        t1 = time.monotonic()
        self.arm.execute(traj.t, traj.q, traj.lamp, checks=stream_checks(self.cfg, self.dry, None))
        self.moves.append(
            {"plan_s": round(t1 - t0, 3), "motion_s": round(float(traj.t[-1] - traj.t[0]), 3)}
        )

    def settle(self, timeout_s: float = 5.0) -> NDArray[np.float64]:
        """Joints unchanged (within 20 urad) for ``calibration.settle_s``: the arm is still."""
        need = self.cfg.calibration.settle_s
        deadline = time.monotonic() + timeout_s
        q0, since = self.q(), time.monotonic()
        while True:
            time.sleep(0.02)
            q1 = self.q()
            if np.abs(q1 - q0).max() > 2e-5:
                q0, since = q1, time.monotonic()
            elif time.monotonic() - since >= need:
                return q1
            if time.monotonic() > deadline:
                raise DriverError(f"the arm did not come to rest within {timeout_s:g} s")

    def capture(self, q: NDArray[np.float64]) -> RgbdFrame:
        if self.dry and self.cfg.camera.mount == "fixed":
            return self._fixed_sim_capture(q)
        if self.dry:
            pose = self.arm_model.pose(q, "flange") @ true_mount(self.cfg)
            frame: RgbdFrame = self.camera.capture(pose)
            return frame
        out: RgbdFrame = self.camera.capture(None)
        return out

    def _fixed_sim_capture(self, q: NDArray[np.float64]) -> RgbdFrame:
        """A dry fixed camera: the board where the flange really holds it
        (``sim.T_flange_board_true``), rendered from the camera's true pose
        (``sim.T_base_camera_true``)."""
        import dataclasses

        from drivers.meshes import charuco_board
        from drivers.sim_camera import SimulatedCamera, d435_intrinsics, hospital_table_scene

        cfg, b = self.cfg, self.cfg.calibration.board
        T_fb, T_bc = fixed_truth(cfg)
        board = charuco_board(
            (b.squares_x, b.squares_y), b.square_m, b.marker_m,
            cfg.sim.board_dictionary or b.dictionary, b.legacy_pattern,
            (0.0, 0.0, 0.0),
        )  # fmt: skip
        if board.image_pose is None:
            raise DriverError("the simulated board has no image pose")
        M = self.arm_model.pose(q, "flange") @ T_fb @ np.linalg.inv(board.image_pose)
        board = dataclasses.replace(
            board,
            vertices=board.vertices @ M[:3, :3].T + M[:3, 3],
            image_pose=M @ board.image_pose,
        )
        sc = cfg.sim.scene
        table = hospital_table_scene(sc.table_center_m, sc.table_top_z_m, sc.table_size_m, False)
        cam = SimulatedCamera(
            scene=[*table, board],
            intrinsics=d435_intrinsics(cfg.camera.width, cfg.camera.height),
            noise=cfg.sim.camera_noise,
            seed=cfg.sim.seed + len(self.moves),
        )
        frame: RgbdFrame = cam.capture(T_bc)
        return frame


@contextlib.contextmanager
def session(cfg: UvdConfig, dry: bool, log_dir: Path, say: Say) -> Iterator[Session]:
    """Connected, preflighted, lamp off; on the way out (any way) the arm disconnected, the
    simulator stopped and the camera closed."""
    from app.lifecycle import PARENT_ENV
    from app.preflight import preflight_problems, stream_checks
    from drivers.arm import UrRtdeArm
    from app.preflight import arm_model

    s = Session(cfg, dry, log_dir, arm_model(cfg))
    try:
        if dry:
            from drivers.sim_camera import SimulatedCamera, d435_intrinsics
            from drivers.ursim.launch import start_on_free_host

            il = cfg.robot.interlock_input
            os.environ[PARENT_ENV] = str(os.getpid())  # the simulator dies with this process
            s.sim = start_on_free_host(
                cfg.sim.host,
                cfg.sim.fault_port,
                inputs_high=(() if il is None else (il,)) + tuple(cfg.robot.presence_inputs),
                speed_slider=cfg.sim.speed_slider,
                remote_control=cfg.sim.remote_control,
                kinematics=cfg.sim.kinematics.model_dump() if cfg.sim.kinematics else None,
                lamp_output=cfg.robot.lamp_output,
                log_path=log_dir / "simulator.log",
            )
            s.camera = SimulatedCamera(
                scene=calibration_scene(cfg),
                intrinsics=d435_intrinsics(cfg.camera.width, cfg.camera.height),
                noise=cfg.sim.camera_noise,
                seed=cfg.sim.seed,
            )
            host = s.sim.host
            stale, wd = cfg.sim.stale_state_s, cfg.sim.watchdog_hz
        else:
            from drivers.cameras import RealSenseSource

            s.camera = RealSenseSource(
                cfg.camera.width,
                cfg.camera.height,
                tuple(cfg.camera.realsense_filters),
                cfg.camera.realsense_serial,
            )
            host = cfg.robot.host
            stale, wd = cfg.robot.stale_state_s, cfg.robot.watchdog_hz
        s.arm = UrRtdeArm(
            host,
            cfg.robot.lamp_output,
            cfg.robot.interlock_input,
            cfg.robot.servo_lookahead_s,
            cfg.robot.servo_gain,
            stale,
            wd,
            presence_inputs=cfg.robot.presence_inputs,
        )
        s.arm.connect(cfg.robot.connect_timeout_s)
        pf = s.arm.preflight(stream_checks(cfg, dry, None))
        problems = preflight_problems(cfg, pf, s.sim.serial if s.sim else cfg.robot.serial)
        if problems:
            raise DriverError("preflight: " + "; ".join(problems))
        s.arm.lamp(False)
        say(f"connected to {'the simulator' if dry else host}; preflight passed, lamp off")
        yield s
    finally:
        if s.arm is not None:
            with contextlib.suppress(Exception):
                if s.arm.connected and not s.arm.streaming:
                    s.arm.lamp(False)
            with contextlib.suppress(Exception):
                s.arm.disconnect()
        if s.sim is not None:
            with contextlib.suppress(Exception):
                s.sim.stop()
            if s.sim.proc.poll() is None:
                s.sim.proc.kill()
                s.sim.proc.wait(5.0)
        if s.camera is not None and hasattr(s.camera, "close"):
            with contextlib.suppress(Exception):
                s.camera.close()


def plan_viewpoints(
    cfg: UvdConfig, arm: ArmModel, n: int, start_q: NDArray[np.float64], offset: int = 0
) -> list[tuple[Viewpoint, NDArray[np.float64]]]:
    """The first ``n`` reachable, collision-free viewpoints (of 4n candidates, starting at
    candidate ``offset``). ConfigError when fewer than ``calibration.min_views`` are."""
    from planning.planner import build_world

    c = cfg.calibration
    fixed = None
    dist = c.distance_m
    if cfg.camera.mount == "fixed":
        # relative poses: the camera around a board lying face up at the origin, then the
        # flange holds the board where that puts it in front of the fixed camera
        if cfg.camera.T_base_camera is None:
            raise ConfigError(
                "camera.T_base_camera: a fixed camera needs its rough pose (4x4) to aim the views"
            )
        w, h = c.board.squares_x * c.board.square_m, c.board.squares_y * c.board.square_m
        T_tb = np.diag([1.0, -1.0, -1.0, 1.0])
        T_tb[:3, 3] = (-w / 2, h / 2, 0.0)
        fixed = (
            np.asarray(cfg.camera.T_base_camera, np.float64),
            np.asarray(c.T_flange_board, np.float64),
            T_tb,
        )
        dist = (0.85 * c.fixed_distance_m, 1.15 * c.fixed_distance_m)
    center = (0.0, 0.0, 0.0) if fixed is not None else c.board_center_m
    cands = viewpoint_candidates(center, offset + 4 * n, dist, c.tilt_deg, c.roll_deg)[offset:]
    world = build_world(arm, cfg.planning, None)
    got = viewpoint_configurations(arm, world, cands, n, start_q, fixed)
    need = min(n, c.min_views)
    if len(got) < need and fixed is not None:
        raise ConfigError(
            f"camera.T_base_camera: only {len(got)} of {len(cands)} board poses "
            f"{c.fixed_distance_m} m in front of the fixed camera are reachable without "
            f"collision (need {need}); check calibration.T_flange_board and fixed_distance_m"
        )
    if len(got) < need:
        raise ConfigError(
            f"calibration.board_center_m: {list(c.board_center_m)}: only {len(got)} of "
            f"{len(cands)} viewpoints around the board are reachable without collision "
            f"(need {need}); move the board nearer the arm or widen calibration.distance_m"
        )
    return got


def collect_views(
    s: Session, plan: Sequence[tuple[Viewpoint, NDArray[np.float64]]], say: Say
) -> list[View]:
    """Visit each viewpoint, let the arm settle, capture, detect; then home."""
    spec, c = board_spec(s.cfg), s.cfg.calibration
    views = []
    for i, (vp, q) in enumerate(plan):
        name = f"view_{i + 1:02d}"
        try:
            s.move_to(q, name)
        except PlanningError as e:  # no path there: the view is left out, the arm stays put
            say(f"{name}: left out: not reached ({e})")
            why = f"not reached ({e})"
            nod = Detection(np.zeros(0, np.int32), np.zeros((0, 2)), 0, None, float("nan"), why)
            views.append(View(name, vp, s.q(), np.eye(4), None, nod, 0.0))
            continue
        q_before = s.settle()
        frame = s.capture(q_before)
        q_after = s.q()
        d = detect(frame.color, frame.intrinsics, spec, c.min_corners, c.max_reprojection_px)
        still = float(np.abs(q_after - q_before).max())
        if still > 1e-4:
            d = Detection(d.ids, d.image_points, d.markers, None, d.reprojection_px, "arm moved")
        views.append(
            View(name, vp, q_before, s.arm_model.pose(q_before, "flange"), frame, d, still)
        )
        say(
            f"{name}: "
            + (
                f"{len(d.ids)} corners, reprojection {d.reprojection_px:.3f} px"
                if d.ok
                else f"left out: {d.reason}"
            )
        )
    try:
        s.move_to(np.asarray(s.cfg.planning.home_q, np.float64), "home")
    except PlanningError as e:  # the views are taken: the arm stays where it is, said so
        say(f"warning: no path home ({e}); the arm stays at the last viewpoint")
    return views


@dataclass(frozen=True)
class Solution:
    result: HandEyeResult
    used: tuple[int, ...]  # indices into the views
    left_out: tuple[str, ...]  # 'view_03: no board seen'
    spread_deg: tuple[float, ...]
    per_view_mm: tuple[float, ...]  # RMS of each used view's corners from their mean
    corner_spread_mm: float  # max over corners


def _solver_inputs(
    cfg: UvdConfig, views: Sequence[View]
) -> tuple[list[int], list[str], list[Any], list[Any], Any]:
    """The usable views (and those left out), their flange and board poses and the rotation
    spread; ConfigError
    when their rotations span too little for the solvers."""
    used, left = usable(cfg, views)
    c = cfg.calibration
    F = [views[i].T_base_flange for i in used]
    C = [views[i].detection.T_camera_board for i in used]
    Cs = [x for x in C if x is not None]
    spread = rotation_spread_deg(F)
    if spread[1] < c.min_rotation_spread_deg:
        raise ConfigError(
            f"the {len(used)} usable views' rotations span {spread[1]:.1f} deg about their "
            f"second axis; the solvers need at least {c.min_rotation_spread_deg:g} "
            "(calibration.min_rotation_spread_deg): widen calibration.tilt_deg or roll_deg"
        )
    return used, left, F, Cs, spread


def usable(cfg: UvdConfig, views: Sequence[View]) -> tuple[list[int], list[str]]:
    """The views the solvers can use, and each other one with why. ConfigError when the
    board matches none of them (a wrong dictionary named if another one shows), or when
    fewer than ``calibration.min_views`` remain."""
    used = [i for i, v in enumerate(views) if v.detection.ok]
    left = [f"{v.name}: {v.detection.reason}" for v in views if not v.detection.ok]
    c = cfg.calibration
    if not any(v.detection.markers for v in views):
        spec = board_spec(cfg)
        for v in [v for v in views if v.frame is not None][:3]:
            other = guess_dictionary(v.frame.color, spec) if v.frame is not None else None
            if other is not None:
                raise ConfigError(
                    f"calibration.board.dictionary: {spec.dictionary} finds no marker in "
                    f"{len(views)} views, but the board seen is {other}: set "
                    f"calibration.board.dictionary: {other}"
                )
    elif not any(len(v.detection.ids) for v in views):
        b = c.board
        raise ConfigError(
            f"calibration.board: markers are seen but no ChArUco corner: the board is not "
            f"{b.squares_x} x {b.squares_y} squares of {b.square_m} m with "
            f"{b.dictionary}{' (legacy pattern)' if b.legacy_pattern else ''}; "
            "check squares_x, squares_y and legacy_pattern"
        )
    if len(used) < c.min_views:
        raise ConfigError(
            f"{len(used)} usable views of {len(views)} (calibration.min_views: {c.min_views}); "
            f"left out: {'; '.join(left) or 'none'}"
        )
    return used, left


def solve(cfg: UvdConfig, views: Sequence[View]) -> Solution:
    used, left, F, Cs, spread = _solver_inputs(cfg, views)
    res = solve_hand_eye(F, Cs)
    X = res.best.T_flange_camera
    corners = board_spec(cfg).corners_m()
    pts = [board_points_base(f, X, cb, corners) for f, cb in zip(F, Cs, strict=True)]
    mean = np.mean(pts, axis=0)
    per_view = tuple(float(np.sqrt(np.mean(np.sum((p - mean) ** 2, axis=1))) * 1e3) for p in pts)
    return Solution(
        res, tuple(used), tuple(left), spread, per_view, float(point_spread_mm(pts).max())
    )


def _matrix_rows(X: NDArray[np.float64]) -> list[list[float]]:
    """4 rows of 4, the rotation made exactly orthonormal (the config checks it to 1e-6)."""
    u, _, vt = np.linalg.svd(X[:3, :3])
    T = np.eye(4)
    T[:3, :3] = u @ vt
    T[:3, 3] = X[:3, 3]
    return [[float(f"{v:.12g}") for v in row] for row in T]


def overlay_yaml(cfg: UvdConfig, sol: Solution, dry: bool, date: str) -> str:
    import yaml

    best = sol.result.best
    rec = {
        "date": date,
        "mount": "wrist",
        "method": best.method,
        "dry_run": dry,
        "views_used": len(sol.used),
        "views_left_out": list(sol.left_out),
        "residual_rotation_deg": round(best.rotation_deg, 5),
        "residual_translation_mm": round(best.translation_mm, 4),
        "board_spread_mm": round(sol.corner_spread_mm, 4),
        "methods": {
            m.method: {
                "rotation_deg": round(m.rotation_deg, 5) if np.isfinite(m.rotation_deg) else 1e9,
                "translation_mm": round(m.translation_mm, 4)
                if np.isfinite(m.translation_mm)
                else 1e9,
            }
            for m in sol.result.methods
        },
    }
    rows = _matrix_rows(best.T_flange_camera)
    head = (
        f"# uvd calibrate hand-eye ({'dry run' if dry else 'real'}), {date}\n"
        "# a config overlay: the wrist camera's mount (flange <- colour optical frame),\n"
        "# 16 numbers, row-major (4 to a line). Use it with --config, or copy\n"
        "# planning.T_flange_camera into your site's config.\n"
    )
    pad = "\n" + " " * len("  T_flange_camera: [")
    mat = (
        "planning:\n  T_flange_camera: ["
        + ("," + pad).join(", ".join(repr(v) for v in r) for r in rows)
        + "]\n"
    )
    return head + mat + yaml.safe_dump({"calibration_result": rec}, sort_keys=False)


def write_report(
    path: Path, cfg: UvdConfig, views: Sequence[View], sol: Solution, dry: bool, date: str
) -> None:
    """report.html: the method table, each view (its image with the corners drawn, its
    residual or why it was left out)."""
    best = sol.result.best
    nominal = np.asarray(cfg.planning.T_flange_camera, np.float64)
    dn = mount_error(best.T_flange_camera, nominal)
    rows = "".join(
        f"<tr{' class=best' if m.method == best.method else ''}><td>{m.method}</td>"
        f"<td>{m.rotation_deg:.4f}</td><td>{m.translation_mm:.3f}</td><td>{m.score_mm:.3f}</td></tr>"
        for m in sol.result.methods
    )
    res_of = dict(zip(sol.used, sol.per_view_mm, strict=True))
    cells = []
    for i, v in enumerate(views):
        d = v.detection
        txt = (
            f"{len(d.ids)} corners, {d.reprojection_px:.3f} px, residual {res_of[i]:.3f} mm"
            if i in res_of
            else f"left out: {html.escape(d.reason)}"
        )
        img = f"<img src='views/{v.name}.jpg' width=320>" if v.frame is not None else ""
        cells.append(f"<figure>{img}<figcaption>{v.name}: {txt}</figcaption></figure>")
    X = best.T_flange_camera
    mat = "<br>".join(" ".join(f"{x: .6f}" for x in r) for r in X)
    path.write_text(
        "<!doctype html><meta charset=utf-8><title>uvd calibrate hand-eye</title>"
        "<style>body{font-family:sans-serif;margin:2em}td,th{padding:2px 8px;text-align:right}"
        "tr.best{font-weight:bold;background:#efe}figure{display:inline-block;margin:4px}"
        "figcaption{font-size:80%}</style>"
        f"<h1>Hand-eye calibration ({'dry run' if dry else 'real'})</h1><p>{date}. "
        f"{len(sol.used)} of {len(views)} views used; rotation spread "
        f"{', '.join(f'{s:.1f}' for s in sol.spread_deg)} deg about the principal axes; "
        f"board corners' base-frame spread {sol.corner_spread_mm:.3f} mm (max).</p>"
        f"<h2>Mount (flange &larr; camera), method {best.method}</h2><pre>{mat}</pre>"
        f"<p>{dn[0]:.2f} mm and {dn[1]:.3f} deg from the nominal planning.T_flange_camera.</p>"
        "<h2>Methods (AX = XB residual over every pair of views, RMS)</h2>"
        "<table><tr><th>method</th><th>rotation deg</th><th>translation mm</th>"
        f"<th>score mm</th></tr>{rows}</table>"
        + (
            "<h2>Left out</h2><ul>"
            + "".join(f"<li>{html.escape(x)}</li>" for x in sol.left_out)
            + "</ul>"
            if sol.left_out
            else ""
        )
        + "<h2>Views</h2>"
        + "".join(cells)
        + "\n"
    )


def _check_real(cfg: UvdConfig, src: Path | str) -> None:
    if cfg.camera.source != "realsense":
        raise ConfigError(
            f"{src}: camera.source: '{cfg.camera.source}': a real calibration needs the live "
            "camera (realsense); add --dry-run, or set camera.source: realsense"
        )


def _mount_check(cfg: UvdConfig, src: Path | str) -> None:
    if cfg.camera.mount != "wrist":
        raise ConfigError(
            f"{src}: camera.mount: fixed: uvd calibrate check checks a wrist camera's mount "
            "(a fixed camera: run uvd calibrate hand-eye again and compare T_base_camera)"
        )


def _finish_fixed(cfg: UvdConfig, got: Sequence[View], od: Any, dry: bool, date: str) -> str:
    """A fixed camera: ``calibrateRobotWorldHandEye`` (Shah, Li), the least residual kept;
    calibration.yaml (``camera: {T_base_camera}``), calibration.json and report.html staged.
    Returns the summary line."""
    import yaml

    from planning.handeye import solve_fixed_camera

    used, left, F, Cs, spread = _solver_inputs(cfg, got)
    results = solve_fixed_camera(F, Cs)
    lever = 0.5e3 * np.pi / 180.0
    best = min(results, key=lambda r: r.translation_mm + lever * r.rotation_deg)
    corners = board_spec(cfg).corners_m()
    worst = (
        max(
            float(
                np.linalg.norm(
                    board_points_base(f, np.eye(4), best.T_flange_board, corners)
                    - board_points_base(best.T_base_camera, np.eye(4), cb, corners),
                    axis=1,
                ).max()
            )
            for f, cb in zip(F, Cs, strict=True)
        )
        * 1e3
    )
    rec = {
        "date": date,
        "mount": "fixed",
        "method": best.method,
        "dry_run": dry,
        "views_used": len(used),
        "views_left_out": list(left),
        "residual_rotation_deg": round(best.rotation_deg, 5),
        "residual_translation_mm": round(best.translation_mm, 4),
        "board_spread_mm": round(worst, 4),
        "methods": {
            r.method: {
                "rotation_deg": round(r.rotation_deg, 5),
                "translation_mm": round(r.translation_mm, 4),
            }
            for r in results
        },
    }
    rows = _matrix_rows(best.T_base_camera)
    text = (
        f"# uvd calibrate hand-eye, fixed camera ({'dry run' if dry else 'real'}), {date}\n"
        "# a config overlay: the fixed camera's pose (base <- colour optical frame), 4 rows of 4\n"
        "camera:\n  mount: fixed\n  T_base_camera:\n"
        + "".join("    - [" + ", ".join(repr(v) for v in r) + "]\n" for r in rows)
        + yaml.safe_dump({"calibration_result": rec}, sort_keys=False)
    )
    od.path("calibration.yaml").write_text(text)
    load_config(od.path("calibration.yaml"))  # the overlay loads as a config, or nothing
    summary: dict[str, Any] = {
        "date": date,
        "mount": "fixed",
        "methods": {
            r.method: {
                "T_base_camera": r.T_base_camera.tolist(),
                "T_flange_board": r.T_flange_board.tolist(),
                "rotation_deg": r.rotation_deg,
                "translation_mm": r.translation_mm,
            }
            for r in results
        },
        "best": best.method,
        "rotation_spread_deg": list(spread),
        "views": [
            {"name": v.name, "ok": v.detection.ok, "reason": v.detection.reason} for v in got
        ],
    }
    line = (
        f"fixed camera, {best.method}: residual {best.rotation_deg:.4f} deg / "
        f"{best.translation_mm:.3f} mm; {len(used)} of {len(got)} views"
    )
    if dry:
        T_fb, T_bc = fixed_truth(cfg)
        e = mount_error(best.T_base_camera, T_bc)
        summary["true_error"] = {"mm": e[0], "deg": e[1]}
        line += f"; dry run: {e[0]:.3f} mm and {e[1]:.4f} deg from sim.T_base_camera_true"
    od.write_json("calibration.json", summary)
    cells = "".join(
        f"<figure><img src='views/{v.name}.jpg' width=320><figcaption>{v.name}: "
        f"{'ok' if v.detection.ok else html.escape(v.detection.reason)}</figcaption></figure>"
        for v in got
        if v.frame is not None
    )
    table = "".join(
        f"<tr><td>{r.method}</td><td>{r.rotation_deg:.4f}</td><td>{r.translation_mm:.3f}</td></tr>"
        for r in results
    )
    od.path("report.html").write_text(
        "<!doctype html><meta charset=utf-8><title>uvd calibrate hand-eye (fixed)</title>"
        f"<h1>Fixed camera calibration</h1><p>{html.escape(line)}</p>"
        "<table><tr><th>method</th><th>rotation deg</th><th>translation mm</th></tr>"
        f"{table}</table><h2>Views</h2>{cells}\n"
    )
    return line


def hand_eye(
    config_path: str | None, dry: bool, out: str, views: int | None, quiet: bool = False
) -> int:
    from app.perceive import OutputDir

    say: Say = (lambda _s: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    cfg = load_config(config_path)
    src = config_path or DEFAULT_CONFIG
    n = cfg.calibration.views if views is None else views
    if not 5 <= n <= 60:
        raise ConfigError(f"--views {n}: allowed 5 to 60")
    if not dry:
        _check_real(cfg, src)
    od = OutputDir(Path(out))
    t0 = time.monotonic()
    try:
        from app.preflight import arm_model

        plan = plan_viewpoints(cfg, arm_model(cfg), n, np.asarray(cfg.planning.home_q))
        where = (
            "in front of the fixed camera"
            if cfg.camera.mount == "fixed"
            else f"around the board at {list(cfg.calibration.board_center_m)}"
        )
        say(f"{len(plan)} viewpoints {where}")
        with session(cfg, dry, od.stage, say) as s:
            got = collect_views(s, plan, say)
            moves = s.moves
        t_collect = time.monotonic() - t0
        date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        (od.stage / "views").mkdir()
        import cv2

        for v in got:
            if v.frame is None:
                continue
            cv2.imwrite(
                str(od.stage / "views" / f"{v.name}.jpg"),
                draw_detection(v.frame.color, v.detection),
                [cv2.IMWRITE_JPEG_QUALITY, 85],
            )
        if cfg.camera.mount == "fixed":
            line = _finish_fixed(cfg, got, od, dry, date)
            od.commit()
            print(f"{line} in {time.monotonic() - t0:.1f} s")
            print(od.out / "calibration.yaml")
            return 0
        sol = solve(cfg, got)
        write_report(od.path("report.html"), cfg, got, sol, dry, date)
        best = sol.result.best
        summary = {
            "date": date,
            "dry_run": dry,
            "views": [
                {
                    "name": v.name,
                    "ok": v.detection.ok,
                    "reason": v.detection.reason,
                    "corners": len(v.detection.ids),
                    "reprojection_px": None
                    if not np.isfinite(v.detection.reprojection_px)
                    else round(v.detection.reprojection_px, 4),
                    "q": [round(float(x), 7) for x in v.q],
                    "still_rad": v.still_rad,
                    "T_base_flange": v.T_base_flange.tolist(),
                    "T_camera_board": None
                    if v.detection.T_camera_board is None
                    else v.detection.T_camera_board.tolist(),
                }
                for v in got
            ],
            "methods": {
                m.method: {
                    "T_flange_camera": m.T_flange_camera.tolist(),
                    "rotation_deg": m.rotation_deg,
                    "translation_mm": m.translation_mm,
                    "score_mm": m.score_mm,
                }
                for m in sol.result.methods
            },
            "best": best.method,
            "rotation_spread_deg": list(sol.spread_deg),
            "board_spread_mm": sol.corner_spread_mm,
            "per_view_mm": list(sol.per_view_mm),
            "moves": moves,
            "collect_s": round(t_collect, 2),
            "total_s": round(time.monotonic() - t0, 2),
        }
        if dry:
            summary["true_mount_error"] = dict(
                zip(("mm", "deg"), mount_error(best.T_flange_camera, true_mount(cfg)), strict=True)
            )
        od.write_json("calibration.json", summary)
        od.path("calibration.yaml").write_text(overlay_yaml(cfg, sol, dry, date))
        load_config(od.path("calibration.yaml"))  # the overlay loads as a config, or nothing
        od.commit()
    except BaseException:
        od.abort()
        raise
    tr = best.T_flange_camera[:3, 3] * 1e3
    print(
        f"{best.method}: mount t = [{tr[0]:.2f}, {tr[1]:.2f}, {tr[2]:.2f}] mm, AX=XB residual "
        f"{best.rotation_deg:.4f} deg / {best.translation_mm:.3f} mm, board spread "
        f"{sol.corner_spread_mm:.3f} mm; {len(sol.used)} of {len(got)} views "
        f"({len(sol.left_out)} left out) in {time.monotonic() - t0:.1f} s"
    )
    if dry:
        e_mm, e_deg = mount_error(best.T_flange_camera, true_mount(cfg))
        print(f"dry run: {e_mm:.3f} mm and {e_deg:.4f} deg from sim.T_flange_camera_true")
    print(od.out / "calibration.yaml")
    return 0


def check(config_path: str | None, dry: bool, quiet: bool = False) -> int:
    """Fresh views of the board with the calibrated mount (``planning.T_flange_camera``):
    each board corner's base-frame position across them; exit 3 when its spread is over
    ``calibration.check_max_mm``."""
    say: Say = (lambda _s: None) if quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    cfg = load_config(config_path)
    src = config_path or DEFAULT_CONFIG
    _mount_check(cfg, src)
    if not dry:
        _check_real(cfg, src)
    c = cfg.calibration
    t0 = time.monotonic()
    from app.preflight import arm_model

    arm = arm_model(cfg)
    # viewpoints other than the calibration's first ones, still spread by the sequence
    plan = plan_viewpoints(cfg, arm, c.check_views, np.asarray(cfg.planning.home_q), offset=60)
    with tempfile.TemporaryDirectory(prefix="uvd-calibrate-check-") as tmp:
        with session(cfg, dry, Path(tmp), say) as s:
            got = collect_views(s, plan, say)
    ok = [v for v in got if v.detection.ok]
    if len(ok) < 2:
        usable(cfg, got)  # a wrong board is said as such
        raise ConfigError(
            f"{len(ok)} usable views of {len(got)}: the check needs 2; left out: "
            + "; ".join(f"{v.name}: {v.detection.reason}" for v in got if not v.detection.ok)
        )
    X = np.asarray(cfg.planning.T_flange_camera, np.float64)
    corners = board_spec(cfg).corners_m()
    pts = [
        board_points_base(v.T_base_flange, X, v.detection.T_camera_board, corners)
        for v in ok
        if v.detection.T_camera_board is not None
    ]
    sp = point_spread_mm(pts)
    worst, med = float(sp.max()), float(statistics.median(sp.tolist()))
    verdict = "within" if worst <= c.check_max_mm else "OVER"
    print(
        f"calibration check: board corners' base-frame spread over {len(ok)} views: max "
        f"{worst:.2f} mm, median {med:.2f} mm ({verdict} calibration.check_max_mm "
        f"{c.check_max_mm:g}) in {time.monotonic() - t0:.1f} s"
    )
    if worst > c.check_max_mm:
        print(
            "uvd: the camera mount has moved or was never calibrated: run uvd calibrate hand-eye",
            file=sys.stderr,
        )
        return 3
    return 0


def mount_offset(mm: float, deg: float) -> NDArray[np.float64]:
    """A mount error of ``mm`` and ``deg`` (about a skew axis, along a skew direction), to
    lay on the nominal mount: ``nominal @ mount_offset(3, 1.5)``."""
    import cv2

    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([1.0, 2.0, -1.0]) / np.sqrt(6.0) * np.radians(deg))[0]
    T[:3, 3] = np.array([2.0, -2.0, 1.0]) / 3.0 * mm * 1e-3
    return T


def bench(
    runs: int, config: str | None, counts: Sequence[int] = (5, 10, 15, 25), say: Say | None = None
) -> dict[str, Any]:
    """``uvd bench calibration``: dry calibrations with the simulated mount 3 mm and 1.5 deg
    off the nominal, camera noise on; the mount error against the true mount with the first
    5, 10, 15 and 25 views (of one 25-view collection per seed), median over ``runs``
    seeds."""
    say = say or (lambda m: print(m, file=sys.stderr, flush=True))
    base = load_config(config)
    nominal = np.asarray(base.planning.T_flange_camera, np.float64)
    true = nominal @ mount_offset(3.0, 1.5)
    rows: dict[int, list[tuple[float, float, str]]] = {k: [] for k in counts}
    wall: list[float] = []
    failed: list[str] = []
    for seed in range(runs):
        cfg = base.model_copy(
            update={
                "sim": base.sim.model_copy(
                    update={
                        "T_flange_camera_true": tuple(tuple(r) for r in true.tolist()),
                        "camera_noise": True,
                        "seed": seed,
                    }
                )
            }
        )
        from app.preflight import arm_model

        t0 = time.monotonic()
        plan = plan_viewpoints(cfg, arm_model(cfg), max(counts), np.asarray(cfg.planning.home_q))
        try:
            with tempfile.TemporaryDirectory(prefix="uvd-bench-calibration-") as tmp:
                with session(cfg, True, Path(tmp), lambda _m: None) as s:
                    got = collect_views(s, plan, lambda _m: None)
        except DriverError as err:  # (a loaded machine's stalled driver: a protective stop)
            failed.append(f"seed {seed}: {err}")
            say(f"seed {seed}: failed: {err}")
            continue
        wall.append(time.monotonic() - t0)
        for k in counts:
            sol = solve(cfg, got[:k])
            e = mount_error(sol.result.best.T_flange_camera, true)
            rows[k].append((e[0], e[1], sol.result.best.method))
        say(
            f"seed {seed}: "
            + ", ".join(
                f"{k} views {rows[k][-1][0]:.3f} mm {rows[k][-1][1]:.4f} deg" for k in counts
            )
        )
    if not wall:
        raise DriverError("bench calibration: every seed failed: " + "; ".join(failed))
    return {
        "true_offset": {"mm": 3.0, "deg": 1.5},
        "seeds": len(wall),
        "rows": [
            {
                "views": k,
                "mm": round(statistics.median(r[0] for r in rows[k]), 4),
                "deg": round(statistics.median(r[1] for r in rows[k]), 5),
                "mm_max": round(max(r[0] for r in rows[k]), 4),
                "deg_max": round(max(r[1] for r in rows[k]), 5),
                "methods": [r[2] for r in rows[k]],
            }
            for k in counts
        ],
        "collection_s": [round(w, 1) for w in wall],
        "failed": failed,
        "goal": "15 views: <= 0.5 mm and <= 0.1 deg",
    }


def print_bench(res: dict[str, Any]) -> None:
    print(
        f"calibration (dry, mount {res['true_offset']['mm']} mm / {res['true_offset']['deg']} deg "
        f"off nominal, camera noise on), median of {res['seeds']} seeds"
    )
    print(f"{'views':>6} {'mm':>8} {'deg':>8} {'mm max':>8} {'deg max':>8}  methods")
    for r in res["rows"]:
        print(
            f"{r['views']:>6} {r['mm']:>8.3f} {r['deg']:>8.4f} {r['mm_max']:>8.3f} "
            f"{r['deg_max']:>8.4f}  {','.join(r['methods'])}"
        )
    print(f"goal: {res['goal']}; 25-view collections took {res['collection_s']} s")
    for f in res.get("failed", []):
        print(f"failed: {f}")


def lamp_standoffs(run_dir: Path, cfg: UvdConfig) -> NDArray[np.float64]:
    """The lamp-to-surface distance (m) at each lamp-on sample of a dry run, measured from
    the simulator's true geometry: the controller's own joint trace (``simulator.json``
    ``q_trace``, 100 Hz, with the lamp output), FK of the lamp, and a ray along the lamp's
    axis into the simulated scene (the surface it faces). NaN where the ray hits nothing."""
    import json

    import open3d as o3d

    from drivers.sim_camera import hospital_table_scene
    from planning.planner import build_arm

    rec = json.loads((run_dir / "simulator.json").read_text())
    tr = np.asarray(rec.get("q_trace") or [], np.float64).reshape(-1, 8)
    on = tr[tr[:, 7] > 0.5]
    if not len(on):
        return np.zeros(0)
    T = build_arm(cfg.planning).poses(on[:, 1:7], "lamp")
    sc = cfg.sim.scene
    cpu = o3d.core.Device("CPU:0")
    rs = o3d.t.geometry.RaycastingScene()
    for o in hospital_table_scene(sc.table_center_m, sc.table_top_z_m, sc.table_size_m, sc.objects):
        rs.add_triangles(
            o3d.core.Tensor(o.vertices.astype(np.float32), o3d.core.float32, cpu),
            o3d.core.Tensor(o.triangles.astype(np.uint32), o3d.core.uint32, cpu),
        )
    rays = np.concatenate([T[:, :3, 3], T[:, :3, 2]], axis=1).astype(np.float32)
    hit = rs.cast_rays(o3d.core.Tensor(rays, o3d.core.float32, cpu))
    t = hit["t_hit"].numpy().astype(np.float64)
    return np.where(np.isfinite(t), t, np.nan)


def _deep_merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = (
            _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        )
    return out


def bench_standoff(config: str | None = None, say: Say | None = None) -> dict[str, Any]:
    """Item 4 of issue 18, side by side: with the simulated mount 3 mm and 1.5 deg off the
    nominal, a kiosk dry run without calibration and one with the overlay of a 15-view dry
    calibration (each a ``uvd`` subprocess); the true lamp-to-surface distance at their
    lamp-on samples against ``planning.standoff_m``."""
    import subprocess

    import yaml

    from app.config import project_home

    say = say or (lambda m: print(m, file=sys.stderr, flush=True))
    src = Path(config) if config else project_home() / "config" / "kiosk.yaml"
    user = yaml.safe_load(src.read_text()) or {}
    base = load_config(src)
    nominal = np.asarray(base.planning.T_flange_camera, np.float64)
    true = nominal @ mount_offset(3.0, 1.5)

    def uvd(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=1200
        )

    with tempfile.TemporaryDirectory(prefix="uvd-bench-standoff-") as tmp:
        d = Path(tmp)
        uncal = _deep_merge(
            user,
            {"sim": {"T_flange_camera_true": true.tolist()}, "run": {"runs_dir": str(d / "runs")}},
        )
        (d / "uncalibrated.yaml").write_text(yaml.safe_dump(uncal, sort_keys=False))
        t0 = time.monotonic()
        r = uvd("calibrate", "hand-eye", "--dry-run", "--config", str(d / "uncalibrated.yaml"),
                "--out", str(d / "cal"), "--quiet")  # fmt: skip
        if r.returncode != 0:
            raise DriverError(f"bench standoff: the calibration failed: {r.stderr.strip()}")
        cal_s = time.monotonic() - t0
        over = yaml.safe_load((d / "cal" / "calibration.yaml").read_text())
        cal = _deep_merge(uncal, {"planning": over["planning"]})
        (d / "calibrated.yaml").write_text(yaml.safe_dump(cal, sort_keys=False))
        say(f"calibrated in {cal_s:.0f} s")
        rows = []
        for name in ("uncalibrated", "calibrated"):
            p = d / f"{name}.yaml"
            r = uvd("run", "--dry-run", "--config", str(p), "--quiet")
            run_dir = Path(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else None
            cfg = load_config(p)
            e = np.zeros(0)
            outcome: dict[str, Any] = {}
            if run_dir is not None and (run_dir / "run.json").is_file():
                import json

                meta = json.loads((run_dir / "run.json").read_text())
                outcome = {"outcome": meta.get("outcome"), "reason": meta.get("reason")}
            if run_dir is not None and (run_dir / "simulator.json").is_file():
                e = (lamp_standoffs(run_dir, cfg) - cfg.planning.standoff_m) * 1e3
            e = e[np.isfinite(e)]
            X = np.asarray(cfg.planning.T_flange_camera, np.float64)
            mm, deg = mount_error(X, true)
            row: dict[str, Any] = {
                "run": name,
                "exit": r.returncode,
                **outcome,
                "mount_error_mm": round(mm, 3),
                "mount_error_deg": round(deg, 4),
                "lamp_on_samples": len(e),
            }
            if len(e):
                row.update(
                    median_mm=round(float(np.median(e)), 2),
                    p5_mm=round(float(np.percentile(e, 5)), 2),
                    p95_mm=round(float(np.percentile(e, 95)), 2),
                    min_mm=round(float(e.min()), 2),
                    max_mm=round(float(e.max()), 2),
                    within_2mm=round(float(np.mean(np.abs(e) <= 2.0)), 3),
                    within_5mm=round(float(np.mean(np.abs(e) <= 5.0)), 3),
                )
            say(f"{name}: {row}")
            rows.append(row)
    return {
        "config": str(src),
        "true_offset": {"mm": 3.0, "deg": 1.5},
        "standoff_m": base.planning.standoff_m,
        "calibration_s": round(cal_s, 1),
        "rows": rows,
    }


def print_standoff(res: dict[str, Any]) -> None:
    print(
        f"{res['config']}: lamp-to-surface distance minus the {res['standoff_m'] * 1e3:g} mm "
        f"standoff at lamp-on samples (true geometry), mount {res['true_offset']['mm']} mm / "
        f"{res['true_offset']['deg']} deg off nominal"
    )
    cols = ("run", "mount_error_mm", "mount_error_deg", "lamp_on_samples", "median_mm",
            "p5_mm", "p95_mm", "min_mm", "max_mm", "within_2mm", "within_5mm")  # fmt: skip
    print(" | ".join(cols))
    for r in res["rows"]:
        print(" | ".join(str(r.get(c, "")) for c in cols))


__all__ = ["bench", "bench_standoff", "check", "hand_eye", "print_bench", "print_standoff", "solve"]
