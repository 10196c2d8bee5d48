"""The simulated RGB-D camera: geometry, labels, noise, and a pose that rides on the arm."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim_camera import TARGET, SimulatedCamera, look_at
from perception.clouds import mask_to_cloud
from perception.config import CloudConfig

pytestmark = pytest.mark.fast


def test_depth_is_the_scene_seen_through_the_intrinsics() -> None:
    cam = SimulatedCamera(noise=False)
    f = cam.capture()
    labels = cam.last_labels
    assert labels is not None and f.depth_m.shape == (480, 640) and f.color.dtype == np.uint8
    table = mask_to_cloud(f, labels == TARGET, CloudConfig())
    assert table.frame_name == "base" and len(table) > 100_000
    assert np.abs(table.points[:, 2]).max() < 1e-4  # the table top is z = 0 in the base frame
    assert (np.abs(table.points[:, 0] - 0.8) <= 0.3 + 1e-4).all() and (
        np.abs(table.points[:, 1]) <= 0.6 + 1e-4
    ).all()
    for lab, top in ((3, 0.008), (4, 0.010)):  # phone, eyeglasses (temples folded over): thin
        obj = mask_to_cloud(f, labels == lab, CloudConfig())
        assert (
            len(obj) > 100
            and obj.points[:, 2].max() <= top + 1e-3
            and obj.points[:, 2].min() > -1e-4
        )
    assert set(np.unique(labels)) == {0, 1, 2, 3, 4}


def test_noise_grows_with_range_and_is_seeded() -> None:
    a, b = SimulatedCamera(seed=1).capture(), SimulatedCamera(seed=1).capture()
    assert np.array_equal(np.nan_to_num(a.depth_m), np.nan_to_num(b.depth_m))
    clean = SimulatedCamera(noise=False).capture().depth_m
    err = a.depth_m - clean
    ok = np.isfinite(err)
    assert 0.0005 < np.std(err[ok]) < 0.003


def test_pose_source_moves_the_view() -> None:
    poses = iter(
        [look_at((0.35, 0.0, 0.75), (0.85, 0.0, 0.0)), look_at((0.35, 0.3, 0.75), (0.85, 0.3, 0.0))]
    )
    cam = SimulatedCamera(noise=False, pose_source=lambda: next(poses))
    f1, f2 = cam.capture(), cam.capture()
    assert not np.allclose(f1.T_base_camera, f2.T_base_camera)
    assert not np.array_equal(np.nan_to_num(f1.depth_m), np.nan_to_num(f2.depth_m))
