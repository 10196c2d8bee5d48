"""The lamp-on rule: one implementation (uvd.lamp_rule.rule_at) behind the planner's mask and
the driver's per-cycle gate."""

from __future__ import annotations

import numpy as np
import pytest

from uvd.lamp_rule import rule_many, rule_one

pytestmark = pytest.mark.fast


def _reference(p, z, c, n, standoff, tol, angle_deg, lateral):  # type: ignore[no-untyped-def]
    rel = p - c
    h = rel @ n
    lat = np.linalg.norm(rel - h * n)
    return abs(h - standoff) <= tol and -(z @ n) >= np.cos(np.radians(angle_deg)) and lat <= lateral


def test_the_driver_and_planner_paths_give_the_same_decision() -> None:
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.3, 0.3, (40, 3))
    pts[:, 2] = 0.0
    nrm = np.tile([0.0, 0.0, 1.0], (40, 1))
    n_on = 0
    for _ in range(500):
        c = pts[rng.integers(40)]
        p = c + np.array([*rng.normal(0, 0.02, 2), 0.038 + rng.normal(0, 0.006)])
        tilt = np.radians(rng.uniform(0, 8))
        z = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
        j = int(np.argmin(((pts - p) ** 2).sum(axis=1)))
        want = _reference(p, z, pts[j], nrm[j], 0.038, 0.005, 5.0, 0.1)
        one = rule_one(p, z, pts, nrm, 0.038, 0.005, float(np.cos(np.radians(5.0))), 0.1)
        many = rule_many(p[None], z[None], pts[j][None], nrm[j][None], 0.038, 0.005, 5.0, 0.1)
        assert one == bool(many[0]) == want
        n_on += want
    assert 50 < n_on < 450  # both outcomes are exercised
