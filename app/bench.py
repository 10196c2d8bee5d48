"""``uvd bench ...``: medians over many runs, printed as a table or as JSON."""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError


def _frames() -> list[tuple[str, Path, str]]:
    from app.config import SHARED_FRAMES, shared_frames_dir

    d = shared_frames_dir()
    out = [(p.removesuffix(".pcd"), d / p, prompt) for p, prompt in SHARED_FRAMES.items()]
    missing = [str(p) for _, p, _ in out if not p.is_file()]
    if missing:
        raise ConfigError(
            f"{missing[0]}: frame missing "
            "(it ships in tests/data/pcl; restore it with git checkout)"
        )
    return out


def bench_perception(runs: int, config: str | None) -> dict[str, Any]:
    """Each shared frame through the config's perception at both segmenter precisions, fp32
    and int8, their runs interleaved (one fp32 pass, one int8 pass, ...) so that a change of
    machine load falls on both alike. A case per frame and precision; int8 is left out, with
    a note, when its encoder has not been made (``uvd fetch-models`` makes it)."""
    from app.config import load_config
    from app.models import build_segmenter
    from app.perceive import PerceptionStack, build_stack, perceive
    from drivers.frame_files import load_frame
    from uvd.errors import ModelFileError

    cfg = load_config(config)
    stack = build_stack(cfg)
    stacks: dict[str, PerceptionStack] = {}
    notes: list[str] = []
    for prec in ("fp32", "int8"):
        try:
            seg = build_segmenter(cfg.perception.segmenter, prec)
        except ModelFileError as e:
            if prec == cfg.perception.segmenter.precision:
                raise
            notes.append(f"{prec} left out: {e}")
            continue
        stacks[prec] = PerceptionStack(stack.detector, seg, stack.model_files)
    cases = []
    for name, path, prompt in _frames():
        frame = load_frame(path, T_base_camera=cfg.camera.transform())
        results: dict[str, list[Any]] = {}
        for prec, st in stacks.items():
            perceive(frame, prompt, st, cfg)  # warm-up: first ONNX runs allocate
            results[prec] = []
        for _ in range(runs):
            for prec, st in stacks.items():
                results[prec].append(perceive(frame, prompt, st, cfg))
        for prec, rs in results.items():
            stages = {k: statistics.median(r.stages_ms[k] for r in rs) for k in rs[0].stages_ms}
            cases.append(
                {
                    "name": name,
                    "precision": prec,
                    "encoder": str(stacks[prec].segmenter.encoder_path),
                    "runs": runs,
                    "total_ms": round(statistics.median(r.total_ms for r in rs), 1),
                    "stages_ms": {k: round(v, 1) for k, v in stages.items()},
                    "boxes": len(rs[0].target_detections) + len(rs[0].fine_detections),
                }
            )
    return {"cases": cases, "notes": notes}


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
        cases.append(
            (
                name,
                CloudIn(r.target_cloud.points, r.target_cloud.pixel_index),
                CloudIn(r.nontarget_cloud.points, r.nontarget_cloud.pixel_index),
                (f.height, f.width),
                np.zeros(3),
                f.intrinsics.fx,
            )
        )
    sc = table_scene(1280, 720, seed=0)
    pts = sc.frame.points_camera().reshape(-1, 3)
    ok = sc.frame.valid_depth().reshape(-1)
    lab = sc.labels.reshape(-1)
    ti, ni = np.flatnonzero(ok & (lab == TABLE)), np.flatnonzero(ok & (lab == OBJECT))
    cases.append(
        (
            "synthetic_table_1280x720",
            CloudIn(pts[ti].astype(np.float64), ti),
            CloudIn(pts[ni].astype(np.float64), ni),
            (720, 1280),
            np.zeros(3),
            sc.frame.intrinsics.fx,
        )
    )
    return cases


def _angle_deg(a: Any, b: Any) -> float:
    """Largest angle (degrees) between matching rows of two arrays of unit vectors."""
    import numpy as np

    if len(a) == 0:
        return 0.0
    return float(np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0))).max())


def bench_selection(runs: int, config: str | None) -> dict[str, Any]:
    """uvd's fast path (image SOR) and its exact path (``sor_method: exact``, Open3D's own
    SOR decision from an exact k-NN) against ``selection.pipeline.select_open3d``, which does
    the same work with Open3D: the three timed in turn, run after run (interleaved, so all see
    the same machine load). ``speedup``: Open3D / fast path (the approximation's gain);
    ``speedup_exact``: Open3D / exact path (the same algorithm, faster)."""
    import numpy as np

    from app.config import load_config
    from selection.pipeline import select_cleaning_points, select_open3d

    sc = load_config(config).selection
    exact = sc.model_copy(update={"sor_method": "exact"})
    out = []
    for name, t, nt, shape, origin, focal in _selection_cases(config):
        select_cleaning_points(t, nt, shape, origin, focal, sc)  # warm-up (compiled kernels)
        select_cleaning_points(t, nt, shape, origin, focal, exact)
        ms: dict[str, list[float]] = {"fast": [], "exact": [], "open3d": []}
        for _ in range(runs):
            t0 = time.perf_counter()
            sel = select_cleaning_points(t, nt, shape, origin, focal, sc)
            ms["fast"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            sel_x = select_cleaning_points(t, nt, shape, origin, focal, exact)
            ms["exact"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            ref_idx, ref_nrm = select_open3d(t, nt, origin, sc)
            ms["open3d"].append((time.perf_counter() - t0) * 1e3)
        f, x, r = (statistics.median(ms[k]) for k in ("fast", "exact", "open3d"))
        # normals at the points both chose (the indices are into the same target cloud)
        common, ia, ib = np.intersect1d(sel_x.target_index, ref_idx, return_indices=True)
        out.append(
            {
                "name": name,
                "points_in": len(t.points) + len(nt.points),
                "runs": runs,
                "ours_ms": round(f, 1),
                "exact_ms": round(x, 1),
                "open3d_ms": round(r, 1),
                "speedup": round(r / f, 1),
                "speedup_exact": round(r / x, 2),
                "cleaning_points": len(sel.points),
                "cleaning_points_exact": len(sel_x.points),
                "cleaning_points_open3d": len(ref_idx),
                "same_count": len(sel.points) == len(ref_idx),
                "same_count_exact": len(sel_x.points) == len(ref_idx),
                "same_points_exact": bool(len(common) == len(ref_idx) == len(sel_x.target_index)),
                "normal_angle_deg_max_exact": round(_angle_deg(sel_x.normals[ia], ref_nrm[ib]), 2),
            }
        )
    return {"cases": out}


def bench_table_points(spacing: float = 0.07) -> Any:
    """The planning benchmark: a 1.2 m x 0.6 m table, its near edge 0.5 m from the arm base,
    points ``spacing`` apart on its top (z = 0, the base's mounting height)."""
    import numpy as np

    xs = np.arange(0.5 + spacing / 2, 1.1, spacing)
    ys = np.arange(-0.6 + spacing / 2, 0.6, spacing)
    x, y = np.meshgrid(xs, ys)
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def bench_planning(runs: int, config: str | None) -> dict[str, Any]:
    import time

    import numpy as np

    from app.config import load_config
    from app.tsp_reference import reference_path
    from planning.config import BoxObstacle
    from planning.ik import LampIk
    from planning.ordering import path_length, tsp
    from planning.planner import build_arm, plan
    from planning.stop_and_go import stop_and_go_lp, stop_and_go_speed_cap, stop_and_go_uniform

    base = load_config(config).planning
    table = BoxObstacle(name="table", size_m=(0.6, 1.2, 0.05), center_m=(0.8, 0.0, -0.026))
    cfg = base.model_copy(update={"obstacles": (*base.obstacles, table)})
    pts = bench_table_points()
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    arm = build_arm(cfg)
    plan(
        pts, nrm, cfg, arm=arm
    )  # warm-up: the compiled kernels load (or compile, once per install)
    plans, totals = [], []
    for _ in range(runs):
        t0 = time.perf_counter()
        plans.append(plan(pts, nrm, cfg, arm=arm))
        totals.append((time.perf_counter() - t0) * 1e3)
    p = plans[-1]
    stages = {
        k: round(statistics.median(pl.timings_ms[k] for pl in plans), 1) for k in p.timings_ms
    }
    # IK per waypoint, along the planned order, each seeded by the previous solution
    ik = LampIk(arm)
    ik_us = []
    for _ in range(runs):
        seed = p.waypoints[0].q
        for w in p.waypoints:
            t0 = time.perf_counter()
            r = ik.solve(w.target.position, w.target.axis, seed)
            ik_us.append((time.perf_counter() - t0) * 1e6)
            seed = r.q
    # the user's alternative with the same dose goal: the same order, hops rest-to-rest with
    # the lamp off, the same transitions; at each waypoint the lamp at rest, dosing the same
    # samples: a dwell per waypoint from a linear programme (the fair baseline, the same kind
    # of optimisation as the sweep's), and one dwell for all (what a user would set by hand)
    stop_and_go_dose = stop_and_go_uniform_dose = None
    if p.dose is not None:
        for sg in (stop_and_go_lp(p, cfg), stop_and_go_uniform(p, cfg)):
            s = sg.summary()
            s["ratio"] = round(sg.duration_s / p.trajectory.duration_s, 2)
            s["lamp_on_ratio"] = round(sg.lamp_on_s / p.dose.lamp_on_s, 2)
            if sg.method == "lp":
                stop_and_go_dose = s
            else:
                s["dwell_s_per_point"] = s["dwell_s_mean"]
                stop_and_go_uniform_dose = s
    speeds = []
    from planning.config import DoseConfig

    for v in (0.05, 0.10, 0.20):
        # issue 4's comparison: the speed cap alone (no dose model), the same rest per point
        c = cfg.model_copy(update={"max_lamp_speed_m_s": v, "dose": DoseConfig(enabled=False)})
        pv = plan(pts, nrm, c, arm=arm)
        b = stop_and_go_speed_cap(pv, c)
        speeds.append(
            {
                "max_lamp_speed_m_s": v,
                "duration_s": round(pv.trajectory.duration_s, 1),
                "stop_and_go_s": round(b, 1),
                "ratio": round(b / pv.trajectory.duration_s, 2),
            }
        )
    rng = np.random.default_rng(0)
    tsp_cases = []
    for _ in range(5):
        q = rng.uniform(0, 1, (200, 3)) * [1.2, 0.6, 0.02]
        ts = []
        for _ in range(runs):
            t0 = time.perf_counter()
            o = tsp(q, start=np.zeros(3))
            ts.append((time.perf_counter() - t0) * 1e3)
        ref = reference_path(q, int(o[0]), seconds=2.0)
        tsp_cases.append(
            {"ms": statistics.median(ts), "gap": path_length(q, o) / path_length(q, ref) - 1}
        )
    return {
        "points": len(pts),
        "waypoints": len(p.waypoints),
        "unreachable": len(p.unreachable),
        "strokes": len(p.strokes),
        "plan_ms": round(statistics.median(totals), 1),
        "stages_ms": stages,
        "ik_us_per_waypoint": round(statistics.median(ik_us), 1),
        "duration_s": round(p.trajectory.duration_s, 1),
        "dose": p.dose.summary() if p.dose is not None else None,
        "stop_and_go_dose": stop_and_go_dose,
        "stop_and_go_uniform_dose": stop_and_go_uniform_dose,
        "lamp_speeds": speeds,
        "tsp_200": {
            "ms_median": round(statistics.median(c["ms"] for c in tsp_cases), 1),
            "gap_to_reference_max": round(max(c["gap"] for c in tsp_cases), 4),
            "gap_to_reference_median": round(statistics.median(c["gap"] for c in tsp_cases), 4),
        },
    }


#: ``uvd bench planning``'s sizes: a large surface (the 1.2 x 0.6 m table) at finer spacing.
SCALE_SIZES = (150, 500, 1500, 5000)


def scale_points(n: int) -> Any:
    """About ``n`` points on the benchmark table, on a square grid (spacing sqrt(A / n))."""
    return bench_table_points(float((0.6 * 1.2 / n) ** 0.5))


def _scale_case(n: int, config: str | None) -> dict[str, Any]:
    """One plan of about ``n`` points after a warm-up plan, in this process (run by
    :func:`bench_planning_scale` in a fresh one, so that its peak memory is its own)."""
    import resource
    import time

    import numpy as np

    from app.config import load_config
    from planning.config import BoxObstacle
    from planning.planner import build_arm, plan

    base = load_config(config).planning
    table = BoxObstacle(name="table", size_m=(0.6, 1.2, 0.05), center_m=(0.8, 0.0, -0.026))
    cfg = base.model_copy(update={"obstacles": (*base.obstacles, table)})
    arm = build_arm(cfg)
    warm = bench_table_points()
    plan(warm, np.tile([0.0, 0.0, 1.0], (len(warm), 1)), cfg, arm=arm)  # kernels loaded
    pts = scale_points(n)
    t0, c0 = time.perf_counter(), time.process_time()
    p = plan(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), cfg, arm=arm)
    ms = (time.perf_counter() - t0) * 1e3
    cpu_s = time.process_time() - c0  # all threads: on a loaded machine, nearer a quiet wall
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {
        "points": len(pts),
        "spacing_mm": round(1e3 * (0.6 * 1.2 / n) ** 0.5, 1),
        "plan_ms": round(ms, 1),
        "plan_cpu_s": round(cpu_s, 2),
        "stages_ms": {k: round(v, 1) for k, v in p.timings_ms.items()},
        "peak_rss_mb": round(rss, 1),
        "unreachable": len(p.unreachable),
        "duration_s": round(p.trajectory.duration_s, 1),
        "covered_fraction": p.dose.summary()["covered_fraction"] if p.dose else None,
    }


def bench_planning_scale(
    config: str | None, sizes: tuple[int, ...] = SCALE_SIZES
) -> list[dict[str, Any]]:
    """Plan time and peak memory per size, each size in a fresh process (a process's peak
    resident memory only grows: one per size is the honest figure)."""
    import json
    import subprocess
    import sys

    out = []
    for n in sizes:
        code = (
            "import json, sys; from app.bench import _scale_case; "
            f"print(json.dumps(_scale_case({int(n)}, {config!r})))"
        )
        r = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=1800
        )
        if r.returncode != 0:
            tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
            raise ConfigError(f"bench planning: the {n}-point plan failed ({tail})")
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return out


def bench_streaming(
    seconds: float, config: str | None, with_perception: bool = True
) -> dict[str, Any]:
    """Stream a smooth trajectory at 500 Hz to the simulator while perception runs."""
    import threading

    import numpy as np

    from drivers.arm import UrRtdeArm
    from drivers.ursim.launch import SimulatorProcess

    stop = threading.Event()
    loops = [0]

    def perceive_loop() -> None:
        from app.config import load_config
        from app.perceive import build_stack, perceive
        from drivers.frame_files import load_frame

        cfg = load_config(config)
        stack = build_stack(cfg)
        name, path, prompt = _frames()[1]
        frame = load_frame(path)
        while not stop.is_set():
            perceive(frame, prompt, stack, cfg)
            loops[0] += 1

    from app.config import load_config

    sim_cfg = load_config(config).sim
    host = "127.0.0.11"
    with SimulatorProcess(host) as sim:
        # the simulator's tolerances (sim.stale_state_s, sim.watchdog_hz), as in a dry run:
        # its Python loop can pause where a controller would not; the benchmark counts the
        # late periods instead of stopping at the first one
        arm = UrRtdeArm(
            host, lamp_output=0, stale_s=sim_cfg.stale_state_s, watchdog_hz=sim_cfg.watchdog_hz
        )
        arm.connect()
        q0 = np.array(arm.state().q)
        t = np.arange(0.0, seconds, 0.002)
        # a smooth sweep on every joint, well inside the limits
        amp = np.array([0.3, 0.15, 0.2, 0.3, 0.3, 0.5])
        q = q0 + np.sin(2 * np.pi * 0.1 * t)[:, None] * amp
        lamp = np.sin(2 * np.pi * 0.05 * t) > 0
        worker = threading.Thread(target=perceive_loop, daemon=True)
        if with_perception:
            worker.start()
            time.sleep(3.0)  # models loaded, perception at full load before the stream starts
        sim.fault("reset_stats")
        try:
            steal0 = _steal_ms()
            # the per-cycle checks as a clean stream has them: the lamp gate over 500
            # targets (FK of the measured q and the lamp rule every cycle), tracking
            res = arm.execute(t, q, lamp, checks=_bench_checks(load_config(config)))
            steal = _steal_ms() - steal0
            st = sim.state()
            floor = _timer_floor(seconds)  # the same machine and load, no stream
        finally:
            stop.set()
            if worker.is_alive():
                worker.join(30.0)
            arm.disconnect()
    served = np.asarray(st["servo_log"])  # controller cycles that served a new command
    arrivals = np.asarray(st["arrival_log"])  # when each command was read off the socket
    periods = np.diff(arrivals) * 1e3
    span = int(round((served[-1] - served[0]) / 0.002)) + 1 if len(served) else 0
    return {
        "cycles": int(len(served)),
        "commanded": int(res.cycles),
        # controller cycles, from the first command served to the last (the settle after
        # the trajectory included), that found no new command
        "missed": int(max(0, span - len(served))),
        "period_ms": {
            "p50": round(float(np.median(periods)), 3),
            "p99": round(float(np.percentile(periods, 99)), 3),
            "max": round(float(periods.max()), 3),
        },
        "tracking_error_rad_max": round(float(st["servo_err_max"]), 5),
        # the driver's per-cycle checks (FK + lamp gate over 500 targets, tracking,
        # speed scaling, lamp read-back), as it timed them, us
        "checks_us": {"p50": round(res.checks_us_p50, 1), "max": round(res.checks_us_max, 1)},
        "perception_runs_meanwhile": loops[0],
        # the driver's own loop, as it timed itself
        "driver": {
            "late_cycles": res.late_cycles,
            "period_ms_p99": round(res.period_ms_p99, 3),
            "period_ms_max": round(res.period_ms_max, 3),
        },
        # the same wait with no work, same priority and load: what the machine itself takes
        "timer_floor": floor,
        # CPU time the hypervisor took from this virtual machine during the stream (/proc/stat)
        "steal_ms_during_stream": round(steal, 1),
    }


def _bench_checks(cfg: Any) -> Any:
    """The stream checks of a clean stream with 500 targets on a 0.7 m square table."""
    import numpy as np

    from app.preflight import stream_checks

    g = np.linspace(-0.35, 0.35, 23)
    pts = np.array([[0.8 + x, y, 0.0] for x in g for y in g])[:500]
    return stream_checks(cfg, True, (pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))))


def _steal_ms() -> float:
    """Steal time of all CPUs so far (ms; 0 where /proc/stat has none)."""
    import os

    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return float(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK") if len(fields) > 8 else 0.0
    except (OSError, ValueError):
        return 0.0


def _timer_floor(seconds: float) -> dict[str, Any]:
    import multiprocessing as mp

    from drivers.arm import PERIOD_S, RT_PRIORITY
    from drivers.rt import timer_floor

    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=timer_floor, args=(seconds, PERIOD_S, RT_PRIORITY, b), daemon=True)
    p.start()
    late, n, worst = a.recv() if a.poll(seconds + 30.0) else (-1, 0, float("nan"))
    p.join(5.0)
    return {
        "cycles": n,
        "late_cycles": late,
        "lateness_ms_max": round(worst, 3),
        "seconds": seconds,
    }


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


def _print_json(res: dict[str, Any]) -> int:
    """The benchmarks' machine-readable form: one JSON object, the last line printed."""
    print(json.dumps(res))
    return 0


def bench_summary(runs: int | None, config: str | None, load: str = "perception") -> dict[str, Any]:
    """Every benchmark, each with its own default runs (or ``runs``), as one list of rows:
    what is measured, ours, the alternative a user would otherwise pick, their ratio."""
    rows: list[dict[str, Any]] = []

    def row(
        bench: str, measure: str, ours: Any, alt: Any = None, ratio: Any = None, goal: str = ""
    ) -> None:
        rows.append(
            {
                "bench": bench,
                "measure": measure,
                "ours": ours,
                "alternative": alt,
                "ratio": ratio,
                "goal": goal,
            }
        )

    t0 = time.monotonic()
    per = bench_perception(runs or 10, config)
    for c in per["cases"]:
        row(
            "perception",
            f"{c['name']} ({c['precision']}): whole pass (ms)",
            c["total_ms"],
            goal="",
        )
    sel = bench_selection(runs or 20, config)
    for c in sel["cases"]:
        row(
            "selection",
            f"{c['name']}: fast path (ms) vs Open3D, an approximation",
            c["ours_ms"],
            c["open3d_ms"],
            c["speedup"],
            ">= 10x; <= 30 ms at 640x480",
        )
        row(
            "selection",
            f"{c['name']}: exact path (ms) vs Open3D, same algorithm",
            c["exact_ms"],
            c["open3d_ms"],
            c["speedup_exact"],
            "",
        )
    pl = bench_planning(runs or 5, config)
    row(
        "planning", f"{pl['points']}-point table: whole plan (ms)", pl["plan_ms"], goal="<= 1000 ms"
    )
    row("planning", "IK per waypoint (us)", pl["ik_us_per_waypoint"], goal="<= 100 us")
    ts = pl["tsp_200"]
    row(
        "planning",
        "TSP 200 points (ms) / gap to OR-Tools",
        ts["ms_median"],
        f"{100 * ts['gap_to_reference_max']:.2f}% max",
        goal="<= 50 ms, <= 3%",
    )
    if pl.get("stop_and_go_dose"):
        for key, what in (
            ("stop_and_go_dose", "a dwell per point (LP)"),
            ("stop_and_go_uniform_dose", "one dwell for all"),
        ):
            sd = pl[key]
            row(
                "planning",
                f"duration, same dose (s) vs stop-and-go, {what}",
                pl["duration_s"],
                sd["duration_s"],
                sd["ratio"],
                ">= 2x" if key == "stop_and_go_dose" else "",
            )
    for sp in pl["lamp_speeds"]:
        row(
            "planning",
            f"no dose model, {sp['max_lamp_speed_m_s']} m/s (s) vs stop-and-go, equal rest",
            sp["duration_s"],
            sp["stop_and_go_s"],
            sp["ratio"],
            "",
        )
    if pl.get("dose"):
        dz = pl["dose"]
        row(
            "planning",
            "dose: lamp on (s) vs lower bound D A / P",
            dz["lamp_on_s"],
            dz["lower_bound_s"],
            dz["lamp_on_over_lower_bound"],
            f"covered {100 * dz['covered_fraction']:.2f}%",
        )
    st = bench_streaming(
        60.0 if runs is None or runs >= 10 else 6.0 * runs, config, load == "perception"
    )
    row(
        "streaming",
        f"500 Hz, {st['cycles']} cycles: missed / p99 period (ms)",
        st["missed"],
        st["period_ms"]["p99"],
        goal="0 missed, p99 <= 3 ms",
    )
    row(
        "streaming",
        "late cycles: the driver's loop / a bare timer loop, same load",
        st["driver"]["late_cycles"],
        st["timer_floor"]["late_cycles"],
        goal="",
    )
    return {"rows": rows, "seconds": round(time.monotonic() - t0, 1)}


def run(
    what: str | None,
    as_json: bool,
    runs: int | None,
    config: str | None,
    load: str = "perception",
    baseline: bool = False,
) -> int:
    if runs is not None and runs < 1:
        raise ConfigError(f"--runs: {runs} is out of range (allowed: >= 1)")
    if what is None:
        res = bench_summary(runs, config, load)
        if as_json:
            return _print_json(res)
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"uvd bench: every benchmark ({res['seconds']:.0f} s)")
        for col in ("bench", "measure", "ours", "alternative", "ratio", "goal"):
            t.add_column(col, justify="left" if col in ("bench", "measure", "goal") else "right")
        for r in res["rows"]:
            t.add_row(
                *(
                    ("" if r[k] is None else (f"{r[k]}x" if k == "ratio" else str(r[k])))
                    for k in ("bench", "measure", "ours", "alternative", "ratio", "goal")
                )
            )
        Console(width=140).print(t)
        return 0
    if what == "calibration":  # dry hand-eye calibrations, 3 seeds (issue 18): app/calibrate.py
        from app.calibrate import bench as bench_calibration
        from app.calibrate import bench_standoff, print_bench, print_standoff

        if baseline:  # a kiosk dry run without calibration beside one with it
            res = bench_standoff(config)
            if as_json:
                return _print_json(res)
            print_standoff(res)
            return 0
        res = bench_calibration(runs or 3, config)
        if as_json:
            return _print_json(res)
        print_bench(res)
        return 0
    if runs is None:
        runs = {"selection": 20, "planning": 5}.get(what, 10)
    if runs < 1:
        raise ConfigError(f"--runs: {runs} is out of range (allowed: >= 1)")
    if what == "fleet":  # fleet-sim -> router -> dashboard (issue 19): app/fleet/bench.py
        from app.fleet.bench import bench_fleet, print_table

        res = bench_fleet()
        if as_json:
            return _print_json(res)
        print_table(res)
        return 0
    if what == "coverage":  # one view of each shipped scene (issue 15): app/coverage.py
        from app.coverage import bench_coverage

        res = bench_coverage(baseline, [config] if config else None)
        if as_json:
            return _print_json(res)
        from app.coverage import print_cases

        print_cases(res)
        return 0
    if what == "coverage-bound":  # the ceiling under a bound on the objects' dose (issue 15)
        from app.coverage_bound import bench_bound, print_bound

        res = bench_bound(config)
        if as_json:
            return _print_json(res)
        print_bound(res)
        return 0
    if what == "perception":
        res = bench_perception(runs, config)
        if as_json:
            return _print_json(res)
        else:
            _print_table(
                f"perception, median of {runs} runs (ms), fp32 and int8 encoder interleaved",
                [{**c, "name": f"{c['name']} ({c['precision']})"} for c in res["cases"]],
            )
            for note in res["notes"]:
                print(note)
        return 0
    if what == "selection":
        res = bench_selection(runs, config)
        if as_json:
            return _print_json(res)
        from rich.console import Console
        from rich.table import Table

        t = Table(
            title=(
                f"selection (Algorithm 1), median of {runs} runs, same inputs, one process; "
                "Open3D: the same steps and work (normals at the chosen points only)"
            )
        )
        for col in (
            "case",
            "points in",
            "fast ms",
            "exact ms",
            "Open3D ms",
            "Open3D / exact",
            "Open3D / fast",
            "points (fast / exact / Open3D)",
        ):
            t.add_column(col, justify="left" if col == "case" else "right")
        for c in res["cases"]:
            t.add_row(
                c["name"],
                str(c["points_in"]),
                f"{c['ours_ms']:.1f}",
                f"{c['exact_ms']:.1f}",
                f"{c['open3d_ms']:.1f}",
                f"{c['speedup_exact']:.2f}x",
                f"{c['speedup']:.1f}x",
                f"{c['cleaning_points']} / {c['cleaning_points_exact']} / "
                f"{c['cleaning_points_open3d']}",
            )
        Console(width=150).print(t)
        print(
            "exact: uvd's exact path (sor_method: exact), the same algorithm as Open3D's; "
            "fast: the default image-space SOR, an approximation"
        )
        return 0
    if what == "streaming":
        res = bench_streaming(
            60.0 if runs is None or runs >= 10 else 6.0 * runs, config, load == "perception"
        )
        if as_json:
            return _print_json(res)
        per, drv, floor = res["period_ms"], res["driver"], res["timer_floor"]
        print(
            "streaming 500 Hz to the simulator, as it saw the commands: "
            f"{res['cycles']} cycles, {res['missed']} missed, period p50 {per['p50']} ms, "
            f"p99 {per['p99']} ms, max {per['max']} ms; "
            f"tracking error max {res['tracking_error_rad_max']} rad; "
            f"{res['perception_runs_meanwhile']} perception runs meanwhile; the driver's loop: "
            f"{drv['late_cycles']} late, max {drv['period_ms_max']} ms; a bare timer loop, "
            f"same load and time: {floor['late_cycles']} late of {floor['cycles']}, "
            f"max {floor['lateness_ms_max']} ms; CPU time taken by the hypervisor during the "
            f"stream: {res['steal_ms_during_stream']} ms"
        )
        return 0
    if what == "planning":
        res = bench_planning(runs, config)
        res["scale"] = bench_planning_scale(config)
        if as_json:
            return _print_json(res)
        else:
            from rich.console import Console
            from rich.table import Table

            t = Table(
                title=(
                    f"planning: 1.2 x 0.6 m table, {res['points']} points 70 mm apart, "
                    f"median of {runs} runs"
                )
            )
            t.add_column("measure")
            t.add_column("value", justify="right")
            t.add_row(
                "waypoints / unreachable / strokes",
                f"{res['waypoints']} / {res['unreachable']} / {res['strokes']}",
            )
            t.add_row("whole plan (ms)", f"{res['plan_ms']:.0f}")
            for k, v in res["stages_ms"].items():
                t.add_row(f"  {k} (ms)", f"{v:.1f}")
            t.add_row("IK per waypoint (us)", f"{res['ik_us_per_waypoint']:.0f}")
            dz = res.get("dose")
            if dz:
                t.add_row(
                    f"dose {dz['required_mJ_cm2']:g} mJ/cm^2: area at >= D",
                    f"{100 * dz['covered_fraction']:.2f}%",
                )
                t.add_row(
                    "dose: overdose mean / max (x D)",
                    f"{dz['overdose_mean']} / {dz['overdose_max']}",
                )
                t.add_row(
                    "dose: lamp on / lower bound D A / P (s)",
                    f"{dz['lamp_on_s']} / {dz['lower_bound_s']} "
                    f"({dz['lamp_on_over_lower_bound']}x)",
                )
                t.add_row("duration with the dose model (s)", f"{res['duration_s']}")
                for key, what in (
                    ("stop_and_go_dose", "a dwell per point (LP)"),
                    ("stop_and_go_uniform_dose", "one dwell for all"),
                ):
                    sd = res[key]
                    t.add_row(
                        f"stop-and-go, same dose, {what}: dwell mean / max (s)",
                        f"{sd['dwell_s_mean']} / {sd['dwell_s_max']}",
                    )
                    t.add_row(
                        f"stop-and-go, {what}: lamp on / hops / duration (s)",
                        f"{sd['lamp_on_s']} / {sd['hops_s']} / {sd['duration_s']} "
                        f"({sd['ratio']}x ours)",
                    )
            for sp in res["lamp_speeds"]:
                t.add_row(
                    f"no dose model, cap {sp['max_lamp_speed_m_s']} m/s: ours / stop-and-go (s)",
                    f"{sp['duration_s']} / {sp['stop_and_go_s']} ({sp['ratio']}x)",
                )
            ts = res["tsp_200"]
            t.add_row(
                "TSP 200 points: ms / gap to OR-Tools (median, max)",
                f"{ts['ms_median']:.1f} / {100 * ts['gap_to_reference_median']:.2f}%, "
                f"{100 * ts['gap_to_reference_max']:.2f}%",
            )
            Console(width=110).print(t)
            sc = Table(title="planning at scale: the same table, finer spacing (one plan each)")
            for col in (
                "points",
                "spacing (mm)",
                "plan (s)",
                "CPU (s)",
                "peak memory (MB)",
                "covered",
            ):
                sc.add_column(col, justify="right")
            for c in res["scale"]:
                cov = c["covered_fraction"]
                sc.add_row(
                    str(c["points"]),
                    f"{c['spacing_mm']:.0f}",
                    f"{c['plan_ms'] / 1e3:.1f}",
                    f"{c['plan_cpu_s']:.1f}",
                    f"{c['peak_rss_mb']:.0f}",
                    "-" if cov is None else f"{100 * cov:.1f}%",
                )
            Console(width=110).print(sc)
        return 0
    raise ConfigError(
        f"bench: unknown benchmark '{what}' (allowed: perception, selection, planning, "
        "streaming, coverage, coverage-bound, fleet, calibration)"
    )
