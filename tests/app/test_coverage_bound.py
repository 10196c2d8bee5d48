"""app/coverage_bound.py: the ceiling of coverage under a bound on the objects' dose, on a
programme whose answer is known by hand and on the tray scene."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import UvdConfig
from app.coverage_bound import candidate_poses, scene_bound, share_bound

pytestmark = pytest.mark.fast


def test_the_programme_of_two_samples_and_one_object_point() -> None:
    # pose 0 doses sample 0 to D in unit time and puts D on the object; pose 1 doses sample 1
    # to D and puts 0.05 D on it. Under 0.1 D: pose 1 for its unit (0.05 D on the object),
    # then pose 0 for at most 0.05: sample 0 gets 0.05 D
    G = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)
    A = np.array([[1.0, 0.05]], np.float32)
    r = share_bound(G, A, 0.1)
    assert r["upper_share"] == pytest.approx((1.0 + 0.05) / 2, abs=1e-4)
    assert r["schedule_share"] == pytest.approx(0.5)  # sample 1 only
    assert r["schedule_object_max"] <= 0.1 + 1e-6
    # with no bound that binds, both samples
    assert share_bound(G, A, 2.0)["upper_share"] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def tray():  # noqa: ANN201  # (drivers' SceneObject list)
    from drivers.sim_camera import hospital_table_scene

    return hospital_table_scene((0.78, 0.0), 0.0, (0.45, 0.55), True)


def test_the_poses_keep_the_lamp_on_rule_and_off_the_objects(tray) -> None:  # noqa: ANN001
    from app.coverage import scene_surface
    from drivers.meshes import TARGET

    surf, _ = scene_surface(tray, 0.01)
    boxes = [(o.vertices.min(0), o.vertices.max(0)) for o in tray if o.label > TARGET]
    T = candidate_poses(surf, boxes, 0.038, 0.0625, 0.04, 0.005, 5.0)
    assert len(T) > 100
    h = T[:, 2, 3] - surf.points[:, 2].max()
    assert np.all(np.abs(h - 0.038) < 0.005)  # within the rule's height tolerance
    facing = np.degrees(np.arccos(np.clip(-T[:, 2, 2], -1, 1)))
    assert facing.max() < 5.0 and facing.min() == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)
    for lo, hi in boxes:  # no disc over an object taller than the disc
        tall = hi[2] >= T[:, 2, 3] - 0.002
        inside = (T[:, 0, 3] >= lo[0]) & (T[:, 0, 3] <= hi[0]) & (T[:, 1, 3] >= lo[1])
        assert not np.any(tall & inside & (T[:, 1, 3] <= hi[1]))


def test_the_ceiling_on_the_tray_bounds_its_own_schedule(tray) -> None:  # noqa: ANN001
    cfg = UvdConfig()
    res = scene_bound(cfg, tray, (0.1, 0.5), step_m=0.04, max_samples=300)
    assert res["samples"] <= 300 and res["poses"] > 100 and res["object_samples"] > 100
    lo, hi = res["bounds"]
    for b in (lo, hi):
        assert 0.0 < b["schedule_share"] <= b["upper_share"] <= 1.0
        assert b["schedule_object_max"] <= b["object_max_fraction"] + 1e-4  # (rounded)
    # a tighter bound on the objects can only lower the ceiling; 0.1 D binds on this tray
    assert lo["upper_share"] <= hi["upper_share"] and lo["upper_share"] < 0.95
    # with the objects gone, every free sample can be dosed
    bare = [o for o in tray if o.label <= 1 or o.label == 9]
    assert scene_bound(cfg, bare, (0.1,), 0.04, 300)["bounds"][0]["upper_share"] == 1.0


def test_the_matrix_rows_sum_to_the_coverage_models_dose() -> None:
    from app.coverage import disc_dose
    from app.coverage_bound import dose_matrix

    rng = np.random.default_rng(1)
    p = np.c_[rng.uniform(0, 0.4, (300, 2)), np.zeros(300)]
    n = np.tile([0.0, 0.0, 1.0], (300, 1))
    T = np.tile(np.eye(4), (200, 1, 1))
    T[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:, :3, 3] = np.c_[rng.uniform(0, 0.4, (200, 2)), np.full(200, 0.038)]
    rows = dose_matrix(p, n, T, 0.0625).astype(np.float64).sum(axis=1)
    assert np.allclose(rows, disc_dose(p, n, T, 0.0625, 1.0, 1.0), rtol=1e-5)
