"""The lamp model against closed forms; dose accumulation; dose-constrained timing."""

from __future__ import annotations

import numpy as np
import pytest

from planning.config import BoxObstacle, DoseConfig, PlanningConfig
from planning.dose import LampModel, dose_map, sweep_speed
from planning.planner import plan

pytestmark = pytest.mark.fast

LAMP = LampModel.from_reference(0.125, 4.0, 0.038)


def facing_down(x: float, y: float, z: float, tilt_rad: float = 0.0) -> np.ndarray:
    """A lamp pose at (x, y, z) shining down (-z), tilted about y."""
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    pose = np.eye(4)
    pose[:3, :3] = np.array(
        [[c, 0, -s], [0, -1, 0], [-s, 0, -c]]
    )  # columns: x, y, z (z down, tilted)
    pose[:3, 3] = (x, y, z)
    return pose


UP = np.array([[0.0, 0.0, 1.0]])


@pytest.mark.parametrize("h", [0.025, 0.038, 0.05, 0.3, 1.0])
def test_on_axis_matches_the_lambertian_disc_closed_form(h: float) -> None:
    e = LAMP.irradiance(np.zeros((1, 3)), UP, facing_down(0, 0, h))[0]
    assert e == pytest.approx(float(LAMP.on_axis(h)), rel=5e-3)
    assert LAMP.on_axis(0.038) == pytest.approx(4.0)  # the reference it was built from
    # at 1 to 2 inches a point source (inverse square) is badly wrong: 3.7x at 38 mm
    point_source = LAMP.radiance * np.pi * LAMP.radius_m**2 / 0.038**2
    assert point_source / LAMP.on_axis(0.038) > 3.0


@pytest.mark.parametrize("rho, tilt_deg", [(0.3, 0.0), (0.8, 0.0), (0.5, 30.0)])
def test_far_point_is_inverse_square_with_both_cosines(rho: float, tilt_deg: float) -> None:
    h = 1.5
    pose = facing_down(0, 0, h, np.radians(tilt_deg))
    p = np.array([[rho, 0.0, 0.0]])
    w = p[0] - pose[:3, 3]
    d = np.linalg.norm(w)
    cos_s = w @ pose[:3, 2] / d
    cos_r = -w @ UP[0] / d
    expected = LAMP.radiance * np.pi * LAMP.radius_m**2 * cos_s * cos_r / d**2
    assert LAMP.irradiance(p, UP, pose)[0] == pytest.approx(expected, rel=5e-3)


@pytest.mark.parametrize(
    "h, rho, tilt_deg",
    [
        (0.038, 0.0, 0),
        (0.038, 0.05, 0),
        (0.025, 0.09, 0),
        (0.038, 0.05, 10),
        (0.05, 0.03, 20),
        (0.2, 0.15, 15),
    ],
)
def test_closed_form_light_vector_equals_the_quadrature(
    h: float, rho: float, tilt_deg: float
) -> None:
    t = np.radians(tilt_deg)
    n = np.array([[np.sin(t), 0.0, np.cos(t)]])  # a tilted surface
    p = np.array([[rho, 0.0, 0.0]])
    pose = facing_down(0, 0, h)
    quad = LAMP.irradiance(p, n, pose)[0]
    fast = LAMP.irradiance_fast(p, n, pose[None])[0, 0]
    assert fast == pytest.approx(quad, rel=2e-3, abs=1e-6)


@pytest.mark.parametrize("h, rho", [(0.038, 0.0), (0.038, 0.05), (0.025, 0.09)])
def test_parallel_plane_closed_form_equals_the_quadrature(h: float, rho: float) -> None:
    """The lamp facing a parallel surface (no tilt): the plane's own closed form."""
    quad = LAMP.irradiance(np.array([[rho, 0.0, 0.0]]), UP, facing_down(0, 0, h))[0]
    assert float(LAMP.parallel(h, rho)) == pytest.approx(quad, rel=2e-3)


def test_all_power_lands_on_the_plane_it_faces() -> None:
    rho = np.linspace(0, 3.0, 300001)
    on_plane = np.trapezoid(2 * np.pi * rho * LAMP.parallel(0.038, rho), rho)
    assert on_plane == pytest.approx(LAMP.power_on_plane, rel=0.01)


def test_dwell_dose_is_irradiance_times_time_and_doses_add() -> None:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.1, 0.1, (200, 2)), np.zeros(200)])
    nrm = np.tile(UP, (200, 1))
    pose = facing_down(0.0, 0.0, 0.038)
    e = LAMP.irradiance_fast(pts, nrm, pose[None])[0]
    assert np.allclose(dose_map(LAMP, pose[None], 2.5, pts, nrm), 2.5 * e)
    poses = np.stack([facing_down(x, 0.01 * x, 0.038) for x in np.linspace(-0.1, 0.1, 41)])
    whole = dose_map(LAMP, poses, 0.02, pts, nrm)
    parts = dose_map(LAMP, poses[:17], 0.02, pts, nrm) + dose_map(LAMP, poses[17:], 0.02, pts, nrm)
    assert np.allclose(whole, parts)
    assert np.allclose(whole, sum(dose_map(LAMP, p[None], 0.02, pts, nrm) for p in poses))


def test_parallel_passes_at_the_sweep_speed_give_the_dose_between_them() -> None:
    spacing, D = 0.07, 10.0
    v = sweep_speed(LAMP, 0.038, spacing, D)
    dt = 0.005
    xs = np.arange(-0.6, 0.6, v * dt)
    poses = np.stack([facing_down(x, k * spacing, 0.038) for k in range(-6, 7) for x in xs])
    probe = np.column_stack([np.zeros(8), np.linspace(0, spacing / 2, 8), np.zeros(8)])
    d = dose_map(LAMP, poses, dt, probe, np.tile(UP, (8, 1)))
    assert d.min() == pytest.approx(D, rel=0.02)
    assert d.min() >= D * 0.99


def small_table() -> tuple[np.ndarray, BoxObstacle]:
    """Cleaning points 70 mm apart on a 0.3 m x 0.2 m patch of a small table, and the table."""
    xs = np.arange(0.665, 0.95, 0.07)
    ys = np.arange(-0.105, 0.11, 0.07)
    x, y = np.meshgrid(xs, ys)
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    return pts, BoxObstacle(name="table", size_m=(0.4, 0.4, 0.05), center_m=(0.8, 0.0, -0.026))


def test_plan_delivers_the_dose_on_a_small_table() -> None:
    pts, table = small_table()
    cfg = PlanningConfig(obstacles=(table,), ordering="zigzag")
    p = plan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), cfg)
    s = p.dose.summary()
    assert s["covered_fraction"] >= 0.99
    assert s["lamp_on_s"] >= s["lower_bound_s"] > 0
    assert s["target_area_m2"] == pytest.approx(len(pts) * 0.07**2, rel=0.05)
    assert s["nontarget_max_mJ_cm2"] == 0.0
    # a stronger lamp gets there faster; without the dose model the speed cap alone times it
    strong = plan(
        pts,
        np.tile([0.0, 0.0, 1.0], (len(pts), 1)),
        cfg.model_copy(update={"dose": DoseConfig(irradiance_mW_cm2=8.0)}),
    )
    assert strong.dose.lamp_on_s < 0.8 * p.dose.lamp_on_s and strong.dose.covered_fraction >= 0.99
    off = plan(
        pts,
        np.tile([0.0, 0.0, 1.0], (len(pts), 1)),
        cfg.model_copy(update={"dose": DoseConfig(enabled=False)}),
    )
    assert off.dose is None
    # (the stop-and-go baselines with the same dose goal: tests/planning/test_stop_and_go.py)


def test_the_compiled_dose_map_equals_the_numpy_one() -> None:
    from planning.dose import dose_map_compiled

    lamp = LampModel.from_reference(0.125, 4.0, 0.038)
    rng = np.random.default_rng(0)
    # samples on a tilted, wavy patch; lamp poses along a meandering pass above it, some
    # tilted, some facing away (no dose), some beyond the cut-off
    xy = rng.uniform(-0.4, 0.4, (3000, 2))
    pts = np.c_[xy, 0.02 * np.sin(6 * xy[:, 0])]
    nrm = np.c_[-0.12 * np.cos(6 * xy[:, 0]), np.zeros(len(xy)), np.ones(len(xy))]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    poses = []
    for k in range(400):
        t = k / 400
        pose = np.eye(4)
        tilt = np.radians(rng.uniform(-20, 20)) if k % 50 else np.pi  # every 50th faces up, away
        pose[:3, :3] = [
            [1, 0, 0],
            [0, np.cos(tilt + np.pi), -np.sin(tilt + np.pi)],
            [0, np.sin(tilt + np.pi), np.cos(tilt + np.pi)],
        ]
        pose[:3, 3] = [0.6 * np.sin(2 * np.pi * t), -0.45 + 0.9 * t, 0.038 + 0.02 * rng.random()]
        poses.append(pose)
    poses = np.array(poses)
    assert (poses[:, 2, 2] < 0).sum() > 300  # most emit downward, toward the patch
    dt = rng.uniform(0.02, 0.06, len(poses))
    ref = dose_map(lamp, poses, dt, pts, nrm)
    got = dose_map_compiled(lamp, poses, dt, pts, nrm)
    assert (ref > 0).sum() > 1000
    # the numpy map computes in float32: a pose right at the cut-off may fall either side
    err = np.abs(got - ref) / np.maximum(ref, 1e-3 * ref.max())
    assert err.max() < 1e-3 and (err < 2e-4).mean() > 0.995
    assert dose_map_compiled(lamp, poses[:0], dt[:0], pts, nrm).tolist() == [0.0] * len(pts)


def test_the_dose_matrix_splits_the_dose_map_by_group() -> None:
    from planning.dose_kernel import dose_from_poses, dose_matrix

    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.3, 0.3, (800, 2))
    pts = np.c_[xy, np.zeros(len(xy))]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    n = 300
    c = np.c_[np.linspace(-0.3, 0.3, n), 0.1 * np.sin(np.linspace(0, 6, n)), np.full(n, 0.038)]
    ez = np.tile([0.0, 0.0, -1.0], (n, 1))
    ez[::37] = [0.0, 0.0, 1.0]  # some face away
    dt = rng.uniform(0.02, 0.05, n)
    g0 = np.sort(rng.integers(0, 40, n))
    g1 = np.minimum(g0 + 1, 39)
    f = rng.uniform(0, 1, n)
    args = (0.0625, np.pi * LAMP.radiance, 0.15)
    cols, vals, lost = dose_matrix(pts, nrm, c, ez, dt, g0, g1, f, *args, 64)
    assert lost == 0 and (cols >= -1).all()
    # every row sums to the dose map; each group's column is the map of its share of the poses
    assert np.allclose(
        vals.sum(axis=1), dose_from_poses(pts, nrm, c, ez, dt, *args), rtol=1e-12, atol=1e-12
    )
    for g in (0, 7, 39):
        share = dt * ((1 - f) * (g0 == g) + f * (g1 == g))
        col = np.where(cols == g, vals, 0.0).sum(axis=1)
        assert np.allclose(
            col, dose_from_poses(pts, nrm, c, ez, share, *args), rtol=1e-12, atol=1e-12
        )
    # too few columns: the dose is under-stated, never over
    cols2, vals2, lost2 = dose_matrix(pts, nrm, c, ez, dt, g0, g1, f, *args, 3)
    assert lost2 > 0 and (vals2.sum(axis=1) <= vals.sum(axis=1) + 1e-12).all()


def test_knot_share_places_configurations_between_their_knots() -> None:
    from planning.planner import knot_share

    qs = np.cumsum(
        np.r_[np.zeros((1, 6)), np.random.default_rng(2).uniform(0.01, 0.05, (9, 6))], axis=0
    )
    k = np.array([0, 3, 3, 8, 8])
    f = np.array([0.0, 0.25, 0.9, 0.5, 1.0])
    q = qs[k] + f[:, None] * (qs[k + 1] - qs[k])
    k0, k1, got = knot_share(qs, q)
    # each point is found on its segment (an end of one is the start of the next: the same place)
    at = qs[k0] + got[:, None] * (qs[k1] - qs[k0])
    assert np.allclose(at, q, atol=1e-12) and (k1 == k0 + 1).all()
    k0, k1, got = knot_share(qs, qs[[-1]] + 0.001)  # past the end: the last segment's end
    assert k1[0] == len(qs) - 1 and got[0] == pytest.approx(1.0)


def test_the_linear_programme_doses_with_less_lamp_time_than_the_iterative_loop() -> None:
    pts, table = small_table()
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    runs = {}
    for solver in ("lp", "iterative"):
        cfg = PlanningConfig(
            obstacles=(table,), ordering="zigzag", dose=DoseConfig(speed_solver=solver)
        )
        runs[solver] = plan(pts, nrm, cfg).dose
    lp, it = runs["lp"], runs["iterative"]
    assert lp.solver == "lp" and it.solver == "iterative" and lp.lp_ms > 0
    assert lp.covered_fraction >= max(0.99, it.covered_fraction - 0.005)
    assert lp.lamp_on_s <= 1.01 * it.lamp_on_s
    assert lp.lamp_on_s >= lp.lower_bound_s
