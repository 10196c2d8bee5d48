"""``uvd soak``: the same dry run many times, optionally on a loaded machine, and what each
one did: its outcome (a soak injects nothing, so every FAULT is a false one), the lamp's
measured pose at every lamp-on sample of the controller's own trace against the lamp-on
rule's tolerances, the longest tick, the stream's late cycles and the simulator's safety
record. Issue 16 asks for 20 kiosk and mobile runs with no false fault under load: this is
how that is measured, and how a user checks a config of theirs before a real run.

``--load K`` starts K busy processes beside the runs for the soak's length (each a Python
loop at the default priority: on this 2-core VM, K = 6 gives a load average of about 8,
what the full test suite and three benchmarks together gave). They stop with the soak, also
on Ctrl-C."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from uvd.errors import ConfigError


#: The simulator's fault-log entries that a soak counts: stops and refused commands.
SAFETY_RECORD = ("protective stop", "emergency stop", "target jump", "differ from the command")


def _spin() -> None:  # a busy process for --load
    while True:
        pass


def lamp_on_errors(run_dir: Path) -> tuple[float, float, int]:
    """Over every q_trace row of the simulator's record with the lamp high: the largest
    distance (m) of the measured lamp from the standoff over its nearest cleaning point, the
    largest facing error (deg), and how many rows there were."""
    from app.config import load_config
    from app.plan_cmd import read_points_csv
    from app.preflight import stream_checks
    from uvd.lamp_rule import lamp_errors

    cfg = load_config(run_dir / "config.yaml")
    sim = json.loads((run_dir / "simulator.json").read_text())
    qt = np.asarray(sim.get("q_trace") or [], np.float64).reshape(-1, 8)
    on = qt[qt[:, 7] > 0.5]
    if not len(on):
        return 0.0, 0.0, 0
    pts, nrm = read_points_csv(run_dir / "perception" / "cleaning_points.csv")
    gate = stream_checks(cfg, True, (pts, nrm)).gate
    if gate is None:
        return float("nan"), float("nan"), len(on)
    dist, ang = lamp_errors(gate, on[:, 1:7])
    return float(dist.max()), float(ang.max()), len(on)


def one_run(config: str, views: int | None, timeout_s: float) -> dict[str, Any]:
    """One ``uvd run --dry-run`` in its own process, and what its run folder says."""
    cmd = [sys.executable, "-m", "app", "run", "--config", config, "--dry-run", "--quiet"]
    if views is not None:
        cmd += ["--views", str(views)]
    t0 = time.monotonic()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"outcome": "TIMEOUT", "wall_s": round(time.monotonic() - t0, 1)}
    wall = time.monotonic() - t0
    lines = r.stdout.strip().splitlines()
    run_dir = Path(lines[-1]) if lines else None
    if run_dir is None or not (run_dir / "run.json").is_file():
        err = r.stderr.strip().splitlines()
        return {
            "outcome": "ERROR",
            "exit": r.returncode,
            "wall_s": round(wall, 1),
            "detail": err[-1] if err else "",
        }
    meta = json.loads((run_dir / "run.json").read_text())
    h = meta["history"][-1]
    faults = h.get("faults") or []
    own = (h.get("ticks") or {}).get("max_own_ms_by_state") or {}
    stream = h.get("stream") or {}
    row: dict[str, Any] = {
        "outcome": meta["outcome"],
        "exit": r.returncode,
        "run_dir": str(run_dir),
        "wall_s": round(wall, 1),
        "fault": f"{faults[-1]['kind']}: {faults[-1]['detail']}" if faults else "",
        "points": f"{meta.get('points_done')}/{meta.get('points_planned')}",
        "tick_ms_max": h.get("tick_ms_max"),
        "tick_own_ms_max": round(max(own.values()), 1) if own else None,
        "late_cycles": stream.get("late_cycles"),
        "period_ms_max": round(float(stream.get("period_ms_max", 0.0)), 1),
        "lamp_off_rtde": h.get("lamp_off_rtde"),
    }
    views_path = run_dir / "views.json"
    if views_path.is_file():  # multi-view: what the views added on top of capture and motion
        v = json.loads(views_path.read_text())
        row.update(
            views_used=v.get("used"),
            views_pipelined=v.get("pipelined"),
            view_overhead_s=v.get("overhead_s_per_extra_view"),
        )
    cov_path = run_dir / "coverage.json"
    if cov_path.is_file():
        row["reachable_dosed_share"] = json.loads(cov_path.read_text()).get("reachable_dosed_share")
    sim_path = run_dir / "simulator.json"
    if sim_path.is_file():
        sim = json.loads(sim_path.read_text())
        # the simulator's record of what a controller would have stopped for (its log also
        # holds the normal end of each stream: stopScript, the RTDE watchdog after it)
        row["safety_record"] = [
            w for _t, w in sim.get("fault_log") or [] if any(k in w for k in SAFETY_RECORD)
        ]
        if (run_dir / "perception" / "cleaning_points.csv").is_file():
            d, a, n = lamp_on_errors(run_dir)
            row.update(lamp_err_mm=round(1e3 * d, 2), lamp_err_deg=round(a, 2), lamp_rows=n)
    return row


def soak(
    config: str, runs: int, load: int, views: int | None, timeout_s: float, say: Any
) -> dict[str, Any]:
    from app.config import load_config

    cfg = load_config(config)  # a bad config: one line, before anything starts
    tol_mm, tol_deg = 1e3 * cfg.planning.lamp_on_tolerance_m, cfg.planning.lamp_on_angle_deg
    ctx = mp.get_context("spawn")
    spinners = [ctx.Process(target=_spin, daemon=True) for _ in range(load)]
    for p in spinners:
        p.start()
    rows: list[dict[str, Any]] = []
    load_seen: list[float] = []
    try:
        for i in range(runs):
            row = one_run(config, views, timeout_s)
            load_seen.append(_loadavg())
            row["load_avg"] = round(load_seen[-1], 1)
            rows.append(row)
            say(
                f"run {i + 1}/{runs}: {row['outcome']} in {row['wall_s']} s"
                + (
                    f" ({row['fault'] or row.get('detail', '')})"
                    if row["outcome"] != "DONE"
                    else ""
                )
                + (
                    f", lamp {row['lamp_err_mm']} mm / {row['lamp_err_deg']} deg"
                    if "lamp_err_mm" in row
                    else ""
                )
                + (
                    f", {row['views_used']} views, {row['view_overhead_s']} s per extra view"
                    if row.get("view_overhead_s") is not None
                    else ""
                )
                + f", load {row['load_avg']}"
            )
    finally:
        for p in spinners:
            p.kill()
        for p in spinners:
            p.join(5.0)
    done = [r for r in rows if r["outcome"] == "DONE"]
    errs_mm = [r["lamp_err_mm"] for r in rows if r.get("lamp_rows")]
    errs_deg = [r["lamp_err_deg"] for r in rows if r.get("lamp_rows")]
    kinds: dict[str, int] = {}
    for r in rows:
        if r["outcome"] != "DONE":
            k = (r.get("fault") or r.get("detail") or r["outcome"]).split(":")[0]
            kinds[k] = kinds.get(k, 0) + 1
    summary = {
        "config": config,
        "runs": runs,
        "load_processes": load,
        "load_avg_median": round(statistics.median(load_seen), 1) if load_seen else None,
        "done": len(done),
        "not_done_by_kind": kinds,
        "lamp_err_mm_max": max(errs_mm) if errs_mm else None,
        "lamp_err_deg_max": max(errs_deg) if errs_deg else None,
        "lamp_tolerance": [tol_mm, tol_deg],
        "tick_own_ms_max": max((r["tick_own_ms_max"] or 0.0) for r in done) if done else None,
        "wall_s_median": round(statistics.median(r["wall_s"] for r in done), 1) if done else None,
        "view_overhead_s_median": _median(r.get("view_overhead_s") for r in done),
        "ok": len(done) == runs
        and all(m <= tol_mm for m in errs_mm)
        and all(a <= tol_deg for a in errs_deg),
    }
    return {"summary": summary, "runs": rows}


def _median(values: Any) -> float | None:
    vs = [float(v) for v in values if v is not None]
    return round(statistics.median(vs), 3) if vs else None


def _loadavg() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def run(config: str, runs: int, load: int, views: int | None, as_json: bool) -> int:
    """``uvd soak``: exit 0 when every run ended DONE with every lamp-on sample within the
    lamp-on rule's tolerances, 1 otherwise, 2 for bad arguments."""
    if not 1 <= runs <= 1000:
        raise ConfigError(f"--runs {runs}: allowed 1 to 1000")
    if not 0 <= load <= 64:
        raise ConfigError(f"--load {load}: allowed 0 to 64 busy processes")
    if not Path(config).is_file():
        raise ConfigError(f"--config {config}: no such file")

    def say(msg: str) -> None:
        print(msg, file=sys.stderr if as_json else sys.stdout, flush=True)

    res = soak(config, runs, load, views, 1800.0, say)
    s = res["summary"]
    if as_json:
        print(json.dumps(res, indent=1))
    else:
        print(
            f"{s['done']} of {s['runs']} runs DONE ({config}, {load} busy processes beside, "
            f"load average {s['load_avg_median']}); not done: {s['not_done_by_kind'] or 'none'}"
        )
        print(
            f"lamp-on samples: farthest {s['lamp_err_mm_max']} mm from the standoff, "
            f"{s['lamp_err_deg_max']} deg off facing (the rule: {s['lamp_tolerance'][0]:g} mm, "
            f"{s['lamp_tolerance'][1]:g} deg); longest tick's own time {s['tick_own_ms_max']} ms"
        )
    return 0 if s["ok"] else 1
