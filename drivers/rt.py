"""Real-time scheduling for the processes that run 500 Hz loops: the priority and the wait
on absolute deadlines (the arm's streaming loop and the timer-floor probe use both)."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


def realtime_priority(priority: int) -> bool:
    """SCHED_FIFO for this process's threads (as a real controller's are), when allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, AttributeError, OSError):
        return False


@contextmanager
def normal_priority() -> Iterator[None]:
    """The calling thread at SCHED_OTHER for a block of long CPU work (loading compiled
    kernels), then back to the policy it had: a second of CPU at SCHED_FIFO would starve the
    rest of the machine and trip the kernel's real-time throttling."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, AttributeError, OSError):
        yield
        return
    try:
        yield
    finally:
        try:
            os.sched_setscheduler(0, policy, param)
        except (PermissionError, OSError):
            pass


def wait_until(deadline: float) -> None:
    """Sleep to ``deadline`` (monotonic), spinning only for its last 0.25 ms. ur_rtde's
    ``waitPeriod`` spins for the whole remainder of the period: with SCHED_FIFO that keeps a
    core busy, and the kernel's real-time throttling (95% of each second by default) then
    stops every real-time thread on it for up to 50 ms, which the watchdogs see as a stall."""
    rest = deadline - time.monotonic()
    if rest > 0.00025:
        time.sleep(rest - 0.00025)
    while time.monotonic() < deadline:
        pass


def timer_floor(seconds: float, period_s: float, priority: int, out: Any) -> None:
    """The platform's floor for a periodic loop: the driver's own wait (:func:`wait_until`)
    on absolute deadlines with no work at all, at the driver's priority. What it misses is
    what the machine (scheduler, hypervisor, the rest of the load) takes, whatever the code.
    Sends (late cycles over two periods, the largest lateness in ms) on ``out``."""
    realtime_priority(priority)
    n = int(seconds / period_s)
    nxt = time.monotonic()
    late, worst = 0, 0.0
    for _ in range(n):
        nxt += period_s
        wait_until(nxt)
        lag = time.monotonic() - nxt
        worst = max(worst, lag)
        if lag > period_s:  # the next deadline passed: a cycle's command would be missing
            late += 1
    out.send((late, n, worst * 1e3))
