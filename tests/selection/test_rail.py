"""Cleaning points along a rail's top bar (selection/rail.py, app.select_stage)."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.fast

X0, TOP = 0.62, 0.05  # the simulated bed's rail: x = 0.62 m, the top bar's top at 50 mm


def _rail(rng: np.random.Generator, yaw_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The points a camera above and in front of a rail sees (as drivers/sim_scenes.py's
    bed side rail, 1.6 m of it): the top bar's top and front faces (30 x 40 mm), the lower
    bar's front face (170 mm under it), two posts' fronts; 1 mm noise; turned by
    ``yaw_deg`` about z. Returns the points and which lie on the top bar's top face."""
    y = rng.uniform(-0.8, 0.8, 6000)
    top = np.stack([X0 + rng.uniform(-0.015, 0.015, 6000), y, np.full(6000, TOP)], axis=1)
    front = np.stack([np.full(5000, X0 - 0.015), y[:5000], TOP - rng.uniform(0, 0.04, 5000)], 1)
    low = np.stack([np.full(4000, X0 - 0.015), y[:4000], -0.17 - rng.uniform(0, 0.03, 4000)], 1)
    posts = np.concatenate(
        [
            np.stack(
                [np.full(600, X0 - 0.015), py + rng.uniform(-0.015, 0.015, 600)]
                + [rng.uniform(-0.2, 0.01, 600)],
                axis=1,
            )
            for py in (-0.3, 0.3)
        ]
    )
    pts = np.vstack([top, front, low, posts]) + rng.normal(0, 0.001, (16200, 3))
    on_top = np.r_[np.ones(6000, bool), np.zeros(10200, bool)]
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return pts @ R.T, on_top


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_the_cleaning_points_run_along_the_top_bar_facing_up(yaw_deg: float) -> None:
    """One point per 70 mm along the bar, each on its top face (not the front face the
    camera mostly sees, nor the lower bar or the posts), normals straight up; the top face's
    points are the dose's surface."""
    from selection.rail import rail_tops

    pts, on_top = _rail(np.random.default_rng(4), yaw_deg)
    rt = rail_tops(pts, 0.07)
    assert len(rt.chosen) == rt.bins >= 22  # 1.6 m in 70 mm bins, none dropped
    assert on_top[rt.chosen].all()
    assert np.abs(pts[rt.chosen, 2] - TOP).max() < 0.005
    assert np.allclose(rt.normals, [0.0, 0.0, 1.0])
    along = pts[rt.chosen, :2] @ rt.axis[:2]
    gaps = np.diff(np.sort(along))
    assert gaps.max() < 0.11 and gaps.min() > 0.03
    # the axis is the bar's, whichever way it runs
    want = np.array([-np.sin(np.radians(yaw_deg)), np.cos(np.radians(yaw_deg))])
    assert abs(abs(rt.axis[:2] @ want) - 1.0) < 1e-3
    face = np.zeros(len(pts), bool)
    face[rt.top_face] = True
    # the face: the top, and the front face's upper 12 mm (the band under the top)
    assert face[on_top].mean() > 0.95 and on_top[face].mean() > 0.75
    assert (pts[face & ~on_top, 2] > TOP - 0.015).all()


def test_a_bar_seen_only_where_the_top_one_ends_is_not_planned() -> None:
    """Past the top bar's end only the lower bar is seen (170 mm lower): its bins are
    dropped, a lamp does not fit between two bars; too few points give no point at all."""
    from selection.rail import rail_tops

    pts, on_top = _rail(np.random.default_rng(5))
    low_only = (pts[:, 1] > 0.4) & (pts[:, 2] < -0.1)
    keep = (pts[:, 1] <= 0.4) | low_only
    rt = rail_tops(pts[keep], 0.07)
    assert rt.bins > len(rt.chosen) > 0
    assert (pts[keep][rt.chosen, 2] > TOP - 0.005).all()
    assert pts[keep][rt.chosen, 1].max() < 0.41
    empty = rail_tops(pts[:10], 0.07)
    assert len(empty.chosen) == 0 and len(empty.top_face) == 0


def test_a_rail_prompt_lays_the_selection_on_the_top_and_keeps_the_buffer() -> None:
    """The run's selection stage for a rail: the top's points, normals up; a tube draped
    over the bar keeps the points within the buffer off, but object points on the bar's own
    faces (an object box a view drew over the bar: its front face marked non-target) are the
    bar and keep nothing off; the dose's surface is the top."""
    from app.config import load_config
    from app.select_stage import rail_selection
    from selection.pipeline import Selection

    pts, on_top = _rail(np.random.default_rng(6))
    cfg = load_config(None)
    sc = cfg.selection
    tube = np.array([[X0, 0.5, TOP + 0.01], [X0 - 0.025, 0.5, TOP - 0.02]])  # 10 mm proud
    ys = np.linspace(-0.7, -0.2, 40)  # the bar's front face, y -0.7 to -0.2
    box = np.stack([np.full(40, X0 - 0.015), ys, np.full(40, TOP - 0.02)], axis=1)
    z3, zi = np.zeros((0, 3)), np.zeros(0, np.int64)
    nt = np.vstack([tube, box])
    base = Selection(z3, z3.copy(), zi, zi.copy(), nt, z3.copy(), zi.copy(), {"x": 1})

    class Cloud:
        points = pts
        pixel_index = np.arange(len(pts))

    class Result:
        target_cloud = Cloud()

    sel = rail_selection(base, Result(), sc)  # type: ignore[arg-type]
    assert len(sel.points) > 15 and on_top[sel.target_index].all()
    d = np.linalg.norm(sel.points[:, None] - tube[None], axis=2).min(axis=1)
    assert d.min() >= sc.buffer and len(sel.removed_by_buffer) >= 1
    assert np.allclose(sel.normals, [0.0, 0.0, 1.0])
    assert sel.counts["rail_tops"] == len(sel.points) + len(sel.removed_by_buffer)
    # the bar's own face: no point along it went, and the lamp-off rule's points are the
    # tube's only
    assert ((sel.points[:, 1] > -0.68) & (sel.points[:, 1] < -0.22)).sum() >= 6
    assert sel.counts["rail_own_faces"] == 40 and np.array_equal(sel.nontarget_down, tube)
    assert sel.dose_points is not None and np.abs(sel.dose_points[:, 2] - TOP).max() < 0.02
    assert sel.counts["x"] == 1  # Algorithm 1's counts kept beside
