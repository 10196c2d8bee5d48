"""``uvd bench``'s baselines: the selection reference does uvd's work with Open3D's calls."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import app.bench as bench
from app.synthetic import OBJECT, TABLE, table_scene
from selection.config import SelectionConfig
from selection.pipeline import CloudIn, select_cleaning_points, select_open3d

pytestmark = pytest.mark.fast


def _small_case() -> tuple[str, CloudIn, CloudIn, tuple[int, int], Any, float]:
    """The synthetic table at 320 x 240, as ``bench._selection_cases`` gives its cases."""
    sc = table_scene(320, 240, seed=0)
    pts = sc.frame.points_camera().reshape(-1, 3)
    ok = sc.frame.valid_depth().reshape(-1)
    lab = sc.labels.reshape(-1)
    ti, ni = np.flatnonzero(ok & (lab == TABLE)), np.flatnonzero(ok & (lab == OBJECT))
    t = CloudIn(pts[ti].astype(np.float64), ti)
    nt = CloudIn(pts[ni].astype(np.float64), ni)
    return "synthetic_table_320x240", t, nt, (240, 320), np.zeros(3), sc.frame.intrinsics.fx


def test_the_reference_chooses_uvd_exact_points_with_normals_at_them_only() -> None:
    _, t, nt, shape, origin, focal = _small_case()
    cfg = SelectionConfig()
    idx, nrm = select_open3d(t, nt, origin, cfg)
    assert len(idx) > 5 and nrm.shape == (len(idx), 3)
    # the same points as uvd's exact path, the same algorithm
    ours = select_cleaning_points(
        t, nt, shape, origin, focal, cfg.model_copy(update={"sor_method": "exact"})
    )
    assert np.array_equal(np.sort(ours.target_index), np.sort(idx))
    a, b = ours.normals[np.argsort(ours.target_index)], nrm[np.argsort(idx)]
    # unit, toward the camera, within 3 degrees of uvd's (the same neighbourhood, all its
    # points here, a sample of them in uvd's window)
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    assert ((nrm * (origin - t.points[idx])).sum(axis=1) > 0).all()
    assert np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1, 1))).max() < 3.0
    # the table is a plane: every normal is its normal (the scene's camera looks 40 degrees
    # down at it)
    plane = np.array([0.0, -np.cos(np.radians(40.0)), -np.sin(np.radians(40.0))])
    assert np.degrees(np.arccos(np.clip(np.abs(nrm @ plane), 0, 1))).max() < 3.0


@pytest.mark.slow
def test_bench_selection_times_fast_exact_and_open3d_side_by_side(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bench, "_selection_cases", lambda _config: [_small_case()])
    (c,) = bench.bench_selection(2, None)["cases"]
    assert c["name"] == "synthetic_table_320x240" and c["runs"] == 2
    assert min(c["ours_ms"], c["exact_ms"], c["open3d_ms"]) > 0
    assert c["speedup"] == pytest.approx(c["open3d_ms"] / c["ours_ms"], rel=0.05)
    assert c["speedup_exact"] == pytest.approx(c["open3d_ms"] / c["exact_ms"], rel=0.05)
    # the exact path is Open3D's algorithm: the same cleaning points, normals within degrees
    assert c["same_count_exact"] and c["same_points_exact"]
    assert c["cleaning_points_exact"] == c["cleaning_points_open3d"] > 0
    assert c["same_count"] == (c["cleaning_points"] == c["cleaning_points_open3d"])
    assert c["normal_angle_deg_max_exact"] < 3.0
