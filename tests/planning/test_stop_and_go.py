"""The stop-and-go baseline: dwells per waypoint by linear programming, against one dwell."""

from __future__ import annotations

import numpy as np
import pytest

from planning.config import BoxObstacle, DoseConfig, PlanningConfig
from planning.dose import dose_map, dose_map_compiled
from planning.planner import Plan, plan
from planning.stop_and_go import (
    dosed_samples,
    hops_s,
    lamp_of,
    rest_poses,
    stop_and_go_lp,
    stop_and_go_uniform,
)
from uvd.errors import PlanningError

pytestmark = pytest.mark.fast

TABLE = BoxObstacle(name="table", size_m=(0.4, 0.4, 0.05), center_m=(0.8, 0.0, -0.026))
CFG = PlanningConfig(obstacles=(TABLE,), ordering="zigzag")


def _points() -> np.ndarray:
    """Cleaning points 70 mm apart on a 0.3 m x 0.2 m patch of the table."""
    x, y = np.meshgrid(np.arange(0.665, 0.95, 0.07), np.arange(-0.105, 0.11, 0.07))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


@pytest.fixture(scope="module")
def small_plan() -> Plan:
    pts = _points()
    return plan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), CFG)


def _dose(p: Plan, dwell: np.ndarray) -> np.ndarray:
    """The dose of the rests, by the numpy dose map (not the compiled one the module uses)."""
    pts, nrm = dosed_samples(p, CFG)
    return dose_map(lamp_of(CFG), rest_poses(p), dwell, pts, nrm)


def test_the_lp_dwells_dose_every_sample_the_plan_doses(small_plan: Plan) -> None:
    sg = stop_and_go_lp(small_plan, CFG)
    d_req = CFG.dose.required_mJ_cm2
    assert sg.samples_left_out == 0 and sg.samples == len(dosed_samples(small_plan, CFG)[0])
    assert sg.samples > 100 and sg.dwell_s.shape == (len(small_plan.waypoints),)
    assert (sg.dwell_s >= 0).all()
    # float32 closed form in the numpy map: a relative hair
    assert _dose(small_plan, sg.dwell_s).min() >= d_req * (1 - 1e-4)
    pts, nrm = dosed_samples(small_plan, CFG)
    exact = dose_map_compiled(lamp_of(CFG), rest_poses(small_plan), sg.dwell_s, pts, nrm)
    assert exact.min() >= d_req * (1 - 1e-9)
    # the programme's dwells differ by waypoint (corners and edges need more than the middle)
    assert sg.dwell_s.max() > 1.5 * sg.dwell_s.min()


def test_no_uniform_dwell_with_less_lamp_time_doses_every_sample(small_plan: Plan) -> None:
    lp, uni = stop_and_go_lp(small_plan, CFG), stop_and_go_uniform(small_plan, CFG)
    d_req, n = CFG.dose.required_mJ_cm2, len(small_plan.waypoints)
    assert np.ptp(uni.dwell_s) == 0.0
    assert _dose(small_plan, uni.dwell_s).min() >= d_req * (1 - 1e-4)
    # the uniform dwell is the shortest one: 1% less leaves a sample short
    assert _dose(small_plan, 0.99 * uni.dwell_s).min() < d_req
    # the programme's total is at most the uniform total, and a uniform dwell with that
    # total (or less) leaves a sample short
    assert lp.lamp_on_s <= uni.lamp_on_s * (1 + 1e-9)
    assert _dose(small_plan, np.full(n, 0.999 * lp.lamp_on_s / n)).min() < d_req
    # the same hops and transitions in both, as in the plan
    assert lp.hops_s == pytest.approx(uni.hops_s) == pytest.approx(hops_s(small_plan, CFG))
    assert lp.transition_s == uni.transition_s == small_plan.transition_s
    assert lp.duration_s == pytest.approx(lp.hops_s + lp.lamp_on_s + lp.transition_s)
    assert lp.duration_s <= uni.duration_s
    s = lp.summary()
    assert s["method"] == "lp" and s["duration_s"] == round(lp.duration_s, 1)


def test_a_plan_without_the_dose_model_has_no_dose_baseline() -> None:
    pts = _points()[:3]
    off = plan(
        pts,
        np.tile([0.0, 0.0, 1.0], (len(pts), 1)),
        CFG.model_copy(update={"dose": DoseConfig(enabled=False)}),
    )
    with pytest.raises(PlanningError, match="dose model"):
        stop_and_go_lp(off, CFG)
