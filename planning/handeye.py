"""Hand-eye calibration of the wrist camera: viewpoints around a board, OpenCV's solvers,
their consistency, and the checks of the input the solvers need.

Frames (4x4 homogeneous, metres): ``T_base_flange`` (the arm's FK of the measured joints),
``T_camera_board`` (the board in the camera's optical frame, from solvePnP),
``T_flange_camera`` (the unknown mount X). For two views i, j the flange's motion
``A = T_base_flange_i^-1 T_base_flange_j`` and the camera's ``B = T_camera_board_i
T_camera_board_j^-1`` satisfy ``A X = X B``; :func:`solve_hand_eye` runs the five
``cv2.calibrateHandEye`` methods and keeps the one with the least residual of that equation
over every pair of views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planning.collision import CollisionWorld
from planning.ik import canonical_seeds, solve_flange_pose
from planning.robot import ArmModel
from uvd.errors import ConfigError
from uvd.geometry import look_at

__all__ = [
    "METHODS",
    "FixedCameraResult",
    "HandEyeResult",
    "MethodResult",
    "Viewpoint",
    "board_points_base",
    "mount_error",
    "pair_residuals",
    "point_spread_mm",
    "rotation_spread_deg",
    "solve_fixed_camera",
    "solve_hand_eye",
    "viewpoint_candidates",
    "viewpoint_configurations",
]

#: cv2.calibrateHandEye's methods, by the names uvd reports
METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")

#: the lever arm (m) at which a rotation residual is counted as a distance in the score
#: that picks a method: a point 0.5 m from the camera, about where the work is
SCORE_LEVER_M = 0.5


@dataclass(frozen=True)
class Viewpoint:
    """A camera viewpoint: the optical centre ``eye`` (base frame, m) looking at ``target``,
    turned by ``roll_rad`` about the optical axis."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    roll_rad: float

    def T_base_camera(self) -> NDArray[np.float64]:
        return look_at(self.eye, self.target, self.roll_rad)


def viewpoint_candidates(
    center: Sequence[float],
    count: int,
    distance_m: tuple[float, float] = (0.33, 0.52),
    tilt_deg: tuple[float, float] = (12.0, 38.0),
    roll_deg: float = 40.0,
) -> list[Viewpoint]:
    """``count`` viewpoints above a board lying at ``center``: azimuths by the golden angle,
    tilts from the board's normal, distances and rolls about the optical axis each spread
    over their range by their own low-discrepancy sequence, so that any first k of them are
    spread too (rotations about three axes: what the solvers need). Deterministic."""
    c = np.asarray(center, np.float64)
    golden = np.pi * (3.0 - np.sqrt(5.0))
    out = []
    for k in range(count):
        az = k * golden
        ft = (0.5 + k * 0.6180339887) % 1.0
        fd = (0.25 + k * 0.7548776662) % 1.0
        fr = (0.5 + k * 0.5698402910) % 1.0
        tilt = np.radians(tilt_deg[0] + (tilt_deg[1] - tilt_deg[0]) * ft)
        dist = distance_m[0] + (distance_m[1] - distance_m[0]) * fd
        roll = np.radians(roll_deg * (2.0 * fr - 1.0))
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        eye = c + dist * d
        out.append(
            Viewpoint(
                (float(eye[0]), float(eye[1]), float(eye[2])),
                (float(c[0]), float(c[1]), float(c[2])),
                float(roll),
            )
        )
    return out


def viewpoint_configurations(
    arm: ArmModel,
    world: CollisionWorld,
    candidates: Sequence[Viewpoint],
    n: int,
    start_q: NDArray[np.float64],
    T_fixed_board: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
    | None = None,
) -> list[tuple[Viewpoint, NDArray[np.float64]]]:
    """The first ``n`` candidates the arm can reach (full 6-D IK of the flange for the camera
    at the viewpoint with ``arm.T_flange_camera``, collision-free in ``world``), each with its
    configuration (seeded by the previous one, so consecutive moves stay short), in the
    candidates' order. Fewer when fewer are reachable.

    ``T_fixed_board`` (a fixed camera, the board on the flange): (``T_base_camera``,
    ``T_flange_board``, ``T_target_board``): the candidates are then relative poses, the
    camera's around a board at ``T_target_board`` in their frame, and the flange holds the
    board where that puts it in front of the fixed camera."""
    T_cam_flange = np.linalg.inv(arm.T_flange_camera)
    out: list[tuple[Viewpoint, NDArray[np.float64]]] = []
    prev = np.asarray(start_q, np.float64)
    weights = np.array([3.0, 3.0, 2.0, 1.0, 1.0, 1.0])
    for vp in candidates:
        if len(out) >= n:
            break
        if T_fixed_board is None:
            T_flange = vp.T_base_camera() @ T_cam_flange
            toward = np.asarray(vp.target, np.float64)
        else:
            T_bc, T_fb, T_tb = T_fixed_board
            T_flange = T_bc @ _inv(vp.T_base_camera()) @ T_tb @ _inv(T_fb)
            toward = T_flange[:3, 3]
        best, best_cost = None, np.inf
        for s in [prev, *canonical_seeds(toward)]:
            r = solve_flange_pose(arm, T_flange, s)
            if not r.ok or world.in_collision(r.q):
                continue
            cost = float((weights * np.abs(r.q - prev)).sum())
            if cost < best_cost:
                best, best_cost = r.q, cost
        if best is not None:
            out.append((vp, np.asarray(best, np.float64)))
            prev = best
    return out


def _inv(T: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _angle_deg(R: NDArray[np.float64]) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _rotvec(R: NDArray[np.float64]) -> NDArray[np.float64]:
    import cv2

    return np.asarray(cv2.Rodrigues(np.ascontiguousarray(R))[0], np.float64).reshape(3)


def rotation_spread_deg(T_base_flange: Sequence[NDArray[np.float64]]) -> tuple[float, ...]:
    """How far the views' orientations spread about each of three principal axes (deg,
    largest first): the extent, along each principal direction, of the flange rotations'
    rotation vectors relative to their mean orientation. The solvers need rotations about
    at least two distinct axes: the second value is what must not be small."""
    R = [np.asarray(T, np.float64)[:3, :3] for T in T_base_flange]
    if len(R) < 2:
        return (0.0, 0.0, 0.0)
    # the mean orientation: the chordal mean (SVD projection of the summed matrices)
    u, _, vt = np.linalg.svd(sum(R))
    mean = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    v = np.array([_rotvec(mean.T @ r) for r in R])
    v = v - v.mean(axis=0)
    _, _, axes = np.linalg.svd(v, full_matrices=False)
    proj = v @ axes.T
    ext = np.degrees(proj.max(axis=0) - proj.min(axis=0))
    full = np.zeros(3)
    full[: len(ext)] = ext
    return tuple(float(x) for x in sorted(full, reverse=True))


@dataclass(frozen=True)
class MethodResult:
    """One solver's mount and its AX = XB residuals over every pair of views (RMS)."""

    method: str
    T_flange_camera: NDArray[np.float64]
    rotation_deg: float
    translation_mm: float

    @property
    def score_mm(self) -> float:
        """The translation residual plus the rotation residual at ``SCORE_LEVER_M``, mm."""
        return float(self.translation_mm + np.radians(self.rotation_deg) * SCORE_LEVER_M * 1e3)


@dataclass(frozen=True)
class HandEyeResult:
    """Every method's result; ``best`` the least score."""

    methods: tuple[MethodResult, ...]

    @property
    def best(self) -> MethodResult:
        ok = [m for m in self.methods if np.isfinite(m.score_mm)]
        return min(ok, key=lambda m: m.score_mm)


def pair_residuals(
    T_base_flange: Sequence[NDArray[np.float64]],
    T_camera_board: Sequence[NDArray[np.float64]],
    X: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(rotation deg, translation mm) of ``(A X)^-1 (X B)`` for every pair of views i < j."""
    n = len(T_base_flange)
    rot, tr = [], []
    for i in range(n):
        for j in range(i + 1, n):
            A = _inv(T_base_flange[i]) @ T_base_flange[j]
            B = T_camera_board[i] @ _inv(T_camera_board[j])
            E = _inv(A @ X) @ (X @ B)
            rot.append(_angle_deg(E[:3, :3]))
            tr.append(float(np.linalg.norm(E[:3, 3])) * 1e3)
    return np.asarray(rot), np.asarray(tr)


def solve_hand_eye(
    T_base_flange: Sequence[NDArray[np.float64]],
    T_camera_board: Sequence[NDArray[np.float64]],
) -> HandEyeResult:
    """The mount ``T_flange_camera`` by each of ``cv2.calibrateHandEye``'s five methods,
    with its residuals. Raises ConfigError when fewer than 3 views are given or no method
    gives a finite mount."""
    import cv2

    if len(T_base_flange) != len(T_camera_board) or len(T_base_flange) < 3:
        raise ConfigError(
            f"hand-eye: {len(T_base_flange)} views; the solvers need at least 3 (and the "
            "same number of flange and board poses)"
        )
    flags = {
        "tsai": cv2.CALIB_HAND_EYE_TSAI,
        "park": cv2.CALIB_HAND_EYE_PARK,
        "horaud": cv2.CALIB_HAND_EYE_HORAUD,
        "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
        "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
    }
    Rg = [np.ascontiguousarray(T[:3, :3]) for T in T_base_flange]
    tg = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_base_flange]
    Rc = [np.ascontiguousarray(T[:3, :3]) for T in T_camera_board]
    tc = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_camera_board]
    out = []
    for name in METHODS:
        try:
            R, t = cv2.calibrateHandEye(Rg, tg, Rc, tc, method=flags[name])
        except cv2.error:
            R, t = None, None
        X = np.full((4, 4), np.nan)
        if R is not None and t is not None and np.isfinite(R).all() and np.isfinite(t).all():
            # the nearest rotation (some methods return one a little off orthonormal)
            u, _, vt = np.linalg.svd(np.asarray(R, np.float64))
            X = np.eye(4)
            X[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
            X[:3, 3] = np.asarray(t, np.float64).reshape(3)
            rot, tr = pair_residuals(T_base_flange, T_camera_board, X)
            out.append(
                MethodResult(
                    name,
                    X,
                    float(np.sqrt(np.mean(rot**2))),
                    float(np.sqrt(np.mean(tr**2))),
                )
            )
        else:
            out.append(MethodResult(name, X, float("nan"), float("nan")))
    res = HandEyeResult(tuple(out))
    if not any(np.isfinite(m.score_mm) for m in res.methods):
        raise ConfigError("hand-eye: no solver gave a mount (check the views' rotation spread)")
    return res


def board_points_base(
    T_base_flange: NDArray[np.float64],
    X: NDArray[np.float64],
    T_camera_board: NDArray[np.float64],
    corners_m: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N, 3) board corners (board frame, (N, 3)) in the base frame through one view."""
    T = T_base_flange @ X @ T_camera_board
    return np.asarray(corners_m, np.float64) @ T[:3, :3].T + T[:3, 3]


def point_spread_mm(points: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Per board corner: the largest distance (mm) of its base-frame position in one view
    from its mean over every view. ``points``: one (N, 3) array per view."""
    P = np.stack([np.asarray(p, np.float64) for p in points])  # (V, N, 3)
    d = np.linalg.norm(P - P.mean(axis=0), axis=2)
    return np.asarray(d.max(axis=0) * 1e3, np.float64)


def mount_error(X: NDArray[np.float64], X_true: NDArray[np.float64]) -> tuple[float, float]:
    """(translation mm, rotation deg) between a mount and the true one."""
    dt = float(np.linalg.norm(X[:3, 3] - X_true[:3, 3])) * 1e3
    return dt, _angle_deg(X[:3, :3].T @ X_true[:3, :3])


@dataclass(frozen=True)
class FixedCameraResult:
    """A fixed camera's calibration (the board on the flange): ``T_base_camera`` and
    ``T_flange_board``, with the residual of ``T_base_flange_i T_flange_board =
    T_base_camera T_camera_board_i`` over the views (RMS, deg and mm)."""

    method: str
    T_base_camera: NDArray[np.float64]
    T_flange_board: NDArray[np.float64]
    rotation_deg: float
    translation_mm: float


def solve_fixed_camera(
    T_base_flange: Sequence[NDArray[np.float64]],
    T_camera_board: Sequence[NDArray[np.float64]],
) -> tuple[FixedCameraResult, ...]:
    """A fixed camera seeing a board carried by the flange, by
    ``cv2.calibrateRobotWorldHandEye`` (Shah and Li). OpenCV's equation is the eye-in-hand
    one, ``cTw_i = cTg gTb_i bTw``; the eye-to-hand case maps onto it with the board's pose
    in the camera for ``cTw_i``, the flange's pose in the base (``bTg_i``) in the slot of
    ``gTb_i``: its ``cTg`` (gripper2cam) is then ``T_camera_base`` and its ``bTw`` (the
    inverse of its base2world) ``T_flange_board``."""
    import cv2

    if len(T_base_flange) != len(T_camera_board) or len(T_base_flange) < 3:
        raise ConfigError(f"fixed camera: {len(T_base_flange)} views; the solvers need 3")
    Rw = [np.ascontiguousarray(T[:3, :3]) for T in T_camera_board]
    tw = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_camera_board]
    Rb = [np.ascontiguousarray(T[:3, :3]) for T in T_base_flange]
    tb = [np.ascontiguousarray(T[:3, 3].reshape(3, 1)) for T in T_base_flange]
    out = []
    for name, flag in (
        ("shah", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
        ("li", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI),
    ):
        R_fb, t_fb, R_cb, t_cb = cv2.calibrateRobotWorldHandEye(Rw, tw, Rb, tb, method=flag)
        W = np.eye(4)  # OpenCV's base2world, wTb: here T_board_flange
        W[:3, :3], W[:3, 3] = R_fb, np.asarray(t_fb).reshape(3)
        Z = _inv(W)  # T_flange_board
        Xc = np.eye(4)  # T_camera_base
        Xc[:3, :3], Xc[:3, 3] = R_cb, np.asarray(t_cb).reshape(3)
        Y = _inv(Xc)
        rot, tr = [], []
        for F, C in zip(T_base_flange, T_camera_board, strict=True):
            E = _inv(F @ Z) @ (Y @ C)
            rot.append(_angle_deg(E[:3, :3]))
            tr.append(float(np.linalg.norm(E[:3, 3])) * 1e3)
        out.append(
            FixedCameraResult(
                name,
                Y,
                Z,
                float(np.sqrt(np.mean(np.square(rot)))),
                float(np.sqrt(np.mean(np.square(tr)))),
            )
        )
    return tuple(out)
