"""A dry run's simulator: its own port set, never a stale simulator's."""

from __future__ import annotations

import pytest

from drivers.ursim.launch import (
    SimulatorProcess,
    dashboard_serial,
    next_loopback,
    ports_held,
    start_on_free_host,
)

pytestmark = pytest.mark.slow  # starts simulator processes

HOST = "127.0.0.201"


def test_next_loopback_wraps_within_the_last_octet() -> None:
    assert next_loopback("127.0.0.1") == "127.0.0.2"
    assert next_loopback("127.0.0.254") == "127.0.0.1"
    assert next_loopback("127.3.4.9") == "127.3.4.10"


def test_a_stale_simulator_is_skipped_and_never_driven() -> None:
    with SimulatorProcess(HOST) as stale:
        assert ports_held(HOST)
        before = stale.state()
        fresh = start_on_free_host(HOST)
        try:
            # the new one sits on the next address, and is the child just started
            assert fresh.host == next_loopback(HOST) != stale.host
            assert dashboard_serial(fresh.host) == fresh.serial != stale.serial
            after = stale.state()
            # the stale simulator was asked nothing: no command, no program, no lamp
            assert after["servo_count"] == before["servo_count"] == 0
            assert after["runtime_state"] == before["runtime_state"]
        finally:
            fresh.stop()
    assert not ports_held(HOST)
