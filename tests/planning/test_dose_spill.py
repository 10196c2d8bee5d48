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


def _solve(spill: tuple[np.ndarray, np.ndarray, float] | None):  # noqa: ANN202
    poses = _stroke()
    n = len(poses)
    x = np.arange(0.02, 0.58, 0.01)
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    g = np.arange(n, dtype=np.int64)
    res = lp_time_scales(
        pts, nrm, poses, np.full(n, 0.1), g, g, np.zeros(n), n,
        np.full(n, 0.02), np.full(n, 50.0), LAMP.radius_m, LAMP.radiance, 10.0, spill,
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
