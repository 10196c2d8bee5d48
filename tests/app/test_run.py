"""``uvd run`` end to end on the controller simulator, watched over Zenoh (loopback only).

The test process opens a Zenoh router on a free 127.0.0.1 port; the run and ``uvd monitor``
connect to it as clients (no multicast: nothing leaves loopback).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from app.status import SCHEMA_PATH

ORDER = [
    "IDLE",
    "CONNECT",
    "HOME",
    "CAPTURE",
    "PERCEIVE",
    "SELECT",
    "PLAN",
    "EXECUTE",
    "VERIFY",
    "DONE",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Router:
    """A Zenoh router on loopback recording every status, event and liveliness change."""

    def __init__(self) -> None:
        import zenoh

        self.port = free_port()
        c = zenoh.Config()
        c.insert_json5("mode", '"router"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        self.session = zenoh.open(c)
        self.lock = threading.Lock()
        self.status: list[tuple[float, dict[str, Any]]] = []
        self.events: list[dict[str, Any]] = []
        self.live: list[tuple[float, str, str]] = []
        self._subs = [
            self.session.declare_subscriber(
                "uvd/*/*/status",
                lambda s: self._add(self.status, (time.time(), json.loads(s.payload.to_string()))),
            ),
            self.session.declare_subscriber(
                "uvd/*/*/events",
                lambda s: self._add(self.events, json.loads(s.payload.to_string())),
            ),
            self.session.liveliness().declare_subscriber(
                "uvd/*/*/alive",
                lambda s: self._add(self.live, (time.time(), str(s.key_expr), str(s.kind))),
                history=True,
            ),
        ]

    def _add(self, where: list[Any], item: Any) -> None:
        with self.lock:
            where.append(item)

    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def router():
    r = Router()
    yield r
    r.close()


def run_config(tmp_path: Path, router: Router | None, host: str, **over: Any) -> Path:
    cfg: dict[str, Any] = {
        "run": {
            "site": "test",
            "robot_name": "r1",
            "runs_dir": str(tmp_path / "runs"),
            "capture": {"look_from_m": [0.45, 0.0, 0.8], "look_at_m": [0.78, 0.0, 0.0]},
        },
        "robot": {"interlock_input": 0},
        "sim": {
            "host": host,
            "scene": {"table_size_m": [0.45, 0.55], "table_center_m": [0.78, 0.0]},
        },
        "status": {
            "enabled": router is not None,
            "zenoh": {
                "mode": "client",
                "multicast_scouting": False,
                "connect": [router.endpoint()] if router else [],
            },
        },
    }
    for k, v in over.items():
        cfg.setdefault(k, {}).update(v)
    p = tmp_path / "run.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def uvd(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout
    )


def validator():
    import jsonschema

    return jsonschema.Draft202012Validator(json.loads(SCHEMA_PATH.read_text()))


@pytest.mark.slow
@pytest.mark.timing  # status at 10 Hz; streams in real time
def test_dry_run_publishes_every_state_in_order(tmp_path: Path, router: Router) -> None:
    cfg = run_config(tmp_path, router, "127.0.0.21")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "run", "--config", str(cfg), "--dry-run"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # while it runs: the run's summary answers a query, and the monitor lists the robot
    summary, monitor = None, None
    mon_cfg = tmp_path / "monitor.yaml"
    mon_cfg.write_text(
        yaml.safe_dump(
            {
                "status": {
                    "zenoh": {
                        "mode": "client",
                        "multicast_scouting": False,
                        "connect": [router.endpoint()],
                    }
                }
            }
        )
    )
    deadline = time.time() + 200
    while time.time() < deadline and proc.poll() is None:
        with router.lock:
            executing = any(m["state"] == "EXECUTE" for _, m in router.status)
        if executing and summary is None:
            replies = list(router.session.get("uvd/test/r1/run", timeout=5.0))
            summary = json.loads(replies[0].ok.payload.to_string())
            mon = uvd(
                "monitor", "--once", "--json", "--wait", "1.5", "--config", str(mon_cfg), timeout=60
            )
            assert mon.returncode == 0, mon.stderr
            monitor = json.loads(mon.stdout.strip().splitlines()[-1])
        time.sleep(0.1)
    out, err = proc.communicate(timeout=60)
    t_exit = time.time()
    assert proc.returncode == 0, out + err
    run_dir = Path(out.strip().splitlines()[-1])  # the last line is the run folder
    assert (run_dir / "report.html").is_file()

    v = validator()
    with router.lock:
        status = list(router.status)
        events = list(router.events)
    states = [m["state"] for _, m in status]
    seen = [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]]
    assert seen == ORDER
    for _, m in status:
        v.validate(m)
        assert m["schema"] == "uvd.status/1" and m["site"] == "test" and m["robot"] == "r1"
    for e in events:
        v.validate(e)
    transitions = [(e["from"], e["to"]) for e in events if e["kind"] == "transition"]
    assert transitions == list(zip(ORDER[:-1], ORDER[1:], strict=True))
    # at least 10 Hz during motion, with no stall: on the publisher's clock (the time each
    # message carries), so the test process's own scheduling under load is not measured. A
    # few gaps may be stretched by the machine (the hypervisor took 150 ms of CPU during one
    # 60 s stream here, and one run saw a single 155 ms gap; a loaded CI machine keeps the
    # tick thread from a CPU now and then): 1 in 100 gaps over 120 ms, none over 300 ms. A
    # stalled publisher misses far more than that
    t_exec = [m["time"] for _, m in status if m["state"] == "EXECUTE"]
    assert len(t_exec) > 20 and (len(t_exec) - 1) / (t_exec[-1] - t_exec[0]) >= 10.0
    gaps = np.diff(t_exec)
    long_gaps = int((gaps > 0.12).sum())
    assert gaps.max() < 0.3 and long_gaps <= max(1, len(gaps) // 100), np.sort(gaps)[-5:]
    # progress rises to 1 with every point done, the lamp was on during EXECUTE only
    final = status[-1][1]
    assert final["progress"] == 1.0 and final["points_done"] == final["points_total"] > 0
    assert any(m["lamp"] for _, m in status if m["state"] == "EXECUTE")
    assert not any(m["lamp"] for _, m in status if m["state"] != "EXECUTE")
    # the queryable answered during the run; the monitor saw the robot online in EXECUTE
    assert (
        summary is not None and summary["state"] == "EXECUTE" and summary["run_dir"] == str(run_dir)
    )
    v.validate(summary)
    assert monitor is not None
    (robot,) = [r for r in monitor["robots"] if r["robot"] == "r1"]
    assert robot["online"] and robot["state"] == "EXECUTE" and robot["site"] == "test"
    # the liveliness token went away when the program ended
    time.sleep(0.5)
    with router.lock:
        kinds = [(k, when) for when, key, k in router.live if key == "uvd/test/r1/alive"]
    assert kinds[0][0].endswith("PUT") and kinds[-1][0].endswith("DELETE")
    assert kinds[-1][1] - t_exit < 2.0
    # the run folder: outputs of every stage, a job record, the lamp off at the end
    for f in (
        "capture/color.png",
        "perception/overlay.png",
        "perception/cleaning_points.csv",
        "plan/plan.json",
        "plan/trajectory.npz",
        "log.txt",
        "config.yaml",
        "simulator.json",
    ):
        assert (run_dir / f).is_file(), f
    sim = json.loads((run_dir / "simulator.json").read_text())
    assert sim["dout"] & 1 == 0
    assert any(bits & 1 for _, bits in sim["dout_log"])  # the lamp was switched on, then off
    # the dose: planned for the perceived surface, shown in the report, printed by the run
    dose = json.loads((run_dir / "plan" / "plan.json").read_text())["dose"]
    # (a small scene cut up by its objects: samples beside the stroke ends next to the buffer
    # zone stay short of D, 96% measured; the benchmark table reaches 99.96%)
    assert dose["covered_fraction"] >= 0.9 and dose["lamp_on_s"] >= dose["lower_bound_s"] > 0
    assert (run_dir / "plan" / "dose.png").is_file() and "UV dose" in (
        run_dir / "report.html"
    ).read_text()
    assert "dose (plan):" in out
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["outcome"] == "DONE" and meta["points_done"] == meta["points_planned"] > 0
    jobs = uvd("jobs", "--runs-dir", str(tmp_path / "runs"), "--json", timeout=60)
    (job,) = json.loads(jobs.stdout)
    assert (
        job["run_id"] == run_dir.name
        and job["outcome"] == "DONE"
        and job["points_done"] == meta["points_done"]
    )


@pytest.mark.slow
@pytest.mark.timing  # the lamp off within a controller cycle
def test_protective_stop_faults_with_lamp_off_and_resume_completes(
    tmp_path: Path, router: Router
) -> None:
    cfg = run_config(tmp_path, router, "127.0.0.22")
    # 30% of the trajectory: 10 s into its first lamp-on sweep of 16 s (5 % to 52 %), so the
    # stop comes while the lamp is on whatever the lag of the injection under load
    r = uvd("run", "--config", str(cfg), "--dry-run", "--inject", "protective-stop@0.3")
    assert r.returncode == 3, r.stdout + r.stderr
    run_dir = Path(r.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["outcome"] == "FAULT" and meta["faults"][0]["kind"] == "protective-stop"
    assert meta["faults"][0]["state"] == "EXECUTE"
    # the controller's own record: the lamp output is low after the fault
    sim = json.loads((run_dir / "simulator.json").read_text())
    assert sim["dout"] & 1 == 0
    tr = np.load(run_dir / "plan" / "trajectory.npz")
    k = int(np.searchsorted(tr["t"], 0.3 * tr["t"][-1]))
    assert tr["lamp"][k - 1000 : k + 1000].all(), "the plan's lamp is not on 2 s around 30%"
    (fault_t,) = [t for t, what in sim["fault_log"] if what == "protective stop"]
    before = [bits for t, bits in sim["dout_log"] if t < fault_t]
    after = [(t, bits) for t, bits in sim["dout_log"] if t >= fault_t]
    # the lamp was on when the stop came, and its output went low within 10 ms (5 cycles)
    assert before and before[-1] & 1, sim["dout_log"]
    assert after and after[0][1] & 1 == 0 and after[0][0] - fault_t < 0.01, (fault_t, after)
    with router.lock:
        states = [m["state"] for _, m in router.status]
        faults = [e for e in router.events if e["kind"] == "fault"]
    assert states[-1] == "FAULT" and faults[0]["fault"] == "protective-stop"
    prog = json.loads((run_dir / "progress.json").read_text())
    done_before = set(prog["done"])
    total = prog["points"]
    assert 0 < len(done_before) < total

    r2 = uvd("run", "--resume", str(run_dir))
    assert r2.returncode == 0, r2.stdout + r2.stderr
    assert Path(r2.stdout.strip().splitlines()[-1]) == run_dir
    meta2 = json.loads((run_dir / "run.json").read_text())
    assert meta2["outcome"] == "DONE" and meta2["attempts"] == 2
    prog2 = json.loads((run_dir / "progress.json").read_text())
    assert len(prog2["done"]) + len(prog2["unreachable"]) == total
    # the resumed plan visits only the points not yet done: no dose repeated
    from app.plan_cmd import read_points_csv

    pts, _ = read_points_csv(run_dir / "perception" / "cleaning_points.csv")
    plan2 = json.loads((run_dir / "plan-2" / "plan.json").read_text())
    visited = {tuple(np.round(w["source_point"], 5)) for w in plan2["waypoints"]}
    assert len(plan2["waypoints"]) == total - len(done_before) - len(prog["unreachable"])
    assert not visited & {tuple(np.round(pts[i], 5)) for i in done_before}
    # the resumed run skipped capture and perception, and went straight to planning
    trans = meta2["history"][-1]["transitions"]
    assert [t["dst"] for t in trans] == ["CONNECT", "PLAN", "EXECUTE", "VERIFY", "DONE"]
    jobs = json.loads(
        uvd("jobs", "--runs-dir", str(tmp_path / "runs"), "--json", timeout=60).stdout
    )
    assert jobs[0]["outcome"] == "DONE" and jobs[0]["attempts"] == 2


@pytest.mark.slow
@pytest.mark.timing  # streams in real time on the controller simulator
@pytest.mark.parametrize("kind", ["estop", "interlock", "disconnect"])
def test_other_faults_end_in_fault_with_the_lamp_off(tmp_path: Path, kind: str) -> None:
    host = {"estop": "127.0.0.23", "interlock": "127.0.0.24", "disconnect": "127.0.0.25"}[kind]
    cfg = run_config(tmp_path, None, host)
    r = uvd("run", "--config", str(cfg), "--dry-run", "--inject", f"{kind}@0.3")
    assert r.returncode == 3, r.stdout + r.stderr
    run_dir = Path(r.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    # every assertion says what the run did (the disconnect case failed once under a suite's
    # load, and its message was not kept)
    seen = {"faults": meta["faults"], "transitions": meta["history"][-1]["transitions"]}
    assert meta["outcome"] == "FAULT", seen
    assert meta["faults"][0]["kind"] == kind, seen
    assert meta["faults"][0]["state"] == "EXECUTE", seen
    sim = json.loads((run_dir / "simulator.json").read_text())
    assert sim["dout"] & 1 == 0, seen
    # the lamp read back off over RTDE as the run ended, also when the driver process died
    # on the dropped link (ur_rtde, exit -11): then over a new link (a fresh clone's CI read
    # the output still on, before the controller's watchdog had stopped the program)
    h = meta["history"][-1]
    assert h["lamp_off_rtde"] is True, h["lamp_readback"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--inject", "protective-stop@0.5"], "dry runs only"),
        (["--dry-run", "--inject", "meteor@0.5"], "unknown fault 'meteor'"),
        (["--dry-run", "--inject", "estop@1.5"], "between 0 and 1"),
        (["--dry-run", "--inject", "estop@half"], "must be a number"),
        ([], "'simulated' is for dry runs"),
    ],
)
def test_bad_run_arguments_are_one_line_errors(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    cfg = run_config(tmp_path, None, "127.0.0.26")
    r = uvd("run", "--config", str(cfg), *args, timeout=60)
    assert r.returncode == 2
    assert (
        len(r.stderr.strip().splitlines()) == 1
        and needle in r.stderr
        and "Traceback" not in r.stderr
    )
    assert not (tmp_path / "runs").exists()  # arguments are checked before anything is written


@pytest.mark.slow
@pytest.mark.parametrize(
    "camera, needle",
    [
        ({"source": "file", "file": "frame.pcd"}, "camera.source: 'file' is for dry runs"),
        (
            {"source": "realsense", "mount": "fixed", "T_base_camera": None},
            "camera.T_base_camera: a real run with camera.mount: fixed",
        ),
    ],
)
def test_a_real_run_refuses_a_scene_that_is_not_live_and_in_the_base_frame(
    tmp_path: Path, camera: dict[str, Any], needle: str
) -> None:
    """A real run plans what is in front of the arm: a recorded frame, or a fixed camera
    with no pose in the base frame, is a one-line error before anything is written or
    moved."""
    cfg = run_config(tmp_path, None, "127.0.0.26", camera=camera)
    r = uvd("run", "--config", str(cfg), timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "runs").exists()


@pytest.mark.slow
@pytest.mark.parametrize(
    "over, needle",
    [
        ({"run": {"site": "ward 3/a"}}, "run.site"),
        ({"run": {"speed": 3}}, "run.speed: unknown key"),
        ({"sim": {"host": "10.0.0.5"}}, "loopback"),
        ({"status": {"rate_hz": 2}}, "status.rate_hz"),
        ({"camera": {"width": 800}}, "camera.height"),
        ({"robot": {"lamp_output": 9}}, "robot.lamp_output"),
    ],
)
def test_bad_configs_exit_2_with_one_line(
    tmp_path: Path, over: dict[str, Any], needle: str
) -> None:
    cfg = run_config(tmp_path, None, "127.0.0.26", **over)
    r = uvd("run", "--config", str(cfg), "--dry-run", timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr and str(cfg) in r.stderr


@pytest.mark.slow
def test_resume_needs_a_run_folder(tmp_path: Path) -> None:
    r = uvd("run", "--resume", str(tmp_path), timeout=60)
    assert (
        r.returncode == 2 and "run folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    )
    r = uvd("run", timeout=60)
    assert r.returncode == 2 and "--config" in r.stderr


@pytest.mark.fast
@pytest.mark.parametrize("name", ["kiosk", "mobile"])
def test_shipped_configs_load_and_their_capture_pose_is_reachable(name: str) -> None:
    from app.config import PROJECT_HOME, load_config
    from planning.capture import capture_configuration
    from planning.planner import build_arm, build_world

    cfg = load_config(PROJECT_HOME / "config" / f"{name}.yaml")
    arm = build_arm(cfg.planning)
    world = build_world(arm, cfg.planning, None)
    assert not world.in_collision(np.asarray(cfg.planning.home_q))
    q = capture_configuration(
        arm,
        world,
        cfg.run.capture.look_from_m,
        cfg.run.capture.look_at_m,
        np.asarray(cfg.planning.home_q),
    )
    cam = arm.pose(q, "camera")
    assert np.allclose(cam[:3, 3], cfg.run.capture.look_from_m, atol=1e-5)
    look = np.asarray(cfg.run.capture.look_at_m) - cam[:3, 3]
    assert np.dot(cam[:3, 2], look / np.linalg.norm(look)) > 0.9999


@pytest.mark.slow
@pytest.mark.timing  # streams in real time on the controller simulator
def test_kiosk_dry_run_ends_done(tmp_path: Path) -> None:
    from app.config import PROJECT_HOME

    cfg = yaml.safe_load((PROJECT_HOME / "config" / "kiosk.yaml").read_text())
    cfg["run"]["runs_dir"] = str(tmp_path / "runs")
    cfg["sim"]["host"] = "127.0.0.27"
    cfg["status"] = {"enabled": False}
    p = tmp_path / "kiosk.yaml"
    p.write_text(yaml.safe_dump(cfg))
    # through `uvd soak` (one run): it runs `uvd run --dry-run` and measures the run folder
    r = uvd("soak", "--config", str(p), "--runs", "1", "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout)
    row = res["runs"][0]
    assert row["exit"] == 0 and row["outcome"] == "DONE" and not row["fault"], row
    assert res["summary"]["done"] == 1 and res["summary"]["ok"], res["summary"]
    assert row["lamp_rows"] > 100 and row["lamp_err_mm"] <= 5.0 and row["lamp_err_deg"] <= 5.0
    assert row["lamp_off_rtde"] is True and not row["safety_record"], row
    meta = json.loads((Path(row["run_dir"]) / "run.json").read_text())
    assert meta["outcome"] == "DONE" and meta["points_done"] == meta["points_planned"] >= 5
    # each tick's own time: its wall time less the time its thread was runnable but waiting
    # for a CPU, which a loaded machine decides (the wall time is not bounded here: the suite
    # beside this run, or anything else on the machine, sets it). Issue 16's bound: 50 ms in
    # every state. What it took (design.md, "Ticks that never block"): the planner, perception
    # and the simulated camera in their own processes (in threads they held the interpreter
    # for up to 4.3 s); kernels and fonts loaded before the ticks start (a 660 ms CONNECT
    # tick); the trajectory to the driver through a file (a 1.7 MB pipe write: a 426 ms
    # EXECUTE tick); a transition freezing the stages' objects out of the collector's passes;
    # and the run folder's writes in their own thread (a progress.json write waited 53 ms on
    # the disk beside a test suite)
    ticks = meta["history"][-1]["ticks"]
    own = ticks["max_own_ms_by_state"]
    assert set(own) >= {"CONNECT", "HOME", "CAPTURE", "PERCEIVE", "PLAN", "EXECUTE"}, own
    assert max(own.values()) < 50.0, ticks
    assert meta["history"][-1]["run_folder_error"] is None


def lamp_on_errors(run_dir: Path) -> tuple[float, float]:
    """Over every q_trace row of the simulator's record with the lamp high: the largest
    distance (m) of the measured lamp from the standoff over its nearest cleaning point and
    the largest facing error (deg) (``uvd soak``'s measure)."""
    from app.soak import lamp_on_errors as errors

    dist, ang, _rows = errors(run_dir)
    return dist, ang


def lamp_low_ms_after(sim: dict[str, Any], t0: float) -> float:
    """Milliseconds from ``t0`` (simulator clock) until output 0 went low for good."""
    ch = [(t, int(bits)) for t, bits, *_ in sim["output_changes"]]
    before = [b for t, b in ch if t < t0]
    low: float | None = None if before and before[-1] & 1 else t0
    for t, b in ch:
        if t >= t0:
            if b & 1:
                low = None
            elif low is None:
                low = t
    assert low is not None and sim["dout"] & 1 == 0
    return 1000.0 * (low - t0)


@pytest.mark.slow
@pytest.mark.timing  # streams in real time on the controller simulator
@pytest.mark.parametrize(
    "inject,kind,event",
    [
        ("push", "tracking", "push joint"),
        ("speed-scaling", "speed-scaling", "speed slider"),
        ("lamp-stuck-high", "lamp-mismatch", "differ from the command"),
        ("lamp-stuck-low", "lamp-mismatch", "differ from the command"),
    ],
)
def test_new_faults_end_in_fault_with_the_lamp_low_and_on_target(
    tmp_path: Path, inject: str, kind: str, event: str
) -> None:
    host = {"push": "127.0.0.26", "speed-scaling": "127.0.0.27"}.get(inject, "127.0.0.28")
    cfg = run_config(tmp_path, None, host)
    r = uvd("run", "--config", str(cfg), "--dry-run", "--inject", f"{inject}@0.3")
    assert r.returncode == 3, r.stdout + r.stderr
    run_dir = Path(r.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["outcome"] == "FAULT" and meta["faults"][0]["kind"] == kind, meta["faults"]
    assert meta["history"][-1]["lamp_off_rtde"] is True
    sim = json.loads((run_dir / "simulator.json").read_text())
    t0 = next(t for t, what in sim["fault_log"] if event in what)
    assert lamp_low_ms_after(sim, t0) <= 10.0
    dist, ang = lamp_on_errors(run_dir)
    assert dist <= 0.005 and ang <= 5.0, (dist, ang)


@pytest.mark.slow
@pytest.mark.parametrize(
    "sim_over,item",
    [
        ({"speed_slider": 0.5}, "speed slider at 50%"),
        ({"kinematics": {"delta_d": [0.003, 0, 0, 0, 0, 0]}}, "kinematics:"),
        ({"remote_control": False}, "remote control is off"),
    ],
)
def test_preflight_refuses_before_any_motion(
    tmp_path: Path, sim_over: dict[str, Any], item: str
) -> None:
    cfg = run_config(tmp_path, None, "127.0.0.29", sim=sim_over)
    r = uvd("run", "--config", str(cfg), "--dry-run", timeout=120)
    assert r.returncode == 3, r.stdout + r.stderr
    run_dir = Path(r.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["faults"][0]["kind"] == "preflight" and item in meta["faults"][0]["detail"]
    assert sum(f"preflight: {item}" in line for line in r.stdout.splitlines()) == 1
    sim = json.loads((run_dir / "simulator.json").read_text())
    assert sim["servo_count"] == 0 and sim["q_trace"] == []  # nothing moved


@pytest.mark.slow
@pytest.mark.timing  # streams in real time on the controller simulator
def test_arming_delay_warns_before_the_lamp_and_presence_faults(tmp_path: Path) -> None:
    cfg = run_config(
        tmp_path,
        None,
        "127.0.0.30",
        robot={"presence_inputs": [1], "warning_output": 2},
        run={"arming_delay_s": 2.0},
    )
    r = uvd("run", "--config", str(cfg), "--dry-run", "--inject", "presence@0.3")
    assert r.returncode == 3, r.stdout + r.stderr
    run_dir = Path(r.stdout.strip().splitlines()[-1])
    meta = json.loads((run_dir / "run.json").read_text())
    assert meta["faults"][0]["kind"] == "presence", meta["faults"]
    sim = json.loads((run_dir / "simulator.json").read_text())
    ch = [(t, int(b)) for t, b, *_ in sim["output_changes"]]
    warn_on = next(t for t, b in ch if b & 4)
    lamp_on = next(t for t, b in ch if b & 1)
    # the warning output came on at least the arming delay before the lamp first did
    assert lamp_on - warn_on >= 2.0, (warn_on, lamp_on)
    t0 = next(t for t, what in sim["fault_log"] if "digital input 1 = 0" in what)
    assert lamp_low_ms_after(sim, t0) <= 10.0
    assert sim["dout"] & 5 == 0  # lamp and warning off at the end
