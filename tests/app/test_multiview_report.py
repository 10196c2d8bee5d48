"""report.html of a multi-view run (issue 21): the views' table, the fused cloud with the
views' frusta, and the coverage map."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.report import frustum_footprint, write_report
from app.rundir import RunDir
from uvd.geometry import look_at

pytestmark = pytest.mark.fast


def _capture(d: Path, T: np.ndarray) -> None:
    d.mkdir(parents=True)
    cv2.imwrite(str(d / "color.png"), np.zeros((48, 64, 3), np.uint8))
    k = {"fx": 60.0, "fy": 60.0, "cx": 31.5, "cy": 23.5, "depth_scale": 0.001}
    (d / "intrinsics.json").write_text(json.dumps({**k, "T_base_camera": T.tolist()}))


def _run(tmp_path: Path, views: bool, coverage_map: bool) -> RunDir:
    rd = RunDir(tmp_path / "r1")
    per = rd.path / "perception"
    per.mkdir(parents=True)
    g = np.stack(np.meshgrid(np.arange(0.5, 1.1, 0.01), np.arange(-0.6, 0.6, 0.01)), -1)
    top = np.concatenate([g.reshape(-1, 2), np.zeros((g.size // 2, 1))], axis=1)
    np.save(per / "target_points.npy", top)
    np.save(per / "nontarget_points.npy", top[:50] + [0, 0, 0.02])
    np.save(per / "buffer_points.npy", top[:50] + [0, 0, 0.02])
    poses = [look_at((0.35, y, 0.8), (0.85, y, 0.0)) for y in (0.0, 0.5, -0.5)]
    if views:
        for i, T in enumerate(poses, start=1):
            _capture(rd.path / ("capture" if i == 1 else f"capture-{i}"), T)
        rec = [
            {
                "index": i,
                "used": i != 3,
                "reason": "" if i != 3 else "no target found for 'white table'",
                "T_base_camera": T.tolist(),
                "planned_gain_m2": None if i == 1 else 0.3,
                "target_points": 1000,
                "nontarget_points": 50,
                "perceive_ms": 900.0,
                "fuse_ms": 40.0,
            }
            for i, T in enumerate(poses, start=1)
        ]
        for r in rec[:2]:  # pipelined views; view 3's record is as views.json had it before
            r.update(scout_ms=210.0, exposed_ms=450.0)
        fusion = {"voxels": 9, "target": 8, "nontarget": 1, "object": 1, "views": 2}
        (rd.path / "views.json").write_text(
            json.dumps(
                {
                    "views": rec,
                    "fusion": fusion,
                    "voxel_m": 0.004,
                    "unseen_estimate_m2": 0.0,
                    "pipelined": True,
                    "overhead_s_per_extra_view": 0.42,
                }
            )
        )
    if coverage_map:
        f = np.where(top[:, 1] > 0.4, 0.3, 1.2)
        np.savez_compressed(
            rd.path / "coverage_map.npz", points=top, dose_fraction=f, free=top[:, 0] > 0.52
        )
    return rd


def test_the_report_holds_the_views_the_fused_cloud_frusta_and_coverage_map(
    tmp_path: Path,
) -> None:
    rd = _run(tmp_path, views=True, coverage_map=True)
    page = write_report(rd, {"outcome": "DONE"}).read_text()
    assert "<h2>Views</h2>" in page
    assert "left out: no target found for &#x27;white table&#x27;" in page
    assert "0.350, 0.500, 0.800" in page  # view 2's camera
    assert "<td>210.0</td><td>450.0</td>" in page  # view 1's scout and wait in PERCEIVE
    assert "0.42 s per further view on top of its capture and move" in page
    fig = page.split("alt='from above: the fused cloud")
    assert len(fig) == 2 and "frustum" in fig[1][:200] and "coverage map" in fig[1][:400]
    assert fig[1].split("src='data:image/png;base64,")[1][:10]  # the image is inlined
    assert not (rd.path / ".views.png").exists()


def test_a_run_without_views_or_coverage_map_has_no_views_figure(tmp_path: Path) -> None:
    page = write_report(_run(tmp_path, views=False, coverage_map=False), {}).read_text()
    assert "<h2>Views</h2>" not in page and "the fused cloud" not in page


def test_a_frustum_meets_the_plane_where_its_corner_rays_do() -> None:
    T = look_at((0.5, 0.0, 1.0), (0.5, 0.0, 0.0))  # straight down, 1 m up
    c = frustum_footprint(T, 100.0, 100.0, 49.5, 49.5, (100, 100), 0.0)
    assert np.allclose(np.sort(np.abs(c - [0.5, 0.0]), axis=0), 0.495, atol=1e-9)
    c2 = frustum_footprint(T, 100.0, 100.0, 49.5, 49.5, (100, 100), 0.5)  # half way: half
    assert np.allclose(np.abs(c2 - [0.5, 0.0]), 0.2475, atol=1e-9)
