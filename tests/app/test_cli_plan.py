"""`uvd plan` and `uvd bench planning` as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.bench import bench_table_points

pytestmark = pytest.mark.slow


def uvd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=600
    )


def write_points(path: Path, pts: np.ndarray) -> Path:
    rows = ["x,y,z,nx,ny,nz"] + [f"{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},0,0,1" for p in pts]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_plan_writes_trajectory_plan_and_picture(tmp_path: Path) -> None:
    pts = bench_table_points(0.14)  # a coarser grid keeps the test quick
    csv = write_points(tmp_path / "p.csv", pts)
    out = tmp_path / "o"
    r = uvd("plan", "--points", str(csv), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} == {
        "trajectory.csv",
        "plan.json",
        "plan.png",
        "dose.png",
    }
    head = (out / "trajectory.csv").read_text().splitlines()[0]
    assert (
        head
        == "t,"
        + ",".join(f"q{i}" for i in range(1, 7))
        + ","
        + ",".join(f"qd{i}" for i in range(1, 7))
        + ",lamp"
    )
    tr = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.allclose(np.diff(tr[:, 0]), 0.002, atol=1e-4)
    assert set(np.unique(tr[:, 13])) == {0.0, 1.0}
    plan = json.loads((out / "plan.json").read_text())
    assert (
        plan["robot"] == "ur10e"
        and len(plan["T_flange_lamp"]) == 16
        and plan["standoff_m"] == 0.038
    )
    assert len(plan["waypoints"]) + len(plan["unreachable"]) == len(pts)
    assert plan["ordering"]["method"] == "tsp" and plan["ordering"]["tour_length_m"] > 0
    assert abs(plan["duration_s"] - tr[-1, 0]) < 0.003
    w = plan["waypoints"][0]
    assert len(w["pose"]) == 16 and w["ik"] == "ok" and len(w["source_point"]) == 3
    assert {"ordering", "ik", "paths_and_timing", "sampling", "dose"} <= set(plan["timings_ms"])
    d = plan["dose"]
    assert set(d) >= {
        "required_mJ_cm2",
        "target_area_m2",
        "covered_fraction",
        "overdose_mean",
        "overdose_max",
        "nontarget_max_mJ_cm2",
        "lower_bound_s",
    }
    assert d["covered_fraction"] >= 0.99 and d["overdose_max"] >= d["overdose_mean"] >= 1.0
    assert d["target_area_m2"] > 0 and 0 < d["lower_bound_s"] <= d["lamp_on_s"]


def test_plan_bad_points_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    for text, msg in [
        ("x,y,z\n1,2,3\n", "header"),
        ("x,y,z,nx,ny,nz\n1,2,3,0,0\n", "line 2 has 5 values"),
        ("x,y,z,nx,ny,nz\n1,2,a,0,0,1\n", "not a number"),
        ("x,y,z,nx,ny,nz\n1,2,3,0,0,0\n", "length zero"),
        ("", "empty"),
    ]:
        bad.write_text(text)
        r = uvd("plan", "--points", str(bad), "--out", str(tmp_path / "o"))
        assert r.returncode == 2, (text, r.stderr)
        assert (
            msg in r.stderr
            and "Traceback" not in r.stderr
            and len(r.stderr.strip().splitlines()) == 1
        )
    r = uvd("plan", "--points", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "no such points file" in r.stderr
    assert not (tmp_path / "o").exists()


def test_bench_planning_json() -> None:
    r = uvd("bench", "planning", "--json", "--runs", "1")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["points"] == 153 and res["waypoints"] + res["unreachable"] == 153
    assert res["plan_ms"] > 0 and res["ik_us_per_waypoint"] > 0
    assert res["duration_s"] > 0
    assert all(sp["stop_and_go_s"] > sp["duration_s"] for sp in res["lamp_speeds"])
    d = res[
        "dose"
    ]  # the benchmark table's dose: the whole table covered, lamp on within 1.5x the bound
    assert d["covered_fraction"] >= 0.99 and d["lamp_on_s"] <= 1.5 * d["lower_bound_s"]
    assert res["tsp_200"]["gap_to_reference_max"] <= 0.03
    # issue 17: the sizes, each with its time and peak memory (goal: 5,000 points in 2 GB)
    assert [c["points"] for c in res["scale"]] == [153, 512, 1485, 5000]
    assert all(c["plan_ms"] > 0 and c["peak_rss_mb"] < 2048 for c in res["scale"])
