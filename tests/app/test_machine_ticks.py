"""The machine's tick accounting (run.json's ``ticks``: the longest tick per state, and where
a slow tick's time went), the faulted stream's own timing in ``work.stream``, and long work
(the preflight checks, saving a frame) kept out of the tick, with the scripted arm and
camera of test_machine (no simulator)."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest

from app.config import UvdConfig
from app.machine import TICK_BUDGET_MS, State, Work
from drivers.arm import StreamFault, StreamProgress, StreamResult
from tests.app.test_machine import ScriptedArm, ScriptedHooks, machine, run_until

pytestmark = pytest.mark.fast

POINTS = np.array([[0.8, 0.0, 0.0], [0.8, 0.07, 0.0], [0.8, 0.14, 0.0]])


class SlowSaveHooks(ScriptedHooks):
    """Saving after a transition takes ``delay_s`` (a slow disk)."""

    def __init__(self, delay_s: float) -> None:
        super().__init__(POINTS)
        self.delay_s = delay_s
        self.saved_in: list[tuple[str, str]] = []  # (what, thread name)

    def saved(self, what: str, work: Work, extra: dict[str, Any] | None = None) -> None:
        self.saved_in.append((what, threading.current_thread().name))
        if what == "transition":
            time.sleep(self.delay_s)


def test_a_slow_tick_is_recorded_with_where_its_time_went() -> None:
    hooks = SlowSaveHooks(delay_s=2 * TICK_BUDGET_MS / 1000)
    m = machine(hooks=hooks)
    run_until(m, lambda m: m.state == State.HOME, 120.0)
    rep = m.tick_report()
    assert rep["count"] >= 2 and rep["over_budget"].get("CONNECT", 0) >= 1
    slow = [r for r in rep["slowest"] if r["state"] == "CONNECT"]
    assert slow and slow[0]["ms"] >= 2 * TICK_BUDGET_MS
    # the transition's save is where the time went, not the guards or the step's checks
    parts = slow[0]["parts_ms"]
    assert parts["transition saved"] >= 0.9 * 2 * TICK_BUDGET_MS
    assert parts["transition saved"] == max(parts.values())
    assert rep["max_ms_by_state"]["CONNECT"] == pytest.approx(slow[0]["ms"], abs=0.1)
    # a sleep is time off the CPU: the record says the thread was asleep, not busy
    assert slow[0]["asleep_ms"] >= 0.5 * 2 * TICK_BUDGET_MS
    assert slow[0]["cpu_ms"] < slow[0]["asleep_ms"]
    assert m.summary()["ticks"]["count"] == m.ticks


def test_ticks_within_the_budget_leave_no_slow_records() -> None:
    m = machine(hooks=SlowSaveHooks(delay_s=0.0))
    run_until(m, lambda m: m.state == State.HOME, 120.0)
    rep = m.tick_report()
    within = {s for s, ms in rep["max_ms_by_state"].items() if ms <= TICK_BUDGET_MS}
    # a state whose ticks were all within the budget is never listed, and every listed tick
    # was over it (which states those are, the machine's load decides: under a loaded suite
    # every state had a tick over 50 ms once, so which ones is not asserted)
    assert not [r for r in rep["slowest"] if r["state"] in within], rep
    assert all(r["ms"] > TICK_BUDGET_MS for r in rep["slowest"]), rep["slowest"]
    assert set(rep["max_ms_by_state"]) >= {"IDLE", "CONNECT"}, rep


def test_the_frame_is_saved_in_the_worker_and_the_checks_run_there() -> None:
    hooks = SlowSaveHooks(delay_s=0.0)
    m = machine(hooks=hooks)
    run_until(m, lambda m: m.state == State.PERCEIVE, 180.0)
    where = dict(hooks.saved_in)
    assert where["capture"].startswith("uvd-work")  # not the tick's thread
    assert m.preflight is not None and m.preflight["problems"] == []


def test_a_faulted_stream_keeps_its_own_timing() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.CAPTURE, 180.0)
    home = m.work.stream
    assert home is not None and home["motion"] == "home" and "fault" not in home
    # the clean stream faults: its own cycles and longest command gap replace the home's
    stats = {
        "cycles": 1234,
        "late_cycles": 3,
        "period_ms_p50": 2.0,
        "period_ms_p99": 2.1,
        "period_ms_max": 131.0,
        "send_gap_ms_max": 131.5,
        "send_gap_at_s": 2.468,
        "checks_us_p50": 50.0,
        "checks_us_max": 300.0,
        "lamp_on_s": 0.8,
        "gated_cycles": 0,
    }
    arm.stream_script = [StreamProgress(0.1, arm.q, False, 0.0)] * 2 + [
        StreamFault("program-stopped", 2.468, "the control script is not running", stats)
    ]
    run_until(m, lambda m: m.finished, 240.0)
    assert m.state == State.FAULT and m.faults[0].kind == "program-stopped"
    st = m.work.stream
    assert st is not None and st["motion"] == "clean" and st["fault"] == "program-stopped"
    assert st["cycles"] == 1234 and st["send_gap_ms_max"] == 131.5
    assert st["send_gap_at_s"] == 2.468


def test_a_finished_stream_reports_its_longest_command_gap() -> None:
    cfg = UvdConfig()
    arm = ScriptedArm(cfg)
    arm.stream_script = [
        StreamResult(
            1.0, 500, 0, 2.0, 2.1, 4.0, send_gap_ms_max=4.2, send_gap_at_s=0.5, setup_ms=120.0
        )
    ]
    m = machine(cfg, arm)
    run_until(m, lambda m: m.state == State.CAPTURE, 180.0)
    st = m.work.stream
    assert st is not None and st["send_gap_ms_max"] == 4.2 and st["send_gap_at_s"] == 0.5
    assert st["setup_ms"] == 120.0
