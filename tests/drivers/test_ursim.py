"""The controller simulator, driven by the real ur_rtde 1.6.5 client, and the arm driver.

The simulator runs as a subprocess (in-process it deadlocks ur_rtde) on its own loopback
address; the tests touch nothing else.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.arm import PERIOD_S, SETTLE_S, StreamFault, UrRtdeArm
from drivers.ursim.launch import SimulatorProcess
from planning.robot import dh_forward

pytestmark = pytest.mark.slow

HOST = "127.0.0.7"
LAMP, INTERLOCK = 0, 1


@pytest.fixture()
def sim():
    with SimulatorProcess(HOST) as s:
        s.fault(f"di {INTERLOCK} 1")  # the door is closed
        yield s


def _connected_at_dry_run_tolerances() -> tuple[UrRtdeArm, np.ndarray]:
    """A connected arm with the dry run's tolerances (sim.stale_state_s 0.2 s,
    sim.watchdog_hz 5: a stall of this process or the simulator's on a loaded machine is not
    what these tests are about) and its joint angles now."""
    arm = UrRtdeArm(HOST, lamp_output=LAMP, interlock_input=INTERLOCK, stale_s=0.2, watchdog_hz=5.0)
    arm.connect()
    return arm, np.array(arm.state().q)


@pytest.mark.timing  # servoJ tracking in real time
def test_unmodified_ur_rtde_interfaces_work(sim) -> None:
    import json
    import subprocess
    import sys
    from pathlib import Path

    probe = Path(__file__).with_name("ur_rtde_probe.py")
    r = subprocess.run(
        [sys.executable, str(probe), HOST], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["dash_connected"] and "RUNNING" in out["robotmode"]
    t = dh_forward(np.array(out["q"]))
    assert np.allclose(
        out["tcp"][:3], [-t[0, 3], -t[1, 3], t[2, 3]], atol=1e-9
    )  # UR's base: DH turned by pi
    assert out["robot_mode"] == 7 and out["safety_mode"] == 1
    assert out["dout3"] and out["din1"] and out["program_running"]
    assert out["movej_ok"] and out["movej_error"] < 1e-4
    assert out["servo_error"] < 0.01
    assert out["speedj_moved"] > 0.02 and out["stopj_stopped_short"]
    assert out["movel_ok"] and out["movel_error_m"] < 1e-4
    assert out["pstop_seen"] and out["pstop_program_stopped"] and out["pstop_released"]
    assert out["reupload"] and out["running_again"]
    assert out["estop_seen"] and out["trigger_pstop"]


@pytest.mark.timing  # the lamp's schedule on the simulator's clock
def test_stream_and_lamp_schedule(sim) -> None:
    arm, q0 = _connected_at_dry_run_tolerances()
    t = np.arange(0, 2.0, 0.002)
    q = q0 + np.outer(0.1 * np.sin(2 * t), [1, 0, 0, 0, 0, 0])
    lamp = (t > 0.5) & (t < 1.5)
    res = arm.execute(t, q, lamp)
    assert res.cycles == len(t) and res.t_reached == pytest.approx(
        t[-1]
    )  # periods: uvd bench streaming
    log = sim.state()["dout_log"]
    ons = [e for e in log if e[1] & 1]
    offs = [e for e in log if not e[1] & 1 and e[0] > ons[0][0]]
    assert ons and offs and 0.9 < offs[0][0] - ons[0][0] < 1.1  # about 1 s of lamp, as scheduled
    arm.disconnect()


@pytest.mark.timing  # the lamp off within a cycle or a watchdog period
@pytest.mark.parametrize(
    ("fault", "kind"),
    [
        ("protective_stop", "protective-stop"),
        ("estop", "estop"),
        (f"di {INTERLOCK} 0", "interlock"),
        ("drop", "disconnect"),
        ("freeze 200", "stale-state"),
    ],
)
def test_faults_stop_the_stream_and_the_lamp(sim, fault: str, kind: str) -> None:
    arm = UrRtdeArm(HOST, lamp_output=LAMP, interlock_input=INTERLOCK)
    arm.connect()
    q0 = np.array(arm.state().q)
    t = np.arange(0, 3.0, 0.002)
    q = q0 + np.outer(0.05 * t, [1, 0, 0, 0, 0, 0])
    lamp = np.ones(len(t), bool)
    timer = threading.Timer(2.0, lambda: sim.fault(fault))
    timer.start()
    with pytest.raises(StreamFault) as e:
        arm.execute(t, q, lamp)
    timer.join()
    assert e.value.kind == kind, e.value
    assert 0.0 < e.value.t_reached < 3.0
    st = sim.state()
    deadline = time.monotonic() + 1.0  # the simulator's watchdog may not have fired yet
    while st["dout"] & 1 and time.monotonic() < deadline:
        time.sleep(0.02)
        st = sim.state()
    label = {
        "protective-stop": "protective stop",
        "estop": "emergency stop",
        "interlock": f"digital input {INTERLOCK} = 0",
        "disconnect": "connections dropped",
        "stale-state": "output frozen",
    }[kind]
    t_fault = [f[0] for f in st["fault_log"] if f[1] == label][-1]
    # a lost link: the 25 Hz script watchdog (40 ms) and 20 ms of this Python simulator's
    # cycle and scheduling latency (measured: 54 to 58 ms on the idle 2-core VM); frozen
    # state: the driver's 50 ms stale-state guard
    limit = 0.010 + {"disconnect": 0.050, "stale-state": 0.052}.get(kind, 0.0)
    # the simulator does not count its own stalls (a Python process under load) toward the
    # RTDE watchdog, as a controller that never stalls would not: neither does the bound
    limit += sum(
        ms / 1e3 for at, ms in st.get("cycle_stalls_ms", []) if t_fault <= at <= t_fault + 0.5
    )
    at_limit = [d[1] for d in st["dout_log"] if d[0] <= t_fault + limit]
    assert at_limit and at_limit[-1] & 1 == 0, (t_fault, st["dout_log"])  # the lamp is off by then
    assert st["dout"] & 1 == 0
    arm.disconnect()


@pytest.mark.timing  # the stream's report against the caller's heartbeat
def test_a_link_that_stays_down_ends_the_stream_as_disconnect_not_heartbeat(sim) -> None:
    # the controller answers no new connection for 20 s: ur_rtde's inline reconnect blocks the
    # driver's loop (or its lamp-off) in the call; the watcher reports it, the caller stops
    # the driver then, not when the link is back, and never goes without news for long
    from drivers.arm import StreamProgress

    arm, q0 = _connected_at_dry_run_tolerances()
    t = np.arange(0, 4.0, 0.002)
    q = q0 + np.outer(0.05 * t, [1, 0, 0, 0, 0, 0])
    arm.start_execute(t, q, np.ones(len(t), bool))
    t0, dropped = time.monotonic(), None
    with pytest.raises(StreamFault) as e:
        while True:
            if dropped is None and time.monotonic() - t0 > 1.5:
                sim.fault("drop 20000")
                dropped = time.monotonic()
            assert isinstance(arm.poll_execute(0.01), StreamProgress)
    assert dropped is not None and time.monotonic() - dropped < 20.0, "waited for the link"
    assert e.value.kind == "disconnect", e.value
    # the watcher's report, the stop it started, or ur_rtde's crash in the reconnect (exit -11,
    # docs/design.md) before either: each is a disconnect, none waited for the link or the deadline
    detail = e.value.detail
    assert any(s in detail for s in ("did not return", "stopping", "process died")), detail
    assert "deadline" not in detail, detail
    assert not arm.streaming
    # the script's watchdog stopped the program: the controller dropped the lamp
    deadline = time.monotonic() + 1.0
    st = sim.state()
    while st["dout"] & 1 and time.monotonic() < deadline:
        time.sleep(0.02)
        st = sim.state()
    assert st["dout"] & 1 == 0
    arm.disconnect()


@pytest.mark.timing  # the 500 Hz stream benchmark
def test_bench_streaming_json() -> None:
    import json
    import subprocess
    import sys

    # the JSON contract; the figures under load are the benchmark's business, not a test's
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "bench",
            "streaming",
            "--json",
            "--runs",
            "1",
            "--load",
            "none",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    # servoJ commands as the simulator's 500 Hz loop saw them (one per loop tick while servoing):
    # no cycle serves a command twice, so at most the 3000 samples and the settle after them
    # (how many of them a loaded machine delivers in time is the benchmark's figure)
    settle = int(SETTLE_S / PERIOD_S)
    assert res["commanded"] == 3000 and 0 < res["cycles"] <= 3000 + settle
    assert set(res["period_ms"]) == {"p50", "p99", "max"} and res["period_ms"]["p50"] > 0
    assert res["tracking_error_rad_max"] >= 0 and res["missed"] >= 0
    # the driver's own loop and the bare timer loop it is compared with, the same length
    assert res["driver"]["late_cycles"] >= 0 and res["driver"]["period_ms_p99"] > 0
    assert res["timer_floor"]["cycles"] == 3000 and res["timer_floor"]["late_cycles"] >= 0


@pytest.mark.timing  # a stale state would stop the stream
def test_a_client_that_stops_reading_does_not_hold_up_the_others(sim) -> None:
    import socket
    import struct

    # a raw RTDE client asks for 500 Hz state, starts it and never reads again
    raw = socket.create_connection((HOST, 30004))
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)

    def package(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">HB", 3 + len(body), kind[0]) + body

    raw.sendall(
        package(b"O", struct.pack(">d", 500.0) + b"timestamp,actual_q,actual_qd,actual_TCP_pose")
    )
    raw.sendall(package(b"S", b""))
    try:
        arm = UrRtdeArm(HOST, lamp_output=LAMP, interlock_input=INTERLOCK)
        arm.connect()
        q0 = np.array(arm.state().q)
        t = np.arange(0, 3.0, 0.002)
        q = q0 + np.outer(0.1 * np.sin(2 * t), [1, 0, 0, 0, 0, 0])
        res = arm.execute(t, q, np.zeros(len(t), bool))  # stale state would stop it
        st = sim.state()
        arm.disconnect()
    finally:
        raw.close()
    # the stream ran to its end: a loop held up by the stuck client would have stopped the
    # state output, and the driver's stale-state guard (50 ms) the stream
    assert res.cycles == len(t)
    # every command was read off the socket, and the controller cycles kept serving them: two
    # commands in one cycle (one of them unserved) is the machine's scheduling jitter, 70 of
    # 1504 measured once on a quiet 2-core VM; a loop that stalled for the stuck client each
    # time would serve far fewer
    arrived, served = len(st["arrival_log"]), len(st["servo_log"])
    assert arrived >= len(t) and served >= 0.85 * arrived, (arrived, served)


@pytest.mark.timing  # the client's silences are measured on the simulator's clock
def test_the_record_shows_the_clients_silences_and_what_the_watchdog_saw(sim) -> None:
    """A silence of the control link while the watchdog is armed is in ``input_gaps_ms``;
    one long enough stops the program, and the fault log says how long the client was
    silent: a stalled driver and a stalled simulator (``cycle_stalls_ms``) can be told apart
    in a dry run's simulator.json."""
    import rtde_control
    import rtde_receive

    recv = rtde_receive.RTDEReceiveInterface(HOST)
    ctrl = rtde_control.RTDEControlInterface(
        HOST, -1.0, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
    )
    try:
        q = recv.getActualQ()
        # 250 ms: a pause of this process on a loaded machine stays well within it
        assert ctrl.setWatchdog(4.0)
        for _ in range(20):
            ctrl.servoJ(q, 0.0, 0.0, 0.002, 0.1, 300)
            time.sleep(0.002)
        time.sleep(0.06)  # silent, within the watchdog's period
        for _ in range(20):
            ctrl.servoJ(q, 0.0, 0.0, 0.002, 0.1, 300)
            time.sleep(0.002)
        time.sleep(1.0)  # silent past it
        st = sim.state(brief=True)
    finally:
        ctrl.disconnect()
        recv.disconnect()
    gaps = [ms for _, ms in st["input_gaps_ms"]]
    assert any(55.0 <= ms < 250.0 for ms in gaps), gaps  # the short silence, as it arrived
    stops = [what for _, what in st["fault_log"] if what.startswith("RTDE watchdog")]
    assert len(stops) == 1, st["fault_log"]
    silent_ms = float(stops[0].split("for ")[1].split(" ms")[0])
    assert silent_ms >= 250.0  # the watchdog's period passed with no control input
    assert not st["cycle_stalls_ms"] or all(ms < silent_ms for _, ms in st["cycle_stalls_ms"])
    # the handshake commands the script took: watchdog (35) among them
    assert 35 in [code for _, code in st["command_log"]]


def test_reconnect_after_a_controller_restart() -> None:
    host = "127.0.0.8"
    arm = UrRtdeArm(host, lamp_output=LAMP)
    with SimulatorProcess(host):
        arm.connect()
        assert arm.state().connected
    # the controller is gone: the driver's state says so (a DriverError would mean the
    # driver process itself died); it does not hang and does not take uvd down with it
    deadline = time.monotonic() + 3.0
    while arm.state().connected and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not arm.state().connected
    arm.disconnect()
    with SimulatorProcess(host):
        arm.connect()
        st = arm.state()
        assert st.connected and st.safety_mode == 1
        # every motion is a checked, streamed trajectory (there is no unchecked moveJ)
        t = np.arange(0.0, 1.0, 0.002)
        s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
        q = np.array(st.q) + np.outer(s, [0.05, 0, 0, 0, 0, 0])
        arm.execute(t, q, np.zeros(len(t), bool))
        assert abs(arm.state().q[0] - st.q[0] - 0.05) < 1e-3
        arm.disconnect()
