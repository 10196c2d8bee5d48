"""A multi-view dry run end to end (issue 21): several views, fused, planned, DONE."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml


@pytest.mark.slow
@pytest.mark.timing  # streams in real time on the controller simulator
def test_mobile_dry_run_with_three_views_reaches_done(tmp_path: Path) -> None:
    from app.config import PROJECT_HOME

    cfg = yaml.safe_load((PROJECT_HOME / "config" / "mobile.yaml").read_text())
    cfg["run"]["runs_dir"] = str(tmp_path / "runs")
    cfg["run"]["arming_delay_s"] = 0.5
    cfg["sim"]["host"] = "127.0.0.57"
    cfg["status"] = {"enabled": False}
    # a table still wider than one frame (the capture pose sees y = -0.42 to 0.42), smaller
    # than the shipped one: a shorter EXECUTE and coverage model
    cfg["sim"]["scene"].update(table_size_m=[0.5, 1.0], table_center_m=[0.76, 0.0])
    p = tmp_path / "mobile.yaml"
    p.write_text(yaml.safe_dump(cfg))
    # through `uvd soak` (one run), which reads the views' figures out of the run folder
    r = subprocess.run(
        [sys.executable, "-m", "app", "soak", "--config", str(p), "--runs", "1", "--views", "3"]
        + ["--json"],
        capture_output=True,
        text=True,
        timeout=1500,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    row = json.loads(r.stdout)["runs"][0]
    rd = Path(row["run_dir"])
    meta = json.loads((rd / "run.json").read_text())
    assert meta["outcome"] == "DONE" and meta["points_done"] == meta["points_planned"] > 0
    views = json.loads((rd / "views.json").read_text())
    assert views["max_views"] == 3 and 2 <= views["used"] <= 3
    # pipelined: the first view perceived in full, each further one scouted and its full
    # perception run during the move to the next; the last by count is not scouted (no next
    # view to choose: its perception starts at once)
    vs = views["views"]
    assert views["pipelined"] and vs[0]["scout_ms"] is None
    for v in vs[1:]:
        if v["used"]:
            assert (v["scout_ms"] is None) == (v["index"] == views["max_views"]), v
    assert views["overhead_s_per_extra_view"] is not None
    assert row["views_used"] == views["used"] and row["views_pipelined"]
    assert row["view_overhead_s"] == views["overhead_s_per_extra_view"]
    assert row["reachable_dosed_share"] is not None
    assert views["fusion"]["views"] == views["used"]
    assert (rd / "capture").is_dir() and (rd / "capture-2").is_dir()
    tr = [(t["src"], t["dst"]) for t in meta["history"][-1]["transitions"]]
    assert tr.count(("CAPTURE", "PERCEIVE")) == len(views["views"])
    cov = json.loads((rd / "coverage.json").read_text())
    assert cov["views"]["count"] == views["used"]
    for k in ("reachable_area_m2", "reachable_dosed_share", "perceived_share", "leak_share"):
        assert cov[k] is not None
