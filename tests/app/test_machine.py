"""The run's state machine with a scripted arm and camera (no simulator, no perception):
preflight, ABORTED, heartbeat loss, the driver lost mid-stream, resume after an interlock
re-captures, and the transition table."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from app.config import UvdConfig
from app.machine import Hooks, IllegalTransition, Machine, State, Work
from app.preflight import T_BASE_DH, pose_vector, tcp_offset, uvd_dh
from drivers.arm import (
    ArmState,
    DriverError,
    Preflight,
    StateTimeout,
    StreamChecks,
    StreamFault,
    StreamProgress,
    StreamResult,
)
from uvd.lamp_rule import dh_lamp

pytestmark = pytest.mark.fast


class Bus:
    def __init__(self) -> None:
        self.events: list[dict[str, Any]] = []

    def event(self, e: dict[str, Any]) -> None:
        self.events.append(e)

    def status(self, _m: dict[str, Any]) -> None:
        pass

    def set_summary(self, _s: dict[str, Any]) -> None:
        pass


class ScriptedArm:
    """The Arm protocol's methods, answering from a script."""

    def __init__(self, cfg: UvdConfig, slider: float = 1.0) -> None:
        self.cfg, self.slider = cfg, slider
        self.q = tuple(float(v) for v in cfg.planning.home_q)
        self.streaming = False
        self.streams: list[tuple[np.ndarray, StreamChecks | None]] = []
        self.stream_script: list[Any] = []  # what poll_execute answers, in turn
        self.state_timeouts = 0  # the next n state requests time out
        self.silent_until = 0.0  # state requests time out until then (monotonic)
        self.lamp_calls: list[bool] = []
        self.outputs: list[tuple[int, bool]] = []
        self.sched_fifo = True

    def connect(self, timeout_s: float = 20.0) -> None:
        pass

    def preflight(self, checks: StreamChecks, timeout_s: float = 15.0) -> Preflight:
        a, d, al, th = uvd_dh(self.cfg)
        tail = np.asarray(self.cfg.planning.T_flange_lamp)
        tcp = pose_vector(T_BASE_DH @ dh_lamp(np.asarray(self.q), a, d, al, th, tail))
        return Preflight(
            7, 1, True, None, self.slider, 1.0, self.q, tcp, tcp_offset(self.cfg),
            self.cfg.robot.payload_kg, self.cfg.robot.payload_cog_m,
        )  # fmt: skip

    def state(self, timeout_s: float = 1.0) -> ArmState:
        if time.monotonic() < self.silent_until:
            time.sleep(timeout_s)
            raise StateTimeout("no answer to state within 20 ms")
        if self.state_timeouts:
            self.state_timeouts -= 1
            raise StateTimeout("no answer to state within 50 ms")
        return ArmState(self.q, (0.0,) * 6, 7, 1, False, False, 1, 0, True)

    def lamp(self, on: bool, timeout_s: float = 1.0) -> None:
        self.lamp_calls.append(on)

    def set_output(self, n: int, on: bool, timeout_s: float = 1.0) -> None:
        self.outputs.append((n, on))

    def start_execute(self, t: Any, q: Any, lamp: Any, timeout_s: Any = None, checks: Any = None):
        self.streams.append((np.asarray(q), checks))
        self.streaming = True
        self._last_q = tuple(float(v) for v in np.asarray(q)[-1])

    def poll_execute(self, wait_s: float = 0.0) -> StreamProgress | StreamResult:
        r = self.stream_script.pop(0) if self.stream_script else StreamResult(1.0, 10, 0, 2, 2, 2)
        if isinstance(r, BaseException):
            self.streaming = False
            raise r
        if isinstance(r, StreamResult):
            self.streaming = False
            self.q = self._last_q
        return r

    def request_stop(self) -> None:
        self.stream_script.insert(0, StreamFault("stopped", 0.0, "stop requested by uvd"))

    def abandon_stream(self) -> None:
        self.streaming = False


class Cloud:
    def __init__(self, points: np.ndarray) -> None:
        self.points = points

    def __len__(self) -> int:
        return len(self.points)


class ScriptedHooks(Hooks):
    def __init__(self, points: np.ndarray) -> None:
        self.points = points
        self.captures = 0

    def capture(self, T_base_camera: Any) -> Any:
        self.captures += 1
        return SimpleNamespace(width=640, height=480)

    def perceive(self, frame: Any) -> Any:
        return SimpleNamespace(
            target_cloud=Cloud(self.points), nontarget_cloud=Cloud(self.points[:0])
        )

    def select(self, perception: Any) -> Any:
        n = np.tile([0.0, 0.0, 1.0], (len(self.points), 1))
        return SimpleNamespace(points=self.points, normals=n, nontarget_down=np.zeros((0, 3)))


def machine(cfg: UvdConfig | None = None, arm: ScriptedArm | None = None, **kw: Any) -> Machine:
    cfg = cfg or UvdConfig()
    # the planner in a thread: these unit tests' plans are small and a child process would
    # cost each test its start (tests/app/test_plan_process.py covers the process)
    cfg = cfg.model_copy(update={"run": cfg.run.model_copy(update={"planner_process": False})})
    pts = np.array([[0.8, 0.0, 0.0], [0.8, 0.07, 0.0], [0.8, 0.14, 0.0]])
    return Machine(
        cfg, arm or ScriptedArm(cfg), kw.pop("hooks", ScriptedHooks(pts)), Bus(), "r", "dry",
        lambda _s: None, **kw,
    )  # fmt: skip


def run_until(m: Machine, stop: Any, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while not stop(m) and not m.finished and time.monotonic() < deadline:
        m.tick()
        time.sleep(0.002)


def test_an_illegal_transition_raises() -> None:
    m = machine()
    with pytest.raises(IllegalTransition):
        m._go(State.EXECUTE, "straight to motion")


def test_preflight_failure_faults_before_any_motion() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg, slider=0.5)
    m = machine(cfg, arm)
    run_until(m, lambda m: False)
    assert m.state == State.FAULT and m.faults[0].kind == "preflight"
    assert "speed slider at 50%" in m.faults[0].detail and not arm.streams
    assert m.lamp_readback and m.lamp_readback[-1]["off"] is True


def test_abort_while_connecting_ends_aborted_with_the_lamp_read_back() -> None:
    m = machine()
    m.tick()  # IDLE -> CONNECT
    m.request_abort("stopped by SIGTERM")
    m.tick()
    assert m.state == State.ABORTED and m.lamp_readback


def test_heartbeat_loss_between_motions() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.HOME)
    arm.state_timeouts = 1000
    run_until(m, lambda m: False, 5.0)
    assert m.state == State.FAULT and m.faults[0].kind == "heartbeat"


def test_a_driver_silent_as_long_as_a_disconnect_holds_it_is_not_a_fault() -> None:
    # ur_rtde's disconnect after each stream holds the driver about 0.5 s; under load more
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.HOME)
    arm.silent_until = time.monotonic() + 1.0
    run_until(m, lambda m: m.state == State.CAPTURE, 20.0)
    assert not m.faults and time.monotonic() >= arm.silent_until


def test_one_late_state_answer_is_not_a_fault() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.HOME)
    arm.state_timeouts = 2
    run_until(m, lambda m: m.state == State.CAPTURE, 20.0)
    assert not m.faults


def test_the_driver_lost_mid_stream_faults_and_home_is_replanned_on_start_pose() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    arm.stream_script = [StreamFault("start-pose", 0.0, "joint 1 is 6.0 mrad from ...")]
    m = machine(cfg, arm)
    run_until(m, lambda m: len(arm.streams) >= 2)
    assert m.state == State.HOME and not m.faults  # planned again from the measured q
    arm.stream_script = [StreamProgress(0.1, arm.q, False, 0.0)] * 3 + [
        StreamFault("disconnect", 0.2, "the driver process died")
    ]
    run_until(m, lambda m: False, 10.0)
    assert m.state == State.FAULT and m.faults[0].kind == "disconnect"


def test_resume_after_an_interlock_captures_again_and_keeps_done_points() -> None:
    cfg = UvdConfig()
    old = np.array([[0.8, 0.0, 0.0], [0.5, 0.3, 0.0]])
    w = Work(points=old, normals=np.tile([0.0, 0.0, 1.0], (2, 1)))
    w.done = {0}
    hooks = ScriptedHooks(np.array([[0.8, 0.02, 0.0], [0.8, 0.3, 0.0], [0.9, 0.3, 0.0]]))
    m = machine(cfg, resume=w, recapture="interlock", hooks=hooks)
    run_until(m, lambda m: m.state == State.PLAN)
    assert hooks.captures == 1 and [t.dst for t in m.transitions][:3] == [
        "CONNECT",
        "HOME",
        "CAPTURE",
    ]
    # the done point stays done, first; the new point within voxel_target_m of it is dropped
    assert m.work.points is not None and len(m.work.points) == 3
    assert np.allclose(m.work.points[0], old[0]) and m.work.done == {0}


def test_resume_after_a_protective_stop_plans_without_capturing() -> None:
    cfg = UvdConfig()
    w = Work(points=np.array([[0.8, 0.0, 0.0]]), normals=np.array([[0.0, 0.0, 1.0]]))
    hooks = ScriptedHooks(np.zeros((1, 3)))
    m = machine(cfg, resume=w, recapture=None, hooks=hooks)
    run_until(m, lambda m: m.state == State.PLAN)
    assert hooks.captures == 0


def test_the_lamp_time_limit_counts_the_attempts_before_a_resume() -> None:
    cfg = UvdConfig()
    limit = cfg.run.max_lamp_on_s
    pts = np.array([[0.8, 0.0, 0.0], [0.8, 0.07, 0.0]])
    w = Work(points=pts, normals=np.tile([0.0, 0.0, 1.0], (2, 1)))
    w.lamp_on_s = limit - 10.0  # what the faulted attempt had on
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm, resume=w, recapture=None, hooks=ScriptedHooks(pts))
    run_until(m, lambda m: m.finished, 60.0)
    budgets = [c.lamp_budget_s for _q, c in arm.streams if c is not None and c.lamp_budget_s]
    assert budgets and budgets[0] == pytest.approx(10.0)
    # used up before the resume: no cleaning stream at all, FAULT lamp-time
    w2 = Work(points=pts, normals=np.tile([0.0, 0.0, 1.0], (2, 1)))
    w2.lamp_on_s = limit
    arm2 = ScriptedArm(cfg)
    m2 = machine(cfg, arm2, resume=w2, recapture=None, hooks=ScriptedHooks(pts))
    run_until(m2, lambda m: m.finished, 60.0)
    assert m2.state == State.FAULT and m2.faults[0].kind == "lamp-time"
    assert not [c for _q, c in arm2.streams if c is not None and c.lamp_budget_s]


def test_other_thread_waits_are_read_per_thread_and_ended_threads_let_go() -> None:
    import threading

    from app.machine import _OtherThreadWaits

    w = _OtherThreadWaits()
    stop = threading.Event()
    th = threading.Thread(target=stop.wait)
    th.start()
    try:
        first = w.read()
        tid = str(th.native_id)
        assert tid in first and str(threading.get_native_id()) not in first
        assert all(v >= 0.0 for v in first.values())
        assert w.longest_since(first) >= 0.0
    finally:
        stop.set()
        th.join()
    deadline = time.monotonic() + 5.0  # the OS thread ends a moment after join()
    while tid in w.read() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert tid not in w.read() and tid not in w._fds  # its descriptor closed
    w.close()
    assert w._fds == {}


def test_a_collector_pass_in_a_slow_tick_is_in_its_record_and_a_transition_freezes() -> None:
    import gc

    m = machine()
    made = [[1.0, 2.0]]  # made by a stage
    assert any(o is made for o in gc.get_objects())  # the collector's passes walk it
    m.tick()  # IDLE -> CONNECT: what the stages made is out of the full passes from here
    assert not any(o is made for o in gc.get_objects())
    cycles = [[] for _ in range(50_000)]
    for c in cycles:
        c.append(c)  # reference cycles: only the collector frees them
    del cycles

    def slow_step() -> None:
        gc.collect()
        time.sleep(0.06)  # past the tick budget: the tick is recorded with its parts

    m._step_connect = slow_step  # type: ignore[method-assign]
    m.tick()
    rec = m.tick_report()
    slow = [r for r in rec["slowest"] if r["state"] == "CONNECT"]
    assert slow and slow[0]["gc_ms"] > 0.0, rec["slowest"]
    assert rec["gc"]["passes"][2] >= 1 and rec["gc"]["max_ms"][2] > 0.0, rec["gc"]
    m.close()


@pytest.mark.parametrize("state", [State.DONE, State.FAULT, State.ABORTED])
def test_every_way_out_exits_3_when_the_lamp_cannot_be_seen_off(state: State) -> None:
    from app.run_cmd import EXIT, exit_code

    assert exit_code(state, False, None, True) == (
        3,
        "the lamp output could not be read back over RTDE",
    )
    assert exit_code(state, False, False, True)[0] == 3  # read back on: always 3
    assert exit_code(state, False, True, True) == (EXIT[state], None)
    # stopped before the controller was reached: nothing was commanded, the state's own code
    assert exit_code(state, False, None, False) == (EXIT[state], None)
    assert exit_code(state, True, None, True) == (2, None)


def test_the_machine_says_when_it_reached_the_controller() -> None:
    m = machine()
    assert not m.ever_connected
    run_until(m, lambda m: m.state not in (State.IDLE, State.CONNECT))
    assert m.ever_connected and m.preflight is not None
    m.close()


class Reconnecting(ScriptedArm):
    """An arm whose driver died: the machine's arm calls fail until ``connect`` (which fails
    while ``reachable`` is False); what a new link reads is ``lamp_on``."""

    def __init__(self, cfg: UvdConfig, reachable: bool, lamp_on: bool = False) -> None:
        super().__init__(cfg)
        self.reachable, self.lamp_on, self.up = reachable, lamp_on, False
        self.stuck = False  # the output stays on whatever is commanded
        self.calls: list[str] = []

    def connect(self, timeout_s: float = 20.0) -> None:
        self.calls.append("connect")
        if not self.reachable:
            raise DriverError("127.0.0.1: no answer to connect within 2000 ms")
        self.up = True

    def disconnect(self) -> None:
        self.calls.append("disconnect")
        self.up = False

    def lamp(self, on: bool, timeout_s: float = 1.0) -> None:
        if not self.up:
            raise DriverError("the driver process died (connection lost)")
        self.calls.append(f"lamp {on}")
        self.lamp_on = self.stuck or on

    def state(self, timeout_s: float = 1.0) -> ArmState:
        if not self.up:
            raise DriverError("the driver process died (connection lost)")
        out = int(self.lamp_on) << self.cfg.robot.lamp_output
        return ArmState(self.q, (0.0,) * 6, 7, 1, False, False, 1, out, True)


@pytest.mark.parametrize("reachable", [True, False])
def test_a_dead_drivers_lamp_is_switched_off_over_a_new_link(reachable: bool) -> None:
    """The driver died (ur_rtde's crash on a dropped link): the run's end connects a new
    one, switches the lamp off and reads it back; a controller not reached stays not read
    (exit 3), with a line saying why."""
    cfg = UvdConfig()
    arm = Reconnecting(cfg, reachable, lamp_on=True)
    m = machine(cfg, arm)
    m.ever_connected = True
    m.lamp_readback.append({"time": 0.0, "where": "FAULT (from EXECUTE)", "off": None})
    off = m.lamp_off_over_a_new_link()
    if reachable:
        assert off is True and arm.calls == ["disconnect", "connect", "lamp False", "disconnect"]
        assert m.lamp_readback[-1]["where"] == "new link" and m.lamp_readback[-1]["off"] is True
    else:
        assert off is None and arm.calls == ["disconnect", "connect"]
        assert m.lamp_readback[-1] == {**m.lamp_readback[-1], "where": "new link", "off": None}
    m.close()


def test_a_lamp_that_reads_on_over_the_new_link_is_reported_on() -> None:
    cfg = UvdConfig()
    arm = Reconnecting(cfg, True, lamp_on=True)
    arm.stuck = True
    m = machine(cfg, arm)
    m.ever_connected = True
    assert m.lamp_off_over_a_new_link() is False and m.lamp_readback[-1]["off"] is False
    assert arm.calls[-1] == "disconnect"
    m.close()


def test_a_run_that_never_reached_the_controller_opens_no_new_link() -> None:
    cfg = UvdConfig()
    arm = Reconnecting(cfg, True)
    m = machine(cfg, arm)
    assert m.lamp_off_over_a_new_link() is None and arm.calls == []
    m.close()


class EmptyFirst(ScriptedHooks):
    """A scene whose first ``empty`` frames show no target."""

    def __init__(self, points: np.ndarray, empty: int) -> None:
        super().__init__(points)
        self.empty = empty

    def perceive(self, frame: Any) -> Any:
        r = super().perceive(frame)
        if self.captures <= self.empty:
            r.target_cloud = Cloud(self.points[:0])
        return r


def test_no_target_captures_again_and_goes_on_when_one_is_found() -> None:
    hooks = EmptyFirst(np.array([[0.8, 0.0, 0.0], [0.8, 0.07, 0.0]]), empty=1)
    m = machine(hooks=hooks)
    run_until(m, lambda m: m.state == State.PLAN)
    assert hooks.captures == 2 and not m.faults
    assert [t.dst for t in m.transitions].count("CAPTURE") == 2


def test_no_target_in_every_capture_is_a_no_target_fault() -> None:
    cfg = UvdConfig()
    hooks = EmptyFirst(np.array([[0.8, 0.0, 0.0]]), empty=100)
    m = machine(cfg, hooks=hooks)
    run_until(m, lambda m: m.finished)
    assert m.state == State.FAULT and m.faults[0].kind == "no-target"
    assert hooks.captures == cfg.run.capture.max_attempts
    assert m.lamp_readback and m.lamp_readback[-1]["off"] is True


def test_a_failed_plan_is_planned_again(monkeypatch: pytest.MonkeyPatch) -> None:
    import app.machine as machine_mod
    from uvd.errors import PlanningError

    real, calls = machine_mod.run_request, []

    def fails_once(req: Any) -> Any:
        calls.append(req)
        if len(calls) == 1:
            raise PlanningError("no collision-free path (scripted)")
        return real(req)

    monkeypatch.setattr(machine_mod, "run_request", fails_once)
    m = machine()
    run_until(m, lambda m: m.state == State.EXECUTE)
    assert len(calls) == 2 and m.work.plan is not None and not m.faults
    assert m.work.plan_attempts == 2


class AbandonCounting(ScriptedArm):
    def __init__(self, cfg: UvdConfig) -> None:
        super().__init__(cfg)
        self.abandoned = 0

    def abandon_stream(self) -> None:
        self.abandoned += 1
        super().abandon_stream()


def test_a_silent_driver_mid_stream_is_abandoned_and_a_heartbeat_fault() -> None:
    cfg = UvdConfig()
    arm = AbandonCounting(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.EXECUTE)
    late = cfg.run.heartbeat_timeout_s + 0.1
    arm.stream_script = [StreamProgress(0.2, arm.q, True, 0.0)] + [
        StreamProgress(0.2, arm.q, True, late)
    ] * 5
    run_until(m, lambda m: m.finished, 10.0)
    assert m.state == State.FAULT and m.faults[0].kind == "heartbeat"
    assert arm.abandoned == 1  # the driver killed: the script's watchdog drops the lamp
    assert "no report from the driver" in m.faults[0].detail


def test_an_abort_mid_stream_stops_it_and_ends_aborted_with_the_lamp_off() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.EXECUTE)
    arm.stream_script = [StreamProgress(0.1 * k, arm.q, True, 0.0) for k in range(200)]
    m.tick()
    m.request_abort("stopped by SIGTERM")
    run_until(m, lambda m: m.finished, 10.0)
    assert m.state == State.ABORTED and "SIGTERM" in (m.abort_reason or "")
    assert len(arm.stream_script) > 150 and not arm.streaming  # stopped, not run out
    assert False in arm.lamp_calls  # the lamp switched off on the way out
    assert m.lamp_readback and m.lamp_readback[-1]["off"] is True


class FolderHooks(ScriptedHooks):
    """The run folder's writes as `uvd run` makes them: through the writer thread."""

    def __init__(self, points: np.ndarray, rd: Any) -> None:
        super().__init__(points)
        self.rd = rd

    def saved(self, what: str, work: Work, extra: dict[str, Any] | None = None) -> None:
        self.rd.write_json("progress.json", {"what": what, "t": work.t_reached})


def test_a_run_folder_that_fails_mid_stream_is_a_fault_with_the_lamp_off(tmp_path: Any) -> None:
    import shutil

    from app.rundir import RunDir

    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    rd = RunDir(tmp_path / "run")
    rd.path.mkdir()
    rd.start_background()
    pts = np.array([[0.8, 0.0, 0.0], [0.8, 0.07, 0.0], [0.8, 0.14, 0.0]])
    m = machine(cfg, arm, hooks=FolderHooks(pts, rd))
    run_until(m, lambda m: m.state == State.EXECUTE and m._motion == "clean")
    arm.stream_script = [StreamProgress(0.001 * k, arm.q, True, 0.0) for k in range(3000)]
    shutil.rmtree(rd.path)  # the disk is gone: the next progress write fails in the thread
    run_until(m, lambda m: m.finished, 15.0)
    assert m.state == State.FAULT and m.faults[0].kind == "run-folder", m.faults
    assert "cannot write the run folder" in m.faults[0].detail
    assert len(arm.stream_script) > 0 and not arm.streaming  # stopped, not run out
    assert False in arm.lamp_calls and m.lamp_readback[-1]["off"] is True
    err = rd.stop_background()
    assert err is not None and "progress.json" in err
