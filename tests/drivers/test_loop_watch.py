"""The streaming loop's watcher and what the caller does with its report.

ur_rtde reconnects a dropped link inline, in the calling thread: a driver whose loop is inside
such a call sends nothing, and the run's heartbeat would name a lost link ``heartbeat`` (CI,
issue 16). The watcher thread (:class:`drivers.arm.LoopWatch`) reports a loop that has not
finished a cycle for STUCK_S; the caller stops the driver and names the fault ``disconnect``.
The simulator-driven case (a controller that answers no new connection for a while) is in
tests/drivers/test_ursim.py.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from typing import Any

import numpy as np
import pytest

from drivers.arm import STUCK_S, WATCH_PERIOD_S, LoopWatch, StreamFault, UrRtdeArm, stuck_time

pytestmark = pytest.mark.fast


class Sink:
    def __init__(self) -> None:
        self.msgs: list[tuple[Any, ...]] = []

    def __call__(self, msg: tuple[Any, ...]) -> None:
        self.msgs.append(msg)


def test_a_loop_that_stops_beating_is_reported_once() -> None:
    sink = Sink()
    w = LoopWatch(sink, lambda: 1.25, threading.RLock())
    w.beat = 7
    w.start()
    try:
        deadline = time.monotonic() + 20 * STUCK_S
        while not sink.msgs and time.monotonic() < deadline:
            time.sleep(WATCH_PERIOD_S)
        time.sleep(3 * STUCK_S)  # and only once
    finally:
        w.stop()
    assert len(sink.msgs) == 1, sink.msgs
    kind, t_reached, stuck = sink.msgs[0]
    assert kind == "stuck" and t_reached == 1.25 and stuck >= STUCK_S - 1e-9


def test_a_beating_loop_and_a_stopped_watch_report_nothing() -> None:
    sink = Sink()
    w = LoopWatch(sink, lambda: 0.0, threading.RLock())
    w.start()
    end = time.monotonic() + 3 * STUCK_S
    k = 0
    while time.monotonic() < end:  # a loop that finishes a cycle every 2 ms
        k += 1
        w.beat = k
        time.sleep(0.002)
    w.stop()  # then the loop ends (or names a fault itself): silence is not stuck
    time.sleep(3 * STUCK_S)
    assert sink.msgs == []


def test_stuck_time_counts_waits_for_a_cpu_not_a_stopped_process() -> None:
    p = WATCH_PERIOD_S
    assert stuck_time(p, 0.0) == p and stuck_time(2.5 * p, 0.0) == 2.5 * p  # on time
    # 200 ms late, 150 ms of it waiting for a CPU (a loaded machine): the loop, not stuck,
    # had its turns meanwhile; if it did not beat, it is stuck
    assert stuck_time(p + 0.2, 0.15) == pytest.approx(p + 0.2)
    # 200 ms late and not waiting for a CPU: SIGSTOP, or the interpreter lock held by the loop
    assert stuck_time(p + 0.2, 0.01) == 0.0
    # the loop itself waited for a CPU most of the time: starved, not blocked in a call
    assert stuck_time(p, 0.0, 0.8 * p) == 0.0 and stuck_time(p + 0.2, 0.15, 0.2) == 0.0
    assert stuck_time(p, 0.0, 0.1 * p) == p  # it slept in a call: counts


def test_a_watch_stopped_under_the_pipes_lock_sends_nothing_after() -> None:
    sink, lock = Sink(), threading.RLock()
    w = LoopWatch(sink, lambda: 0.0, lock)
    w.start()
    with lock:  # what the loop does before its last word ("stopping", "done")
        time.sleep(2 * STUCK_S)  # the watcher is due meanwhile, and waits for the lock
        w.stop()
        sink(("stopping",))
    time.sleep(3 * WATCH_PERIOD_S)
    assert sink.msgs == [("stopping",)]


class DriverEnd:
    """The driver's end of the pipe for one stream: the test sends its messages."""

    def __init__(self) -> None:
        self.client, self.end = mp.Pipe()

    def send(self, *msg: Any) -> None:
        self.end.send((1, *msg))


class FakeProcess:
    def __init__(self) -> None:
        self.killed = False

    def is_alive(self) -> bool:
        return not self.killed

    def kill(self) -> None:
        self.killed = True

    def join(self, timeout: float | None = None) -> None:
        pass


def _streaming(d: DriverEnd) -> tuple[UrRtdeArm, FakeProcess]:
    arm = UrRtdeArm("127.0.0.1")
    proc = FakeProcess()
    arm._conn, arm._proc = d.client, proc  # a connected arm's pipe and driver process
    t = np.arange(0.0, 1.0, 0.002)
    arm.start_execute(t, np.zeros((len(t), 6)), np.zeros(len(t), bool))
    assert d.end.recv()[1] == "execute"
    return arm, proc


def test_a_stuck_report_stops_the_driver_and_names_the_lost_link() -> None:
    d = DriverEnd()
    arm, proc = _streaming(d)
    d.send("progress", 0.4, (0.0,) * 6, True)
    d.send("stuck", 0.42, 0.26)
    with pytest.raises(StreamFault) as e:
        arm.poll_execute(1.0)
        arm.poll_execute(1.0)
    assert e.value.kind == "disconnect" and e.value.t_reached == pytest.approx(0.42)
    assert "did not return for 260 ms" in e.value.detail
    assert proc.killed and not arm.streaming  # its sockets close: the script's watchdog acts


def test_a_driver_that_dies_while_stopping_keeps_the_fault_it_named() -> None:
    d = DriverEnd()
    arm, _ = _streaming(d)
    d.send("stopping", "interlock", 0.3, "interlock input 0 opened")
    assert arm.poll_execute(0.2).lamp_on is False  # stopping: the caller waits for it
    d.end.close()  # then the process ends (ur_rtde can crash on a dropped link)
    with pytest.raises(StreamFault) as e:
        for _ in range(10):
            arm.poll_execute(0.2)
    assert e.value.kind == "interlock" and e.value.t_reached == pytest.approx(0.3)
    assert "ended while stopping" in e.value.detail


def test_a_driver_that_dies_before_it_could_name_a_stopped_program_is_a_lost_link() -> None:
    # a stopped program is named only once the receive link showed (or not) an e-stop: a
    # driver that died meanwhile leaves a lost link, and a resume then captures again
    d = DriverEnd()
    arm, _ = _streaming(d)
    d.send("stopping", "program-stopped", 0.3, "the control script is not running")
    arm.poll_execute(0.2)
    d.end.close()
    with pytest.raises(StreamFault) as e:
        for _ in range(10):
            arm.poll_execute(0.2)
    assert e.value.kind == "disconnect" and "program-stopped" in e.value.detail


def test_a_stuck_report_while_stopping_waits_for_the_driver() -> None:
    d = DriverEnd()
    arm, proc = _streaming(d)
    d.send("stopping", "estop", 0.3, "emergency stop")
    d.send("stuck", 0.3, 0.26)  # its stop steps block: STOPPING_S bounds them, not this
    assert arm.poll_execute(0.2).lamp_on is False and not proc.killed
    d.send("fault", "estop", 0.3, "emergency stop", None)
    with pytest.raises(StreamFault) as e:
        arm.poll_execute(1.0)
    assert e.value.kind == "estop"
