"""app/coverage.py: the independent dose model against the planner's compiled one, and the
true free surface of a simulated scene."""

from __future__ import annotations

import numpy as np
import pytest

from app.coverage import coverage, disc_dose, disc_dose_numpy, least_lamp_time, scene_surface
from planning.dose import LampModel, dose_map_compiled

pytestmark = pytest.mark.fast

LAMP = LampModel.from_reference(0.125, 4.0, 0.038)


def _down(x: float, y: float, h: float = 0.038) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # z down onto the plane z = 0
    t[:3, 3] = (x, y, h)
    return t


def test_disc_model_agrees_with_the_closed_form_on_a_parallel_plane() -> None:
    rho = np.array([0.0, 0.01, 0.03, 0.06, 0.0625, 0.07, 0.09, 0.12, 0.15, 0.2, 0.29])
    pts = np.stack([rho, np.zeros_like(rho), np.zeros_like(rho)], axis=1)
    n = np.tile([0.0, 0.0, 1.0], (len(rho), 1))
    got = disc_dose(pts, n, _down(0.0, 0.0)[None], LAMP.radius_m, LAMP.radiance, 1.0)
    want = LAMP.parallel(0.038, rho)
    assert np.allclose(got, want, rtol=0.01)
    # past the cut-off nothing
    far = disc_dose(
        np.array([[0.35, 0.0, 0.0]]), n[:1], _down(0, 0)[None], LAMP.radius_m, LAMP.radiance, 1
    )
    assert far[0] == 0.0


def test_compiled_disc_dose_is_the_numpy_sum() -> None:
    # tilted lamps at 10 to 90 mm over points with tilted normals, some behind a lamp, some
    # past the near node set's 0.15 m and past the 0.3 m cut-off
    rng = np.random.default_rng(3)
    poses = np.tile(np.eye(4), (200, 1, 1))
    for k in range(200):
        z = np.array([*rng.normal(0.0, 0.25, 2), -1.0])
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        poses[k, :3, :3] = np.column_stack([x, np.cross(z, x), z])
        poses[k, :3, 3] = (*rng.uniform(0.0, 0.4, 2), rng.uniform(0.01, 0.09))
    pts = np.column_stack(
        [rng.uniform(-0.3, 0.7, 1500), rng.uniform(-0.3, 0.7, 1500), rng.uniform(-0.03, 0.06, 1500)]
    )
    n = rng.normal(0.0, 1.0, (1500, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.1
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    fast = disc_dose(pts, n, poses, LAMP.radius_m, LAMP.radiance, 0.02)
    ref = disc_dose_numpy(pts, n, poses, LAMP.radius_m, LAMP.radiance, 0.02)
    assert (ref > 0).sum() > 1000 and (ref == 0).any()  # lit, and some out of reach
    assert np.allclose(fast, ref, rtol=1e-9, atol=1e-12 * ref.max())
    assert disc_dose(pts[:0], n[:0], poses, LAMP.radius_m, LAMP.radiance, 0.02).shape == (0,)


def test_disc_model_agrees_with_the_planners_compiled_map_over_a_sweep() -> None:
    # a stroke of poses along x, slightly tilted, over a patch of points with tilted normals
    rng = np.random.default_rng(0)
    poses = []
    for x in np.linspace(0.0, 0.3, 40):
        t = _down(x, 0.02 * np.sin(8 * x))
        a = 0.05 * np.sin(5 * x)
        c, s = np.cos(a), np.sin(a)
        t[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ t[:3, :3]
        poses.append(t)
    P = np.array(poses)
    pts = np.column_stack(
        [rng.uniform(-0.05, 0.35, 300), rng.uniform(-0.12, 0.12, 300), np.zeros(300)]
    )
    tilt = rng.normal(0, 0.05, (300, 2))
    n = np.column_stack([tilt, np.ones(300)])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    ours = disc_dose(pts, n, P, LAMP.radius_m, LAMP.radiance, 0.04)
    planner = dose_map_compiled(LAMP, P, 0.04, pts, n)
    big = planner > 0.05 * planner.max()
    assert np.allclose(ours[big], planner[big], rtol=0.02)
    assert abs(ours.sum() / planner.sum() - 1) < 0.01


@pytest.fixture(scope="module")
def tray():  # noqa: ANN201  # (drivers' SceneObject list)
    from drivers.sim_camera import hospital_table_scene

    return hospital_table_scene((0.78, 0.0), 0.0, (0.45, 0.55), True)


def test_scene_surface_is_the_top_minus_the_objects_footprint(tray) -> None:  # noqa: ANN001
    surf, objs = scene_surface(tray, 0.01)
    top = len(surf.points) * surf.area_m2
    assert top == pytest.approx(0.45 * 0.55, rel=0.03)
    free = float(surf.free.sum()) * surf.area_m2
    assert 0.75 * top < free < top  # three objects and 10 mm around each come off
    assert [o.name for o in objs] == ["ear thermometer", "mobile phone", "eyeglasses"]
    # the free samples are at least the margin from every object's footprint; the edge
    # distance of a sample at the tray's border is under a sample spacing
    assert (surf.d_object_m[surf.free] > 0.01).all()
    border = np.abs(surf.points[:, 0] - 0.78) > 0.45 / 2 - 0.006
    assert (surf.d_edge_m[border] <= 0.01).all()
    assert np.allclose(surf.points[:, 2], 0.0, atol=1e-6)
    m2 = scene_surface(tray, 0.05)[0]
    assert m2.free.sum() < surf.free.sum()


def test_coverage_of_a_uniform_field_and_the_bound(tray) -> None:  # noqa: ANN001
    surf, objs = scene_surface(tray, 0.01)
    # a lamp held over the middle of the tray long enough to dose the spot under it
    t = _down(0.78, 0.0)
    seconds = 10.0 / LAMP.on_axis(0.038).item() * 1.05
    cov = coverage(surf, objs, t[None], seconds, LAMP, 10.0, seconds, 2 * seconds)
    assert 0 < cov["dosed_share"] < 0.2
    assert cov["execute_over_lamp_on"] == pytest.approx(2.0)
    # lamp on over the bound of the area dosed: D A / P
    bound = 10.0 * cov["dosed_area_m2"] / LAMP.power_on_plane
    # (dosed_area_m2 is rounded to 0.1 dm^2: a few percent of this small spot)
    assert cov["lamp_on_over_bound"] == pytest.approx(seconds / bound, rel=0.05)
    assert {o["name"] for o in cov["objects"]} == {"ear thermometer", "mobile phone", "eyeglasses"}
    assert all(0 <= o["mean_fraction"] <= o["max_fraction"] for o in cov["objects"])


def test_least_lamp_time_is_a_dwell_over_one_sample_and_above_the_bound_over_a_patch() -> None:
    # one sample, the lamp free to rest anywhere on a grid through it: right above it, for D
    # over the irradiance on the disc's axis
    grid = np.stack(np.meshgrid(*2 * [np.arange(-0.1, 0.1001, 0.01)]), -1).reshape(-1, 2)
    one = least_lamp_time(np.zeros((1, 2)), grid, LAMP, 0.038, 10.0)
    assert one is not None and np.isclose(one, 10.0 / float(LAMP.on_axis(0.038)), rtol=1e-6)
    # a 0.1 m square: more than the bound D A / P (part of the light falls outside it), no
    # more than one dwell over its centre (a candidate) that doses its corners
    sq = np.stack(np.meshgrid(*2 * [np.arange(0.005, 0.1, 0.01)]), -1).reshape(-1, 2)
    cand = np.stack(np.meshgrid(*2 * [np.arange(-0.05, 0.1501, 0.025)]), -1).reshape(-1, 2)
    t = least_lamp_time(sq, cand, LAMP, 0.038, 10.0)
    bound = 10.0 * 0.01 / LAMP.power_on_plane
    centre = 10.0 / float(LAMP.parallel(0.038, np.linalg.norm(sq - 0.05, axis=1)).min())
    assert t is not None and bound < t <= centre * (1 + 1e-9)
    # nobody reaches a sample 1 m away
    assert least_lamp_time(np.array([[1.0, 1.0]]), grid, LAMP, 0.038, 10.0) is None


def test_eval_targets_cases_frame_each_target_with_its_objects() -> None:
    from app.config import load_config
    from app.coverage import TARGET_OBJECTS, target_case
    from drivers.meshes import TARGET
    from drivers.sim_scenes import TARGETS

    base = load_config(None)
    for name, build in TARGETS.items():
        cfg, scene = target_case(base, name)
        t = build()
        assert cfg.run.prompt == t.prompt
        assert np.allclose(cfg.run.capture.look_at_m, t.look_at)
        assert cfg.run.capture.look_from_m[2] > t.look_at[2]  # from above
        assert sum(o.label == TARGET for o in scene) >= 1
        assert len(scene) == len(t.parts) + TARGET_OBJECTS
        surf, objs = scene_surface(scene, 0.01)  # the true top and its objects exist
        assert surf.free.any() and len(objs) == TARGET_OBJECTS
