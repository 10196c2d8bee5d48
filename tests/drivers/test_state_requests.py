"""The client side of the driver pipe's state requests (``UrRtdeArm.state``), against a
driver end that answers late: a tick's request is bounded by its timeout, a late answer to
a recent state request serves the next one, an old one is dropped, and no other request takes
a state answer as its own."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from typing import Any

import pytest

from drivers.arm import STATE_MAX_AGE_S, STATE_TIMEOUT_S, StateTimeout, UrRtdeArm

pytestmark = pytest.mark.fast


def _state(n: int) -> tuple[Any, ...]:
    """A state answer whose first joint says which request it answers."""
    return ((float(n), 0.0, 0.0, 0.0, 0.0, 0.0), (0.0,) * 6, 7, 1, False, False, 1, 0, True)


class LateDriver:
    """The driver's end of the pipe: answers each request ``delay_s`` after it came."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self.client, self.end = mp.Pipe()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        try:
            while True:
                rid, op, *_ = self.end.recv()
                time.sleep(self.delay_s)
                self.end.send((rid, "ok", _state(rid) if op == "state" else None))
        except (EOFError, OSError, ValueError):  # the test closed the pipe
            return

    def close(self) -> None:
        self.client.close()
        self.end.close()


def _arm(driver: LateDriver) -> UrRtdeArm:
    arm = UrRtdeArm("127.0.0.1")
    arm._conn = driver.client  # the pipe a connected arm has to its driver process
    return arm


def test_a_late_answer_serves_the_next_state_request() -> None:
    d = LateDriver(delay_s=1.5 * STATE_TIMEOUT_S)
    try:
        arm = _arm(d)
        t0 = time.monotonic()
        with pytest.raises(StateTimeout):
            arm.state(STATE_TIMEOUT_S)
        assert time.monotonic() - t0 < STATE_TIMEOUT_S + 0.5 * STATE_TIMEOUT_S
        # the next tick: the first request's answer arrives within this one's bound
        st = arm.state(STATE_TIMEOUT_S)
        assert st.q[0] == 1.0
        # and the second request's answer serves the third
        time.sleep(2 * STATE_TIMEOUT_S)
        assert arm.state(STATE_TIMEOUT_S).q[0] == 2.0
    finally:
        d.close()


def test_an_answer_older_than_the_bound_is_dropped() -> None:
    d = LateDriver(delay_s=STATE_MAX_AGE_S + 0.05)
    try:
        arm = _arm(d)
        with pytest.raises(StateTimeout):
            arm.state(STATE_TIMEOUT_S)
        time.sleep(STATE_MAX_AGE_S + 0.1)  # request 1's answer is there, but too old
        d.delay_s = 0.0
        # request 2 is answered only after request 1's stale answer has been read and dropped
        st = arm.state(1.0)
        assert st.q[0] == 2.0
    finally:
        d.close()


def test_another_request_never_takes_a_state_answer() -> None:
    d = LateDriver(delay_s=1.5 * STATE_TIMEOUT_S)
    try:
        arm = _arm(d)
        with pytest.raises(StateTimeout):
            arm.state(STATE_TIMEOUT_S)
        d.delay_s = 0.0
        arm.lamp(False, timeout_s=1.0)  # its own answer, after the state answer it drops
        assert arm.state(1.0).q[0] == 3.0  # request 1's answer was used up by nobody: gone
    finally:
        d.close()
