"""Issue 17's planner at scale: `uvd bench planning`'s sizes (plan time, peak memory) and
the progress a long `uvd plan` reports on stderr."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def test_bench_planning_scale_reports_time_and_memory_per_size() -> None:
    from app.bench import bench_planning_scale

    rows = bench_planning_scale(None, sizes=(150, 1500))
    assert [r["points"] for r in rows] == [153, 1485]
    for r in rows:
        assert r["unreachable"] == 0 and r["covered_fraction"] >= 0.99
        assert 0 < r["peak_rss_mb"] < 2048  # the memory goal (5,000 points: 589 MB)
        assert set(r["stages_ms"]) >= {"ordering", "ik", "paths_and_timing", "dose"}
    # ordering is no longer what grows: under 10% of the plan at 1,500 points (was 2-opt's
    # O(n^2) rounds: 43 s of a 1,500-point plan)
    assert rows[1]["stages_ms"]["ordering"] < 0.1 * rows[1]["plan_ms"]


def test_a_long_plan_reports_its_stages_on_stderr(tmp_path: Path) -> None:
    from app.bench import scale_points

    pts = scale_points(600)
    csv = tmp_path / "p.csv"
    csv.write_text(
        "x,y,z,nx,ny,nz\n" + "\n".join(f"{x:.4f},{y:.4f},{z:.4f},0,0,1" for x, y, z in pts)
    )
    r = subprocess.run(
        [sys.executable, "-m", "app", "plan", "--points", str(csv), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    stages = [ln.split()[2] for ln in r.stderr.splitlines() if ln.startswith("uvd plan:")]
    assert stages[:3] == ["setup", "ordering", "ik"] and "dose" in stages
    assert "dose: " in r.stdout and "not computed" not in r.stdout
    assert len(np.loadtxt(tmp_path / "o" / "trajectory.csv", delimiter=",", skiprows=1)) > 0
