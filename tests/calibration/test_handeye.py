"""The hand-eye solvers and the checks of their input (planning.handeye), on synthetic
poses: a known mount is recovered exactly without noise and to the noise with it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planning.handeye import (
    METHODS,
    board_points_base,
    mount_error,
    point_spread_mm,
    rotation_spread_deg,
    solve_hand_eye,
    viewpoint_candidates,
)

pytestmark = pytest.mark.fast


def _pose(rvec: list[float], t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64))[0]
    T[:3, 3] = t
    return T


#: a mount 3 mm and about 1.5 degrees off the nominal one
X_TRUE = _pose([0.011, 0.021, -0.011], [0.002, -0.087, 0.031])
#: the board lying face up on the table (board z into the table)
T_BASE_BOARD = _pose([np.pi, 0.0, 0.05], [0.81, -0.01, 0.003])


def _views(
    n: int, rng: np.random.Generator | None = None, sigma_rad: float = 0.0, sigma_m: float = 0.0
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Flange poses putting the camera at the automatic viewpoints, and the board as the
    camera would see it (plus noise on the board pose when a generator is given)."""
    flange, board = [], []
    for vp in viewpoint_candidates((0.8, 0.0, 0.0), n):
        T_bc = vp.T_base_camera()
        flange.append(T_bc @ np.linalg.inv(X_TRUE))
        C = np.linalg.inv(T_bc) @ T_BASE_BOARD
        if rng is not None:
            C = C @ _pose(list(rng.normal(0, sigma_rad, 3)), list(rng.normal(0, sigma_m, 3)))
        board.append(C)
    return flange, board


def test_every_method_recovers_a_known_mount_exactly_without_noise() -> None:
    F, C = _views(12)
    res = solve_hand_eye(F, C)
    assert [m.method for m in res.methods] == list(METHODS)
    for m in res.methods:
        mm, deg = mount_error(m.T_flange_camera, X_TRUE)
        assert mm < 1e-6 and deg < 1e-4, m.method
        assert m.translation_mm < 1e-6 and m.rotation_deg < 1e-4


def test_noisy_board_poses_give_the_mount_to_the_noise_and_the_best_has_least_score() -> None:
    rng = np.random.default_rng(3)
    # PnP-like noise: 0.02 deg and 0.1 mm per view
    F, C = _views(15, rng, np.radians(0.02), 1e-4)
    res = solve_hand_eye(F, C)
    mm, deg = mount_error(res.best.T_flange_camera, X_TRUE)
    assert mm < 0.5 and deg < 0.05
    assert res.best.score_mm == min(m.score_mm for m in res.methods)
    assert res.best.translation_mm > 0.0  # the residual sees the noise


def test_the_board_seen_through_the_true_mount_stays_put_and_a_wrong_mount_spreads() -> None:
    F, C = _views(6)
    corners = np.array([[0.03, 0.03, 0.0], [0.24, 0.15, 0.0]])
    good = [board_points_base(f, X_TRUE, c, corners) for f, c in zip(F, C, strict=True)]
    assert point_spread_mm(good).max() < 1e-6
    bad_X = X_TRUE @ _pose([0.0, 0.0, np.radians(1.0)], [0.0, 0.0, 0.0])
    bad = [board_points_base(f, bad_X, c, corners) for f, c in zip(F, C, strict=True)]
    assert point_spread_mm(bad).max() > 2.0


def test_rotation_spread_sees_views_turned_about_one_axis_only() -> None:
    F, _ = _views(10)
    assert rotation_spread_deg(F)[1] > 20.0  # the automatic viewpoints: several axes
    about_z = [_pose([0.0, 0.0, a], [0.5, 0.0, 0.5]) for a in np.linspace(0.0, 0.6, 8)]
    s = rotation_spread_deg(about_z)
    assert s[0] == pytest.approx(np.degrees(0.6), rel=1e-6)
    assert s[1] < 1e-6


def test_viewpoints_are_spread_and_deterministic() -> None:
    a = viewpoint_candidates((0.8, 0.0, 0.0), 15)
    assert a == viewpoint_candidates((0.8, 0.0, 0.0), 15)
    d = np.array([np.linalg.norm(np.subtract(v.eye, v.target)) for v in a])
    assert d.min() >= 0.33 - 1e-9 and d.max() <= 0.52 + 1e-9
    assert d.max() - d.min() > 0.1
    rolls = np.degrees([v.roll_rad for v in a])
    assert rolls.min() < -20.0 and rolls.max() > 20.0


def test_a_fixed_camera_and_the_board_on_the_flange_are_recovered() -> None:
    from planning.handeye import solve_fixed_camera

    T_base_camera = _pose([2.2, 0.1, -0.2], [0.9, 0.6, 0.8])
    T_flange_board = _pose([0.05, -0.02, 0.3], [0.01, 0.02, 0.05])
    rng = np.random.default_rng(5)
    F, C = [], []
    for _ in range(12):
        f = _pose(
            list(rng.normal(0, 0.4, 3) + [np.pi, 0, 0]), list(rng.normal([0.6, 0.2, 0.5], 0.1))
        )
        F.append(f)
        C.append(np.linalg.inv(T_base_camera) @ f @ T_flange_board)
    for r in solve_fixed_camera(F, C):
        assert mount_error(r.T_base_camera, T_base_camera)[0] < 1e-6, r.method
        assert mount_error(r.T_base_camera, T_base_camera)[1] < 1e-4
        assert mount_error(r.T_flange_board, T_flange_board)[0] < 1e-6
        assert r.translation_mm < 1e-6
