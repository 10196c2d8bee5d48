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


def run(what: str, as_json: bool, runs: int, config: str | None) -> int:
    if runs < 1:
        raise ConfigError(f"--runs: {runs} is out of range (allowed: >= 1)")
    if what == "perception":
        res = bench_perception(runs, config)
        if as_json:
            print(json.dumps(res))
        else:
            _print_table(f"perception, median of {runs} runs (ms)", res["cases"])
        return 0
    raise ConfigError(f"bench: unknown benchmark '{what}' (allowed: perception)")
