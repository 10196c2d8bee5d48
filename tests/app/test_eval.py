"""`uvd eval`: the paper's protocol, its scores from ground truth, the command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.evaluate import (
    FrameScore,
    GroundTruthBoxes,
    Rendered,
    judged_pixels,
    markdown,
    nt_strict,
    protocol,
    score,
    tabulate,
)

pytestmark = pytest.mark.fast


def uvd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=600
    )


def test_the_full_protocol_is_the_papers_and_reproducible() -> None:
    specs = protocol(seed=0)
    assert len(specs) == 400
    assert sum(len(s.objects) for s in specs) == 600
    by_target: dict[str, set[int]] = {}
    for s in specs:
        by_target.setdefault(s.target, set()).add(s.pose)
        assert len(set(s.objects)) == len(s.objects)
        assert (
            np.linalg.norm(s.T_base_camera[:3, 3]) <= 1.15
        )  # the wrist camera within the arm's reach
    assert len(by_target) == 5 and all(len(p) == 20 for p in by_target.values())
    again = protocol(seed=0)
    assert all(
        np.array_equal(a.T_base_camera, b.T_base_camera) and a.objects == b.objects
        for a, b in zip(specs, again)
    )
    other = protocol(seed=1)
    assert any(not np.array_equal(a.T_base_camera, b.T_base_camera) for a, b in zip(specs, other))
    quick = protocol(seed=0, quick=True)
    assert len(quick) == 20 and sum(len(s.objects) for s in quick) == 30


def _rendered(surfaces: dict[str, np.ndarray], objects: dict[str, np.ndarray]) -> Rendered:
    return Rendered(None, np.zeros((60, 80), np.int32), (), surfaces, objects)  # type: ignore[arg-type]


def _rect(y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    m = np.zeros((60, 80), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_T_counts_half_the_visible_surface_and_half_per_chair_surface() -> None:
    seat, arms = _rect(0, 30, 0, 80), _rect(40, 60, 0, 80)
    r = _rendered({"seat": seat, "armrests": arms}, {})
    covers_seat = _rect(0, 30, 0, 41)  # 51% of the seat, nothing of the armrests
    t_w, t_wo, _, _ = score(r, covers_seat, covers_seat)
    assert t_w == 0.5 and t_wo == 0.5
    t_w, _, _, _ = score(r, _rect(0, 30, 0, 39), covers_seat)  # 49%: not segmented
    assert t_w == 0.0
    t_w, _, _, _ = score(r, seat | arms, seat)
    assert t_w == 1.0


def test_NT_ignores_a_rim_pixel_but_not_a_lit_object() -> None:
    phone = _rect(20, 40, 20, 50)
    glasses = _rect(10, 12, 5, 60)  # 2 px wide: judged on every pixel
    r = _rendered({"": _rect(0, 60, 0, 80)}, {"phone": phone, "glasses": glasses})
    assert judged_pixels(glasses).sum() == glasses.sum()
    assert judged_pixels(phone).sum() < phone.sum()
    target = _rect(0, 60, 0, 80) & ~phone & ~glasses
    rim = target | _rect(20, 21, 20, 50)  # the mask one pixel into the phone's edge
    _, _, nt, _ = score(r, rim, rim)
    assert nt == {"phone": True, "glasses": True}
    lit = (
        target | _rect(28, 32, 30, 34) | _rect(10, 11, 30, 40)
    )  # 16 core pixels of the phone, 10 of the glasses
    _, _, nt_with, nt_without = score(r, target, lit)
    assert nt_with == {"phone": True, "glasses": True}
    assert nt_without == {"phone": False, "glasses": False}


def test_strict_NT_fails_an_object_with_one_covered_pixel_the_tolerant_one_passes() -> None:
    phone = _rect(20, 40, 20, 50)
    speck = _rect(0, 3, 0, 3)  # 9 px: no appearance
    r = _rendered({"": _rect(0, 60, 0, 80)}, {"phone": phone, "speck": speck})
    target = _rect(0, 60, 0, 80) & ~phone
    one = target.copy()
    one[30, 35] = True  # one pixel inside the phone, in its core
    _, _, tolerant, _ = score(r, one, one)
    assert tolerant == {"phone": True}
    assert nt_strict(r, one) == {"phone": False}
    rim = target | _rect(20, 21, 20, 50)  # the mask one pixel into its edge: strict fails it too
    assert score(r, rim, rim)[2] == {"phone": True} and nt_strict(r, rim) == {"phone": False}
    assert nt_strict(r, target) == {"phone": True}  # not one pixel: 1 by both rules
    # both rules, side by side, in the table's rows and overall and in its markdown
    rec = FrameScore(
        "t",
        0,
        ("phone",),
        "gt-boxes",
        1.0,
        1.0,
        tolerant,
        score(r, target, target)[3],
        nt_strict(r, one),
        nt_strict(r, target),
    )
    res = tabulate([rec], {"t": "table"}, ("gt-boxes",))
    o = res["overall"]["gt-boxes"]
    assert (o["NT_with_ntm"], o["NT_with_ntm_strict"]) == (1.0, 0.0)
    assert (o["NT_without_ntm"], o["NT_without_ntm_strict"]) == (1.0, 1.0)
    assert res["rows"][0]["NT_with_ntm_strict"] == 0.0
    # per object: its appearances and how often it was lit, by each rule
    assert res["objects"] == {"gt-boxes": {"phone": {"appearances": 1, "lit": 0, "lit_strict": 1}}}
    res["protocol"] = {"frames": 1, "poses_per_target": 1, "object_counts": [1], "seed": 0}
    res["protocol"] |= {"nt_tolerance_px": 5, "seconds": 0.0}
    assert "| 100.0% / 0.0% |" in markdown(res)
    assert "phone 0 / 1 of 1" in markdown(res)


def test_ground_truth_boxes_answer_each_pass() -> None:
    r = _rendered(
        {"seat": _rect(0, 30, 0, 80), "armrests": _rect(40, 45, 0, 10) | _rect(40, 45, 70, 80)},
        {"phone": _rect(20, 40, 20, 50), "speck": _rect(0, 2, 0, 2)},
    )
    gt = GroundTruthBoxes(r)
    boxes = sorted(d.box_xyxy for d in gt.detect(None, "x", 0.35, role="target"))  # type: ignore[arg-type]
    assert boxes == [(0.0, 0.0, 80.0, 30.0), (0.0, 40.0, 10.0, 45.0), (70.0, 40.0, 80.0, 45.0)]
    objs = [d.box_xyxy for d in gt.detect(None, "x", 0.2, role="fine")]  # type: ignore[arg-type]
    assert objs == [(20.0, 20.0, 50.0, 40.0)]  # the 4-pixel speck is no appearance


@pytest.mark.slow
def test_uvd_eval_quick_writes_the_table_and_prints_json(tmp_path: Path, stack) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "ev"
    r = uvd("eval", "--quick", "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert len(res["rows"]) == 10  # 5 targets x 2 backends
    for row in res["rows"]:
        assert row["frames"] == 4
        for k in ("T", "NT_without_ntm", "NT_with_ntm"):
            assert row[k] is None or 0.0 <= row[k] <= 1.0
        for k in ("NT_without_ntm", "NT_with_ntm"):  # the paper's strict rule, beside
            assert (row[k] is None) == (row[k + "_strict"] is None)
            assert row[k] is None or 0.0 <= row[k + "_strict"] <= row[k]
    for b in ("geometric", "gt-boxes"):
        o = res["overall"][b]
        assert o["frames"] == 20 and 24 <= o["appearances"] <= 30
        # the non-target mask can only take pixels out of the target mask
        assert o["NT_with_ntm"] >= o["NT_without_ntm"]
        assert o["NT_with_ntm_strict"] >= o["NT_without_ntm_strict"]
        assert o["NT_with_ntm_strict"] <= o["NT_with_ntm"]
        assert o["NT_without_ntm_strict"] <= o["NT_without_ntm"]
    # with boxes from ground truth, segmenter and mask algebra find the tables
    rows = {(x["target"], x["backend"]): x for x in res["rows"]}
    assert rows[("white tabletop", "gt-boxes")]["T"] == 1.0
    assert {p.name for p in out.iterdir()} == {
        "table.md",
        "results.json",
        "samples_geometric.png",
        "samples_gt-boxes.png",
    }
    md = (out / "table.md").read_text()
    assert "| **overall** |" in md and "paper" in md
    full = json.loads((out / "results.json").read_text())
    assert len(full["frames"]) == 40 and full["protocol"]["nt_tolerance_px"] == 5
    for f in full["frames"]:  # per object: strict 1 only where tolerant 1
        for k in ("NT_with_ntm", "NT_without_ntm"):
            assert f[k].keys() == f[k + "_strict"].keys()
            assert all(f[k][n] or not f[k + "_strict"][n] for n in f[k])
    assert "tolerant / strict" in md


@pytest.mark.slow
def test_uvd_eval_bad_input_is_one_line(tmp_path: Path) -> None:
    r = uvd("eval", "--quick", "--backends", "grounding-dino", "--out", str(tmp_path / "x"))
    assert (
        r.returncode == 2
        and r.stderr.count("\n") == 1
        and "allowed geometric, gt-boxes" in r.stderr
    )
    f = tmp_path / "file"
    f.write_text("x")
    r = uvd("eval", "--quick", "--out", str(f))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and str(f) in r.stderr
    assert f.read_text() == "x"


@pytest.mark.slow
@pytest.mark.timing  # it runs the streaming benchmark, which measures the machine's cycles
def test_uvd_bench_without_argument_runs_every_benchmark(shared_frame_paths, stack) -> None:
    r = uvd("bench", "--runs", "1", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    benches = [x["bench"] for x in res["rows"]]
    assert {"perception", "selection", "planning", "streaming"} == set(benches)
    sel = [x for x in res["rows"] if x["bench"] == "selection"]
    assert len(sel) == 6  # three cases: the fast path and the exact path, each vs Open3D
    assert sum("exact path" in x["measure"] for x in sel) == 3
    for x in sel:  # ours and the Open3D reference, side by side, and their ratio
        assert (
            x["ours"] > 0
            and x["alternative"] > 0
            and abs(x["ratio"] - x["alternative"] / x["ours"]) < 0.1 * x["ratio"]
        )


def test_poses_take_the_first_frames_of_the_full_protocol() -> None:
    full = protocol(seed=3)
    few = protocol(seed=3, poses=2)
    assert len(few) == 5 * 2 * 4
    same = [s for s in full if s.pose < 2]
    assert [(s.target, s.pose, s.objects, s.seed) for s in few] == [
        (s.target, s.pose, s.objects, s.seed) for s in same
    ]
    assert all(np.array_equal(a.T_base_camera, b.T_base_camera) for a, b in zip(few, same))


@pytest.mark.slow
def test_eval_scores_both_precisions_and_their_mask_agreement(
    monkeypatch: pytest.MonkeyPatch,
    stack,  # type: ignore[no-untyped-def]  # the fixture: the weights are there
) -> None:
    import app.evaluate as ev
    from app.config import load_config, project_home
    from app.models import int8_encoder_present

    if not int8_encoder_present(project_home() / "models"):
        pytest.fail("int8 encoder missing: run 'make models' (make test does it)")
    specs = protocol(seed=0, quick=True)
    few = [specs[3], specs[11]]  # a table and the railing, 3 objects each
    monkeypatch.setattr(ev, "protocol", lambda *_a, **_k: few)
    res, figs = ev.evaluate(load_config(), True, 0, ("geometric",), None, ("fp32", "int8"))
    assert set(res["overall"]) == {"geometric (fp32)", "geometric (int8)"} == set(figs)
    a = res["agreement"]["geometric (int8)"]
    assert a["against"] == "fp32" and a["masks"] >= 2
    assert 0.0 <= a["iou_min"] <= a["iou_p5"] <= a["iou_mean"] <= 1.0
    assert set(a["targets"]) == {s.target for s in few}
    assert "against fp32 for the same boxes" in markdown(res)


@pytest.mark.slow
def test_uvd_eval_bad_precision_or_poses_is_one_line(tmp_path: Path) -> None:
    for args, word in (
        (["--precisions", "fp16"], "allowed fp32, int8"),
        (["--precisions", "fp32,fp32"], "each once"),
        (["--poses", "0"], "allowed 1 to 20"),
    ):
        r = uvd("eval", "--quick", *args, "--out", str(tmp_path / "x"))
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and word in r.stderr, r.stderr
    assert not (tmp_path / "x").exists()
