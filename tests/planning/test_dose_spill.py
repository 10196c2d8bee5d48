"""planning.dose_lp with a spill bound: the objects' dose is a constraint, the target's
coverage yields where they conflict, and the samples it yields on are reported."""

from __future__ import annotations

import numpy as np
import pytest

from planning.dose import LampModel, dose_map_compiled
from planning.dose_lp import lp_time_scales

pytestmark = pytest.mark.fast

LAMP = LampModel.from_reference(0.125, 4.0, 0.038)


def _stroke(n: int = 60) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    poses[:, 0, 3] = np.linspace(0.0, 0.6, n)
    poses[:, 2, 3] = 0.038
    return poses


def _solve(  # noqa: ANN202
    spill: tuple[np.ndarray, np.ndarray, float] | None, lamp_off: bool = False, w_lo: float = 0.02
):
    poses = _stroke()
    n = len(poses)
    x = np.arange(0.02, 0.58, 0.01)
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    g = np.arange(n, dtype=np.int64)
    res = lp_time_scales(
        pts, nrm, poses, np.full(n, 0.1), g, g, np.zeros(n), n,
        np.full(n, w_lo), np.full(n, 50.0), LAMP.radius_m, LAMP.radiance, 10.0, spill, lamp_off,
    )  # fmt: skip
    assert res is not None
    return res, poses, pts, nrm


def test_the_bound_holds_and_coverage_yields_near_the_object() -> None:
    obj = np.array([[0.3, 0.09, 0.0], [0.32, 0.09, 0.0]])
    onrm = np.tile([0.0, 0.0, 1.0], (2, 1))
    free, poses, pts, nrm = _solve(None)
    free_obj = dose_map_compiled(LAMP, poses, 0.1 * free.scale, obj, onrm)
    bound = 0.5 * float(free_obj.max())  # half of what the unbounded plan gives it
    res, *_ = _solve((obj, onrm, bound))
    assert res.yielded is not None and res.spill_rows == 2 and res.spill_over_at_cap == 0
    got_obj = dose_map_compiled(LAMP, poses, 0.1 * res.scale, obj, onrm)
    # the programme's matrix leaves out contributions past 0.15 m (a few per cent)
    assert got_obj.max() <= bound * 1.05
    # samples under D: the ones next to the object among them, and every one is reported
    # as yielded (the stroke's ends too: a sample dearer than SLACK_PRICE times its share)
    dose = dose_map_compiled(LAMP, poses, 0.1 * res.scale, pts, nrm)
    short = dose < 10.0 * 0.97
    assert short[np.abs(pts[:, 0] - 0.31) < 0.02].all()
    assert np.array_equal(short & res.yielded, short)
    # the unbounded programme doses the samples (it constrains every other one: the
    # planner's correction loop tops up the rest)
    assert free.yielded is None
    free_dose = dose_map_compiled(LAMP, poses, 0.1 * free.scale, pts, nrm)
    assert (free_dose >= 10.0 * 0.97).mean() >= 0.95
    assert (free_dose >= 10.0 * 0.97).mean() > (dose >= 10.0 * 0.97).mean()


def test_the_lamp_switches_off_where_the_cap_alone_cannot_hold_the_bound() -> None:
    from planning.dose_lp import ON_SHARE_MIN

    obj = np.array([[0.3, 0.04, 0.0], [0.31, 0.04, 0.0]])  # beside the stroke: under the disc
    onrm = np.tile([0.0, 0.0, 1.0], (2, 1))
    bound = 1.0  # 0.1 of D = 10
    # the reference pace is the cap's (0.1 s per 10 mm pose: 0.1 m/s)
    capped, poses, pts, nrm = _solve((obj, onrm, bound), w_lo=1.0)
    assert capped.on_fraction is None and capped.spill_over_at_cap == 2
    at_cap = dose_map_compiled(LAMP, poses, 0.1 * capped.scale, obj, onrm)
    assert at_cap.min() > bound  # the lamp on throughout: over the bound even at the cap
    res, *_ = _solve((obj, onrm, bound), lamp_off=True, w_lo=1.0)
    assert res.on_fraction is not None
    on = res.on_fraction >= ON_SHARE_MIN
    assert not on.all() and on.any()
    dt = 0.1 * res.scale * on  # the lamp-off groups give no dose
    got = dose_map_compiled(LAMP, poses, dt, obj, onrm)
    assert got.max() <= bound * 1.05  # the matrix leaves out contributions past 0.3 m
    off_x = poses[~on, 0, 3]
    assert np.abs(off_x - 0.305).min() < 0.03  # off over the object
    dose = dose_map_compiled(LAMP, poses, dt, pts, nrm)
    # away from it and from the stroke's ends (dosed from one side only), the stroke doses
    far = (np.abs(pts[:, 0] - 0.305) > 0.2) & (pts[:, 0] > 0.05) & (pts[:, 0] < 0.55)
    assert (dose[far] >= 10.0 * 0.97).all(), dose[far]
    assert res.yielded is not None and res.yielded[np.abs(pts[:, 0] - 0.305) < 0.02].all()


def test_required_margin_asks_the_dose_up_to_the_objects_not_the_buffer() -> None:
    import dataclasses

    from planning.config import PlanningConfig
    from planning.planner import DoseTimingConfig, Waypoint, _reachable
    from planning.waypoints import lamp_targets

    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.086, 0.0, 0.0], [0.3, 0.0, 0.0]])
    nrm = np.tile([0.0, 0.0, 1.0], (1, 1))
    targets = lamp_targets(pts[:1], nrm, 0.038)
    wps = [Waypoint(targets[0], np.zeros(6), np.eye(4), 0)]
    keep_out = np.array([[0.1, 0.0, 0.0]])  # an object 100 mm from the cleaning point
    dc = DoseTimingConfig.from_planning(PlanningConfig(), 0.07, np.ones(6), np.ones(6), 0.07)
    paper = _reachable(pts, wps, keep_out, dc)
    assert paper.tolist() == [True, False, False, False]  # the buffer's 70 mm and 35 mm spacing
    new = _reachable(pts, wps, keep_out, dataclasses.replace(dc, required_margin_m=0.01))
    # up to 10 mm from the object, within the lamp's radius (62.5 mm) of the cleaning point
    assert new.tolist() == [True, True, False, False]
