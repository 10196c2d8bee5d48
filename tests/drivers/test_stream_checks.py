"""What the stream loop checks every cycle (the lamp gate on the measured pose, tracking,
speed scaling, lamp read-back, the start pose), the preflight readings, the simulator's new
fault commands and its robustness to bad ones, all against the controller simulator
driven by the real ur_rtde client."""

from __future__ import annotations

import socket
from collections.abc import Callable
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest

from drivers.arm import PERIOD_S, Preflight, StreamChecks, StreamFault, UrRtdeArm
from drivers.ursim.launch import SimulatorProcess, dashboard_serial
from drivers.ursim.server import RTDE_PORT
from uvd.errors import DriverError
from uvd.lamp_rule import LampGate

pytestmark = pytest.mark.slow

HOST = "127.0.0.73"
FAULTS = 30199


def sweep(q0: np.ndarray, seconds: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, seconds, 0.002)
    q = q0 + np.sin(2 * np.pi * 0.25 * t)[:, None] * np.array([0.2, 0.1, 0.1, 0.1, 0.1, 0.1])
    return t, q


def stream_with_fault(command: str, at_s: float) -> tuple[StreamFault, dict]:
    """Stream a sweep with the lamp scheduled on in two windows, send ``command`` to the
    fault channel at ``at_s``, return the fault and the simulator's record."""
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        try:
            t, q = sweep(np.array(arm.state().q))
            lamp = ((t > 0.3) & (t < 0.6)) | (t > 1.0)
            arm.start_execute(t, q, lamp)
            time.sleep(at_s)
            assert sim.fault(command) == "ok"
            with pytest.raises(StreamFault) as e:
                while True:
                    arm.poll_execute(0.2)
            return e.value, sim.record()
        finally:
            arm.disconnect()


def lamp_low_after(rec: dict, t_fault: float) -> float:
    """Seconds from ``t_fault`` (simulator clock) until output 0 went low for good."""
    if rec["dout"] & 1:
        return float("inf")
    changes = [(t, int(bits)) for t, bits, *_ in rec["output_changes"]]
    before = [bits for t, bits in changes if t < t_fault]
    low_since: float | None = None if before and before[-1] & 1 else t_fault
    for t, bits in changes:
        if t >= t_fault:
            if bits & 1:
                low_since = None
            elif low_since is None:
                low_since = t
    assert low_since is not None
    return low_since - t_fault


def lamp_was_on(rec: dict, t: float) -> bool:
    before = [int(bits) for tc, bits, *_ in rec["output_changes"] if tc < t]
    return bool(before and before[-1] & 1)


def fault_time(rec: dict, text: str) -> float:
    return next(t for t, what in rec["fault_log"] if text in what)


@pytest.mark.timing
def test_a_push_is_a_tracking_fault() -> None:
    e, rec = stream_with_fault("push 0 0.05", 1.3)  # the lamp on (scheduled from 1.0 s)
    assert e.kind == "tracking", e
    assert lamp_was_on(rec, fault_time(rec, "push"))
    assert lamp_low_after(rec, fault_time(rec, "push")) <= 0.010
    # the fault carries the stream's own timing up to it (run.json shows the faulted
    # stream's, not the last finished one's): cycles run, the longest command gap and where
    st = e.stats
    assert st is not None and st["cycles"] > 0.5 * 1.3 / 0.002
    assert st["send_gap_ms_max"] >= 1.0 and 0.0 <= st["send_gap_at_s"] <= e.t_reached
    assert st["setup_ms"] > 0.0 and st["lamp_on_s"] > 0.0


@pytest.mark.timing
def test_the_speed_slider_below_one_is_a_speed_scaling_fault() -> None:
    e, rec = stream_with_fault("speed 0.5", 1.3)
    assert e.kind == "speed-scaling", e
    assert lamp_was_on(rec, fault_time(rec, "speed slider"))
    assert lamp_low_after(rec, fault_time(rec, "speed slider")) <= 0.010


@pytest.mark.timing
@pytest.mark.parametrize("level,at", [(1, 0.8), (0, 1.3)])
def test_a_stuck_lamp_output_is_a_lamp_mismatch(level: int, at: float) -> None:
    e, rec = stream_with_fault(f"stick 0 {level}", at)
    assert e.kind == "lamp-mismatch", e
    # from the moment the output differs from the command to the lamp low: the script is
    # stopped and the controller drops its outputs
    assert lamp_low_after(rec, fault_time(rec, "differ from the command")) <= 0.010
    assert rec["dout"] & 1 == 0


@pytest.mark.timing
def test_the_stream_refuses_to_start_away_from_its_first_sample() -> None:
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        q0 = np.array(arm.state().q)
        t, q = sweep(q0 + [0.006, 0, 0, 0, 0, 0], 0.5)
        with pytest.raises(StreamFault) as e:
            arm.execute(t, q, np.zeros(len(t), bool))
        assert e.value.kind == "start-pose" and "nothing moved" in e.value.detail
        assert np.allclose(sim.state(brief=True)["q"], q0)
        arm.disconnect()


@pytest.mark.timing
def test_the_gate_keeps_the_lamp_off_where_the_measured_pose_is_off_the_target() -> None:
    """A target under the lamp at the start pose only: the schedule says on throughout, the
    gate lets the lamp on only while the measured lamp is within 5 mm / 5 deg of it."""
    from drivers.ursim.kinematics import DH_A, DH_ALPHA, DH_D

    tail = np.eye(4)
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        q0 = np.array(arm.state().q)
        g0 = LampGate(
            np.array(DH_A),
            np.array(DH_D),
            np.array(DH_ALPHA),
            np.zeros(6),
            tail,
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            0.1,
            0.005,
            5.0,
            0.05,
        )
        pose = g0.lamp_pose(q0)
        p, z = pose[:3, 3], pose[:3, 2]
        target = p + 0.1 * z  # 0.1 m along the lamp's axis, facing it
        gate = LampGate(**{**g0.__dict__, "points": target[None], "normals": -z[None]})
        assert gate.allows(q0)
        t, q = sweep(q0, 2.0)
        res = arm.execute(t, q, np.ones(len(t), bool), checks=StreamChecks(gate=gate))
        assert 0 < res.gated_cycles < len(t)
        assert 0 < res.lamp_on_s < t[-1]
        rec = sim.record()
        arm.disconnect()
    # the longest gap between two commands, as the driver sent them, is one the controller
    # saw no longer while the stream ran (until its servoStop, command 16; each input gap
    # over 20 ms within it, with a cycle of jitter), less the simulator's own stalls in that
    # gap: its loop reads the socket, so a stall of it (a Python process not scheduled; CI:
    # three 29 to 31 ms gaps, the driver's longest 4 ms) is not the driver's silence
    assert 1.0 <= res.send_gap_ms_max and 0.0 <= res.send_gap_at_s <= t[-1]
    t_stop = min(tc for tc, code in rec["command_log"] if code == 16)
    stalls = rec.get("cycle_stalls_ms", [])

    def own_stall_ms(t_end: float, ms: float) -> float:  # of the gap (t_end - ms, t_end]
        t0 = t_end - ms / 1e3 - PERIOD_S
        return sum(
            1e3 * max(0.0, min(at, t_end + PERIOD_S) - max(at - st / 1e3, t0)) for at, st in stalls
        )

    during = [(ms, own_stall_ms(tg, ms)) for tg, ms in rec["input_gaps_ms"] if tg < t_stop]
    assert all(ms - own <= res.send_gap_ms_max + 4.0 for ms, own in during), (
        res,
        rec["input_gaps_ms"],
        stalls,
    )
    for row in rec["q_trace"]:
        if row[7]:  # lamp high: the measured pose passes the rule (one cycle of latency)
            d = gate.lamp_pose(np.array(row[1:7]))
            h = float((d[:3, 3] - target) @ -z)
            assert abs(h - 0.1) < 0.006 and -(d[:3, 2] @ -z) > np.cos(np.radians(5.5))


def test_preflight_reads_modes_slider_serial_and_sets_tcp_and_payload() -> None:
    checks = StreamChecks(
        tcp=(0.0, 0.0, 0.1, 0.0, 0.0, 0.0), payload_kg=2.0, payload_cog_m=(0, 0, 0.05)
    )
    with SimulatorProcess(HOST, FAULTS, speed_slider=0.5) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        pf = arm.preflight(checks)
        arm.disconnect()
        assert isinstance(pf, Preflight)
        assert pf.robot_mode == 7 and pf.safety_mode == 1 and pf.remote_control is True
        assert pf.speed_slider == 0.5
        assert pf.serial == sim.serial == dashboard_serial(HOST)
        assert pf.tcp_offset == (0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
        assert pf.payload_kg == 2.0 and pf.payload_cog_m == (0.0, 0.0, 0.05)
    with SimulatorProcess(HOST, FAULTS, remote_control=False):
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        pf = arm.preflight(checks)
        arm.disconnect()
        # in local control the controller takes no script: nothing is set, and it says why
        assert pf.remote_control is False and pf.tcp_offset is None
        assert "remote control" in pf.detail["tcp"]


def test_a_stale_simulator_on_the_ports_is_never_driven() -> None:
    with SimulatorProcess(HOST, FAULTS):
        with pytest.raises(DriverError, match="ports|stale"):
            SimulatorProcess(HOST, FAULTS)


def test_bad_fault_commands_answer_an_error_and_the_controller_runs_on() -> None:
    with SimulatorProcess(HOST, FAULTS) as sim:
        t0 = sim.state(brief=True)["t"]
        for bad in (
            "di 99 1",
            "di x y",
            "di 1",
            "freeze -5",
            "freeze nan",
            "drop -1",
            "drop 1 2",
            "speed 0",
            "speed 2",
            "push 9 0.1",
            "push 0 inf",
            "stick 0 2",
            "state nonsense",
            "x" * 5000,
            "\x00\xff garbage",
        ):
            assert sim.fault(bad).startswith("error:"), bad
        # malformed RTDE packages close that connection only
        with socket.create_connection((HOST, RTDE_PORT), timeout=2) as raw:
            raw.sendall(b"\x00\x05O\x01\x02" + b"\x00\x04U\x07" + b"\x00\x03I")
            time.sleep(0.1)
        time.sleep(0.05)
        st = sim.state(brief=True)
        assert st["t"] > t0 and sim.proc.poll() is None
        # the 500 Hz loop runs on: a fresh client gets state
        arm = UrRtdeArm(HOST)
        arm.connect()
        assert arm.state().connected and arm.state().safety_mode == 1
        arm.disconnect()


@pytest.mark.parametrize(
    "args,what",
    [
        (["--fault-port", "99999"], "--fault-port"),
        (["--fault-port", "30004"], "--fault-port"),
        (["--initial-q", "nan,0,0,0,0,0"], "--initial-q"),
        (["--initial-q", "1,2,3"], "--initial-q"),
        (["--host", "not-an-ip"], "--host"),
        (["--speed-slider", "0"], "--speed-slider"),
        (["--kinematics", '{"delta_a": [1]}'], "--kinematics"),
        (["--serial", "12ab"], "--serial"),
    ],
)
def test_sim_robot_refuses_bad_options_in_one_line(args: list[str], what: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "app", "sim-robot", "--host", "127.0.0.74", *args],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0], r.stderr


def test_sim_robot_refuses_a_host_in_use() -> None:
    with SimulatorProcess(HOST, FAULTS):
        r = subprocess.run(
            [sys.executable, "-m", "app", "sim-robot", "--host", HOST, "--fault-port", "30199"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and "in use" in r.stderr


@pytest.mark.timing
def test_a_target_jump_is_a_protective_stop_that_names_the_joint() -> None:
    """A servoJ target farther from the last one than a real controller takes in a cycle:
    the simulator stops protectively (the lamp off) and its record says which joint, by how
    much."""
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        try:
            t, q = sweep(np.array(arm.state().q), 1.0)
            q[len(t) // 2 :, 2] += 0.08  # joint 3 steps 80 mrad half-way
            with pytest.raises(StreamFault) as e:
                arm.execute(t, q, t > 0.2)
            assert e.value.kind == "protective-stop", e.value
            rec = sim.record()
        finally:
            arm.disconnect()
    jumps = [what for _t, what in rec["fault_log"] if "target jump" in what]
    assert jumps and "joint 3 by 0.08" in jumps[0] and "last target" in jumps[0], jumps
    assert rec["dout"] & 1 == 0


def _stall_mid_stream(
    arm: UrRtdeArm, pid: int, stall_s: float = 0.04, track_tol_rad: float = 0.01
) -> bool:
    """A fast joint-1 move (1.5 rad/s, 3 mrad a cycle, eased in and out over 0.6 s) streamed
    from ``arm``'s measured q with a run's tracking bound; process ``pid`` held still
    (SIGSTOP) ``stall_s`` half-way. True when the stall happened and the stream ended."""
    import os
    import signal

    from drivers.arm import StreamProgress, StreamResult

    q0 = np.array(arm.state().q)
    t = np.arange(0.0, 2.0, 0.002)
    v = 1.5 * np.clip(np.minimum(t, t[-1] - t) / 0.6, 0.0, 1.0)
    q = q0 + np.outer(np.cumsum(v) * 0.002, [1.0, 0, 0, 0, 0, 0])
    arm.start_execute(
        t, q, np.zeros(len(t), bool), checks=StreamChecks(track_tol_rad=track_tol_rad)
    )
    stalled = False
    while True:
        r = arm.poll_execute(0.01)
        if isinstance(r, StreamResult):
            return stalled
        assert isinstance(r, StreamProgress)
        if not stalled and r.t_reached > 0.8:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(stall_s)
            os.kill(pid, signal.SIGCONT)
            stalled = True


@pytest.mark.timing
def test_a_stalled_simulator_does_not_blame_the_client_for_a_jump() -> None:
    """The simulator held still 60 ms (a loaded machine's scheduling, here SIGSTOP) while the
    client kept sending a fast joint move: the targets that queued meanwhile arrive at once.
    That is the simulator's own lateness, not a jump the client made: the stream goes on (a
    calibration dry run under load once ended in a protective stop this way), and the arm
    moves over the missed cycles as it would have in them: as far from its target as without
    a stall (47.6 mrad measured; 113 mrad when the late cycle was one 20 ms step, which on a
    curved path read as a false tracking fault in a kiosk dry run)."""
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        try:
            assert _stall_mid_stream(arm, sim.proc.pid, 0.06)
            rec = sim.record()
        finally:
            arm.disconnect()
    assert not [w for _t, w in rec["fault_log"] if "target jump" in w], rec["fault_log"]
    assert rec["safety_mode"] == 1
    assert any(ms >= 40.0 for _t, ms in rec["cycle_stalls_ms"]), rec["cycle_stalls_ms"]
    # 47.0 to 49.8 mrad in 45 runs idle, up to 64.9 in 30 runs beside two CPU burners (the
    # stall's cycles split by the scheduler); the one-step catch-up this guards against: 113
    assert rec["servo_err_max"] < 0.08, rec["servo_err_max"]


@pytest.mark.timing
def test_a_stalled_driver_skips_the_cycles_it_missed_instead_of_a_burst() -> None:
    """The driver process held still 40 ms mid-stream: it goes on from the sample it reached,
    one target a cycle, so the controller sees no jump (sending the missed cycles' targets
    back to back would reach it in one cycle as a 40 ms step)."""
    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        try:
            assert _stall_mid_stream(arm, arm._proc.pid)
            rec = sim.record()
        finally:
            arm.disconnect()
    assert not [w for _t, w in rec["fault_log"] if "target jump" in w], rec["fault_log"]
    assert rec["safety_mode"] == 1


def _driver_stall_mid_stream(
    path: Callable[[np.ndarray, np.ndarray], np.ndarray],
    at_s: float,
    stall_s: float,
    watchdog_hz: float,
    push: str | None = None,
) -> tuple[Any, dict]:
    """Stream ``path(t, q0)`` (2 s from the arm's measured q0, lamp off, the run's checks);
    the driver process held still (SIGSTOP) ``stall_s`` once the stream passed ``at_s``,
    then, with ``push``, that fault command at once (inside the widened bound's window).
    The stream's result or fault, and the simulator's record."""
    import os
    import signal

    from drivers.arm import StreamProgress, StreamResult

    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=watchdog_hz)
        arm.connect()
        try:
            t = np.arange(0.0, 2.0, 0.002)
            q = path(t, np.array(arm.state().q))
            arm.start_execute(t, q, np.zeros(len(t), bool), checks=StreamChecks())
            stalled = False
            try:
                while True:
                    r = arm.poll_execute(0.01)
                    if isinstance(r, StreamResult):
                        break
                    assert isinstance(r, StreamProgress)
                    if not stalled and r.t_reached > at_s:
                        os.kill(arm._proc.pid, signal.SIGSTOP)
                        time.sleep(stall_s)
                        os.kill(arm._proc.pid, signal.SIGCONT)
                        stalled = True
                        if push is not None:
                            assert sim.fault(push) == "ok"
                out: Any = r
            except StreamFault as e:
                out = e
            assert stalled
            return out, sim.record()
        finally:
            arm.disconnect()


def _curved(t: np.ndarray, q0: np.ndarray) -> np.ndarray:
    a = 1.2 * 0.5 * (1 - np.cos(np.pi * t / t[-1]))
    return q0 + np.stack(
        [0.8 * np.sin(a), 0.8 * (1 - np.cos(a)), 0.5 * np.sin(2 * a), 0 * a,
         0.6 * np.sin(a), 0.9 * a],
        axis=1,
    )  # fmt: skip


def _cruise(t: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Joint 1 at 1.88 rad/s (0.9 of its limit: a transfer's cruise) and joint 6 at 1.0."""
    ease = np.clip(np.minimum(t, t[-1] - t) / 0.5, 0.0, 1.0)
    v = np.outer(ease, [-1.88, -0.2, 0.34, -0.34, 0.0, 1.0])
    return q0 + np.cumsum(v, axis=0) * 0.002


@pytest.mark.timing
def test_the_arm_coasting_past_the_last_target_in_a_driver_stall_is_not_a_tracking_fault() -> None:
    """The driver process held still 80 ms in a curved 1.2 rad move: the controller's servo
    coasts to the last target it got and overshoots it along the path (14.5 mrad measured
    with the weaker servo the simulator had before 2026-12-15).
    That is not a deviation from the path (drivers.arm.TRACK_AHEAD_S): the stream goes on,
    with the run's 10 mrad tracking bound."""
    from drivers.arm import StreamResult

    # the script's watchdog at 4 Hz (250 ms), not under test here: the test's own SIGCONT
    # after its 80 ms sleep may come late on a loaded machine
    r, rec = _driver_stall_mid_stream(_curved, 0.9, 0.08, 4.0)
    assert isinstance(r, StreamResult), r
    assert rec["safety_mode"] == 1
    assert r.send_gap_ms_max >= 70.0, r  # the stall happened


@pytest.mark.timing
def test_a_driver_stall_in_a_fast_two_joint_move_is_not_a_tracking_fault() -> None:
    """The driver process held still 100 ms in a transfer's cruise. The controller held the
    last target: its servo stopped there and overshot, then each joint caught up at its own
    pace, so for a while the arm was off the path (CI: a calibration move, joint 6 19.9 mrad
    off, a false ``tracking`` fault; here 17 to 19 mrad without the widening). Each joint's
    tracking bound is widened after a send gap by how far its samples moved in the gap
    (drivers.arm.STALL_RECOVERY): the stream goes on with the run's 10 mrad bound."""
    from drivers.arm import StreamResult

    r, rec = _driver_stall_mid_stream(_cruise, 0.8, 0.1, 4.0)
    assert isinstance(r, StreamResult), r
    assert rec["safety_mode"] == 1
    assert r.send_gap_ms_max >= 80.0, r


@pytest.mark.timing
def test_a_push_right_after_a_driver_stall_is_still_a_tracking_fault() -> None:
    """The widening after a send gap is per joint: joint 5 did not move in the gap, so a
    50 mrad push of it at once after the stall is a ``tracking`` fault naming it."""
    e, _rec = _driver_stall_mid_stream(_cruise, 0.8, 0.1, 4.0, "push 4 0.05")
    assert isinstance(e, StreamFault) and e.kind == "tracking", e
    assert "joint 5" in str(e), e


@pytest.mark.timing
def test_a_driver_process_that_crashes_mid_stream_is_a_disconnect_that_names_the_signal() -> None:
    """ur_rtde's reconnect can crash the driver process (SIGSEGV, docs/design.md) before it
    reports anything: the stream ends as a disconnect whose detail gives the exit status, and
    the script's watchdog has the controller drop the lamp."""
    import os
    import signal

    with SimulatorProcess(HOST, FAULTS) as sim:
        arm = UrRtdeArm(HOST, stale_s=0.2, watchdog_hz=10.0)
        arm.connect()
        try:
            t, q = sweep(np.array(arm.state().q), 4.0)
            arm.start_execute(t, q, t > 0.2)
            while arm.poll_execute(0.01).t_reached < 0.6:
                pass
            os.kill(arm._proc.pid, signal.SIGSEGV)
            with pytest.raises(StreamFault) as e:
                while True:
                    arm.poll_execute(0.05)
            assert e.value.kind == "disconnect", e.value
            assert "driver process died (exit -11)" in e.value.detail, e.value.detail
            assert 0.6 <= e.value.t_reached < 4.0
            assert not arm.streaming
            deadline = time.monotonic() + 1.0
            while sim.record()["dout"] & 1 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert sim.record()["dout"] & 1 == 0
        finally:
            arm.disconnect()
