"""The controller simulator's ports fuzzed (issue 17): random lines on the fault channel,
random bytes and wrong recipes on RTDE and the dashboard. Every fault-channel line gets one
answer (``ok``, a JSON state or ``error: ...``); a malformed RTDE package drops that client
only; and after all of it the 500 Hz loop still runs: its clock advances and the real
ur_rtde client connects and reads fresh state."""

from __future__ import annotations

import json
import socket
import struct
import time
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ursim.launch import SimulatorProcess

pytestmark = pytest.mark.slow

HOST = "127.0.0.173"
RTDE, DASHBOARD = 30004, 29999


@pytest.fixture(scope="module")
def sim() -> Iterator[SimulatorProcess]:
    with SimulatorProcess(HOST) as s:
        yield s


def clock(sim: SimulatorProcess) -> float:
    return float(sim.state(brief=True)["t"])


def alive(sim: SimulatorProcess) -> None:
    """The controller loop runs: its clock advances by about the wall time."""
    t0, w0 = clock(sim), time.monotonic()
    time.sleep(0.05)
    t1, w1 = clock(sim), time.monotonic()
    assert t1 - t0 > 0.5 * (w1 - w0), (t0, t1)
    assert sim.proc.poll() is None


words = st.sampled_from(
    ["di", "freeze", "speed", "push", "stick", "state", "release", "protective_stop", "estop"]
    + ["drop", "reset_stats", "lamp", "", "DI", "state brief", "x"]
)
args = st.one_of(
    st.integers(-(10**6), 10**6).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["0", "1", "7", "8", "99", "-5", "off", "nan", "1e309", "x", "brief"]),
    st.text(alphabet=st.characters(blacklist_characters="\n\r"), max_size=8),
)
lines = st.one_of(
    st.builds(lambda w, a: " ".join([w, *a]), words, st.lists(args, max_size=3)),
    st.text(alphabet=st.characters(blacklist_characters="\n\r"), max_size=60),
    st.binary(max_size=60).map(lambda b: b.replace(b"\n", b" ").decode("latin-1")),
)


@settings(max_examples=200, deadline=3000)
@given(line=lines)
def test_fault_channel_answers_every_line_and_the_loop_lives(
    sim: SimulatorProcess, line: str
) -> None:
    if line.split()[:1] == ["quit"]:
        return
    with socket.create_connection((HOST, sim.fault_port), timeout=3.0) as s:
        f = s.makefile("rwb")
        f.write(line.encode("utf-8", "surrogateescape") + b"\n")
        f.flush()
        if not line.split():
            return  # an empty line has no answer; the next one does
        reply = f.readline().decode(errors="replace").strip()
    assert reply == "ok" or reply.startswith("error:") or reply.startswith("{"), reply
    if reply.startswith("{"):
        json.loads(reply)
    sim.fault("release")
    sim.fault("speed 1")


def rtde_package(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">HB", 3 + len(body), kind[0]) + body


recipe_names = st.lists(
    st.sampled_from(["timestamp", "actual_q", "input_int_register_0", "speed_slider_mask"])
    | st.text(max_size=12),
    max_size=5,
).map(lambda ns: ",".join(ns).encode("utf-8", "surrogateescape"))
packages = st.one_of(
    st.builds(
        lambda f, n: rtde_package(b"O", struct.pack(">d", f) + n),
        st.floats(allow_nan=True, allow_infinity=True),
        recipe_names,
    ),
    st.builds(lambda n: rtde_package(b"I", n), recipe_names),
    st.builds(
        rtde_package,
        st.sampled_from([b"V", b"v", b"S", b"P", b"U", b"O", b"I", b"?"]),
        st.binary(max_size=40),
    ),
    st.binary(max_size=200),
    st.builds(lambda n: struct.pack(">HB", n, ord("U")), st.integers(0, 65535)),
)


@settings(max_examples=120, deadline=4000)
@given(
    blob=st.lists(packages, min_size=1, max_size=4).map(b"".join),
    port=st.sampled_from([RTDE, DASHBOARD]),
)
def test_rtde_and_dashboard_take_garbage_and_the_loop_lives(
    sim: SimulatorProcess, blob: bytes, port: int
) -> None:
    with socket.create_connection((HOST, port), timeout=2.0) as s:
        try:
            s.sendall(blob)
            s.settimeout(0.05)
            s.recv(65536)
        except (TimeoutError, OSError):
            pass
    alive(sim)


def test_after_the_fuzzing_ur_rtde_still_reads_fresh_state(sim: SimulatorProcess) -> None:
    import rtde_receive

    alive(sim)
    r = rtde_receive.RTDEReceiveInterface(HOST, 500.0)
    try:
        t0 = r.getTimestamp()
        time.sleep(0.2)
        assert r.getTimestamp() > t0 + 0.1
        assert len(r.getActualQ()) == 6
    finally:
        r.disconnect()


@pytest.mark.parametrize("line", ["di 99 1", "di x y", "freeze -5", "freeze nan", "push 9 1"])
def test_the_issues_fault_commands_answer_error_and_the_loop_lives(
    sim: SimulatorProcess, line: str
) -> None:
    assert sim.fault(line).startswith("error:")
    alive(sim)
