"""``uvd bench ...``: medians over many runs, printed as a table or as JSON."""

from __future__ import annotations

import json
import statistics
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError


def _frames() -> list[tuple[str, Path, str]]:
    from app.config import SHARED_FRAMES, shared_frames_dir

    d = shared_frames_dir()
    out = [(p.removesuffix(".pcd"), d / p, prompt) for p, prompt in SHARED_FRAMES.items()]
    missing = [str(p) for _, p, _ in out if not p.is_file()]
    if missing:
        raise ConfigError(f"{missing[0]}: shared frame missing (set UVD_SHARED to the shared/ folder)")
    return out


def bench_perception(runs: int, config: str | None) -> dict[str, Any]:
    from app.config import load_config
    from app.perceive import build_stack, perceive
    from drivers.frame_files import load_frame

    cfg = load_config(config)
    stack = build_stack(cfg)
    cases = []
    for name, path, prompt in _frames():
        frame = load_frame(path, T_base_camera=cfg.camera.transform())
        perceive(frame, prompt, stack, cfg)  # warm-up: first ONNX runs allocate
        results = [perceive(frame, prompt, stack, cfg) for _ in range(runs)]
        stages = {k: statistics.median(r.stages_ms[k] for r in results) for k in results[0].stages_ms}
        cases.append(
            {
                "name": name,
                "runs": runs,
                "total_ms": round(statistics.median(r.total_ms for r in results), 1),
                "stages_ms": {k: round(v, 1) for k, v in stages.items()},
                "boxes": len(results[0].target_detections) + len(results[0].fine_detections),
            }
        )
    return {"cases": cases}


def _selection_cases(config: str | None) -> list[tuple[str, Any, Any, tuple[int, int], Any, float]]:
    """(name, target CloudIn, non-target CloudIn, shape, camera origin, focal) for each case:
    the two shared frames through the default perception, and a synthetic 1280x720 table."""
    import numpy as np

    from app.config import load_config
    from app.perceive import build_stack, perceive
    from app.synthetic import OBJECT, TABLE, table_scene
    from drivers.frame_files import load_frame
    from selection.pipeline import CloudIn

    cfg = load_config(config)
    stack = build_stack(cfg)
    cases = []
    for name, path, prompt in _frames():
        r = perceive(load_frame(path), prompt, stack, cfg)
        f = r.frame
        cases.append((
            name,
            CloudIn(r.target_cloud.points, r.target_cloud.pixel_index),
            CloudIn(r.nontarget_cloud.points, r.nontarget_cloud.pixel_index),
            (f.height, f.width), np.zeros(3), f.intrinsics.fx,
        ))
    sc = table_scene(1280, 720, seed=0)
    pts = sc.frame.points_camera().reshape(-1, 3)
    ok = sc.frame.valid_depth().reshape(-1)
    lab = sc.labels.reshape(-1)
    ti, ni = np.flatnonzero(ok & (lab == TABLE)), np.flatnonzero(ok & (lab == OBJECT))
    cases.append((
        "synthetic_table_1280x720",
        CloudIn(pts[ti].astype(np.float64), ti), CloudIn(pts[ni].astype(np.float64), ni),
        (720, 1280), np.zeros(3), sc.frame.intrinsics.fx,
    ))
    return cases


def bench_selection(runs: int, config: str | None) -> dict[str, Any]:
    import time

    from app.config import load_config
    from selection.pipeline import select_cleaning_points, select_open3d

    sc = load_config(config).selection
    out = []
    for name, t, nt, shape, origin, focal in _selection_cases(config):
        select_cleaning_points(t, nt, shape, origin, focal, sc)  # warm-up
        ours, ref = [], []
        for _ in range(runs):  # interleaved, so both see the same machine load
            t0 = time.perf_counter()
            sel = select_cleaning_points(t, nt, shape, origin, focal, sc)
            ours.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            ref_idx, _ = select_open3d(t, nt, origin, sc)
            ref.append((time.perf_counter() - t0) * 1e3)
        o, r = statistics.median(ours), statistics.median(ref)
        out.append({
            "name": name, "points_in": len(t.points) + len(nt.points), "runs": runs,
            "ours_ms": round(o, 1), "open3d_ms": round(r, 1), "speedup": round(r / o, 1),
            "cleaning_points": len(sel.points), "cleaning_points_open3d": len(ref_idx),
        })
    return {"cases": out}


def _print_table(title: str, cases: list[dict[str, Any]]) -> None:
    """Stages as rows, cases as columns (fits a terminal whatever the number of stages)."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=title)
    t.add_column("stage")
    for c in cases:
        t.add_column(c["name"], justify="right")
    for s in cases[0]["stages_ms"]:
        t.add_row(s, *(f"{c['stages_ms'][s]:.1f}" for c in cases))
    t.add_row("total", *(f"{c['total_ms']:.1f}" for c in cases), style="bold")
    Console(width=max(100, 30 + 34 * len(cases))).print(t)


def run(what: str, as_json: bool, runs: int | None, config: str | None) -> int:
    if runs is None:
        runs = 20 if what == "selection" else 10
    if runs < 1:
        raise ConfigError(f"--runs: {runs} is out of range (allowed: >= 1)")
    if what == "perception":
        res = bench_perception(runs, config)
        if as_json:
            print(json.dumps(res))
        else:
            _print_table(f"perception, median of {runs} runs (ms)", res["cases"])
        return 0
    if what == "selection":
        res = bench_selection(runs, config)
        if as_json:
            print(json.dumps(res))
        else:
            from rich.console import Console
            from rich.table import Table

            t = Table(title=f"selection (Algorithm 1), median of {runs} runs, same inputs, one process")
            for col in ("case", "points in", "ours ms", "Open3D ms", "speedup", "points (ours / Open3D)"):
                t.add_column(col, justify="left" if col == "case" else "right")
            for c in res["cases"]:
                t.add_row(c["name"], str(c["points_in"]), f"{c['ours_ms']:.1f}", f"{c['open3d_ms']:.1f}",
                          f"{c['speedup']:.1f}x", f"{c['cleaning_points']} / {c['cleaning_points_open3d']}")
            Console(width=120).print(t)
        return 0
    raise ConfigError(f"bench: unknown benchmark '{what}' (allowed: perception, selection)")
