"""The simulated ChArUco board and its detection (perception.charuco, drivers.meshes), and
the checks that turn unusable views into one-line errors (app.calibrate.usable / solve)."""

from __future__ import annotations

import numpy as np
import pytest

from app.calibrate import View, solve, usable
from app.config import UvdConfig
from drivers.meshes import charuco_board
from drivers.sim_camera import SimulatedCamera, hospital_table_scene
from perception.charuco import BoardSpec, Detection, detect, guess_dictionary
from planning.handeye import Viewpoint
from uvd.errors import ConfigError
from uvd.frame import RgbdFrame
from uvd.geometry import look_at

pytestmark = pytest.mark.fast

SPEC = BoardSpec(9, 6, 0.03, 0.022, "DICT_5X5_100")


def _camera(
    dictionary: str = "DICT_5X5_100", noise: bool = True
) -> tuple[SimulatedCamera, np.ndarray]:
    b = charuco_board((9, 6), 0.03, 0.022, dictionary, False, (0.8, 0.0, 0.0), 0.1)
    cam = SimulatedCamera(scene=[*hospital_table_scene(objects=False), b], noise=noise, seed=1)
    assert b.image_pose is not None
    return cam, b.image_pose


@pytest.mark.parametrize(("eye", "roll"), [((0.62, 0.1, 0.42), 0.3), ((0.95, -0.2, 0.38), -0.5)])
def test_the_rendered_board_is_detected_where_it_lies(
    eye: tuple[float, float, float], roll: float
) -> None:
    cam, T_base_board = _camera()
    T = look_at(eye, (0.8, 0.0, 0.0), roll)
    f = cam.capture(T)
    d = detect(f.color, f.intrinsics, SPEC)
    assert d.ok, d.reason
    assert len(d.ids) >= 30 and d.reprojection_px < 0.3
    assert d.T_camera_board is not None
    truth = np.linalg.inv(T) @ T_base_board
    assert np.linalg.norm(d.T_camera_board[:3, 3] - truth[:3, 3]) < 1e-3
    R = d.T_camera_board[:3, :3].T @ truth[:3, :3]
    assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.2


def test_a_view_away_from_the_board_says_so() -> None:
    cam, _ = _camera()
    f = cam.capture(look_at((0.8, 0.47, 0.4), (0.8, 0.47, 0.0)))  # the table beside it
    d = detect(f.color, f.intrinsics, SPEC)
    assert not d.ok and d.reason == "no board seen"


def test_too_few_corners_and_a_large_reprojection_leave_a_view_out() -> None:
    cam, _ = _camera()
    f = cam.capture(look_at((0.62, 0.1, 0.42), (0.8, 0.0, 0.0), 0.3))
    few = detect(f.color, f.intrinsics, SPEC, min_corners=1000)
    assert not few.ok and "under 1000" in few.reason
    tight = detect(f.color, f.intrinsics, SPEC, max_reprojection_px=1e-6)
    assert not tight.ok and "reprojection" in tight.reason


def _view(name: str, frame: RgbdFrame, d: Detection, T_bf: np.ndarray) -> View:
    return View(name, Viewpoint((0, 0, 0.5), (0, 0, 0), 0.0), np.zeros(6), T_bf, frame, d, 0.0)


def test_a_wrong_dictionary_is_named() -> None:
    cam, _ = _camera("DICT_4X4_50")
    f = cam.capture(look_at((0.62, 0.1, 0.42), (0.8, 0.0, 0.0), 0.3))
    d = detect(f.color, f.intrinsics, SPEC)
    assert d.markers == 0
    assert guess_dictionary(f.color, SPEC) == "DICT_4X4_50"
    with pytest.raises(ConfigError, match=r"dictionary: DICT_5X5_100 .* is DICT_4X4_50"):
        usable(UvdConfig(), [_view(f"view_{i}", f, d, np.eye(4)) for i in range(6)])


def test_fewer_than_five_usable_views_and_too_little_rotation_are_errors() -> None:
    cam, _ = _camera(noise=False)
    f = cam.capture(look_at((0.62, 0.1, 0.42), (0.8, 0.0, 0.0), 0.3))
    d = detect(f.color, f.intrinsics, SPEC)
    none = Detection(d.ids[:0], d.image_points[:0], 0, None, float("nan"), "no board seen")
    four = [_view(f"v{i}", f, d, np.eye(4)) for i in range(4)]
    blind = [_view(f"b{i}", f, none, np.eye(4)) for i in range(3)]
    with pytest.raises(ConfigError, match=r"4 usable views of 7 .*b0: no board seen"):
        usable(UvdConfig(), four + blind)
    # eight usable views, every one with the flange in the same orientation
    same = []
    for i in range(8):
        T = np.eye(4)
        T[:3, 3] = (0.5 + 0.01 * i, 0.0, 0.5)
        same.append(_view(f"s{i}", f, d, T))
    with pytest.raises(ConfigError, match=r"span 0\.0 deg about their second axis.* at least 10"):
        solve(UvdConfig(), same)
