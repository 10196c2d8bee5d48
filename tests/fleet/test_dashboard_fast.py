"""The dashboard's per-sample path in process: its compiled validators give jsonschema's
verdict on valid and invalid samples, and every valid sample's row reaches the event
stream's pending updates (batched, never coalesced)."""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import jsonschema
import pytest

from app.fleet.dashboard import Fleet, public, sample_row, schema_problem, status_fast_ok
from app.fleet.sim import status
from app.status import SCHEMA_PATH

ODD = ["x", "", 0, 3, -1, 1.0, 0.5, 2.5, -0.1, math.nan, True, False, None, [], [1.0] * 6, {}]


def reference(name: str) -> jsonschema.protocols.Validator:
    s = json.loads(SCHEMA_PATH.read_text())
    return jsonschema.Draft202012Validator({**s, "oneOf": [{"$ref": f"#/$defs/{name}"}]})


def variants(good: dict[str, Any], keys: list[str]) -> list[dict[str, Any]]:
    """``good``, each field missing, each field set to each odd value, an extra field."""
    out = [good, {**good, "extra": 1}]
    for k in keys:
        out.append({x: v for x, v in good.items() if x != k})
        out.extend({**good, k: v} for v in ODD)
    return out


def statuses() -> list[dict[str, Any]]:
    base = status("ward3", "uvd-01", 7, 1.7e9)
    fault = {"kind": "estop", "state": "EXECUTE", "detail": "pressed", "time": 1.7e9}
    with_fault = {**base, "faults": [fault], "q": [0.0] * 6, "tcp_pose": [0.1] * 6}
    out = variants(base, list(base)) + variants(with_fault, ["q", "tcp_pose"])
    for k in fault:  # a fault's own fields
        for v in [*ODD, "NOT-A-STATE"]:
            f = copy.deepcopy(with_fault)
            f["faults"][0][k] = v
            out.append(f)
    out += [{**base, "q": [0.0] * 5}, {**base, "q": [0.0] * 7}, {**base, "q": ["a"] * 6}]
    out += [{**base, "state": s} for s in ("IDLE", "DONE", "FAULT", "ABORTED", "idle")]
    out += [{**base, "mode": m} for m in ("real", "sim")]
    out += [{**base, "schema": s} for s in ("uvd.status/2", "uvd.event/1")]
    return out


def events() -> list[dict[str, Any]]:
    base = {
        "schema": "uvd.event/1",
        "site": "ward3",
        "robot": "uvd-01",
        "run_id": "r1",
        "kind": "transition",
        "from": "PLAN",
        "to": "EXECUTE",
        "time": 1.7e9,
        "detail": "planned",
    }
    out = variants(base, list(base))
    out += [{**base, "kind": "fault", "fault": "estop"}, {**base, "kind": "info"}]
    return out


@pytest.mark.fast
@pytest.mark.parametrize("name", ["status", "event"])
def test_compiled_validator_agrees_with_jsonschema(name: str) -> None:
    fleet = Fleet()
    fast = fleet.check_status if name == "status" else fleet.check_event
    ref = reference(name)
    samples = statuses() if name == "status" else events()
    verdicts = []
    for msg in samples:
        want = ref.is_valid(msg)
        try:
            fast(copy.deepcopy(msg))
            got = True
        except Exception:  # broad on purpose: fastjsonschema's JsonSchemaException and kin
            got = False
        assert got == want, f"{name}: compiled {got}, jsonschema {want}: {msg}"
        verdicts.append(want)
    assert any(verdicts) and not all(verdicts)  # both kinds were tried
    assert verdicts.count(False) > 50


@pytest.mark.fast
def test_hand_check_accepts_only_what_jsonschema_accepts() -> None:
    """The hand-checked fast path may send a valid sample on to the compiled validator,
    never pass an invalid one; with it, the verdict is jsonschema's on every sample."""
    fleet = Fleet()
    ref = reference("status")
    fast_yes = 0
    for msg in statuses():
        want = ref.is_valid(msg)
        if status_fast_ok(copy.deepcopy(msg)):
            assert want, f"hand check passed an invalid sample: {msg}"
            fast_yes += 1
        assert (schema_problem(msg, status_fast_ok, fleet.check_status) is None) == want, msg
    assert fast_yes > 20  # the usual shapes do take the fast path
    assert status_fast_ok(status("sim", "sim-0001", 3, 1.7e9))


@pytest.mark.fast
def test_schema_errors_are_named_as_such() -> None:
    fleet = Fleet()
    key = "uvd/ward3/uvd-01/status"
    fleet.on_status(key, json.dumps({**status("ward3", "uvd-01", 1, 1.0), "lamp": 1}).encode())
    fleet.on_status(key, b"\xff{")
    details = [e["detail"] for e in fleet.log]
    assert "schema: " in details[0] and "lamp" in details[0]
    assert fleet.invalid[key] == 2 and fleet.invalid_total == 2


@pytest.mark.fast
def test_every_valid_sample_reaches_the_stream_and_invalid_ones_are_counted() -> None:
    fleet = Fleet()
    ticks = []
    fleet.notify = lambda: ticks.append(1)
    key = "uvd/ward3/uvd-01/status"
    for seq in range(50):
        fleet.on_status(key, json.dumps(status("ward3", "uvd-01", seq, 1.7e9 + seq)).encode())
    fleet.on_status(key, b"{not json")
    fleet.on_status(key, json.dumps({**status("ward3", "uvd-01", 50, 1.0), "lamp": 1}).encode())
    fleet.on_status(key, json.dumps(status("ward3", "uvd-02", 51, 1.0)).encode())  # not its key
    rows = [json.loads(r) for r in fleet.drain()]
    seqs = [r["robot"]["seq"] for r in rows if r["type"] == "robot"]
    assert seqs == list(range(50))  # each sample's content, in order: none coalesced
    assert [r["robot"]["sent"] for r in rows if r["type"] == "robot"][-1] == 1.7e9 + 49
    assert [r["count"] for r in rows if r["type"] == "invalid"] == [1, 2, 3]
    assert fleet.invalid_total == 3 and fleet.robots["ward3/uvd-01"]["seq"] == 49
    assert len(ticks) == 1  # the stream is woken once per batch, not once per sample
    assert fleet.drain() == []


@pytest.mark.fast
def test_snapshot_and_pending_updates_split_at_one_instant() -> None:
    fleet = Fleet()
    key = "uvd/ward3/uvd-01/status"
    fleet.on_status(key, json.dumps(status("ward3", "uvd-01", 1, 1.0)).encode())
    snap, before = fleet.snapshot_drain()
    assert [json.loads(r)["robot"]["seq"] for r in before] == [1]
    assert snap["robots"][0]["points_done"] == 1
    fleet.on_status(key, json.dumps(status("ward3", "uvd-01", 2, 2.0)).encode())
    assert [json.loads(r)["robot"]["seq"] for r in fleet.drain()] == [2]


@pytest.mark.fast
def test_only_a_status_sample_row_carries_a_seq() -> None:
    """A liveliness change re-sends the robot's row; it carries no sample, so no seq (a
    reader that counts deliveries by seq must not see the last sample again)."""
    fleet = Fleet()
    key = "uvd/sim/sim-0000/status"
    fleet.on_status(key, json.dumps(status("sim", "sim-0000", 120, 1.0)).encode())
    fleet.on_alive("uvd/sim/sim-0000/alive", False)
    fleet.on_alive("uvd/sim/sim-0000/alive", True)
    rows = [json.loads(r) for r in fleet.drain()]
    robots = [r["robot"] for r in rows if r["type"] == "robot"]
    assert [(r["online"], r["seq"], r["sent"]) for r in robots] == [
        (True, 120, 1.0),
        (False, None, None),
        (True, None, None),
    ]
    assert [r["event"]["kind"] for r in rows if r["type"] == "log"] == ["offline", "online"]


@pytest.mark.fast
@pytest.mark.parametrize(
    "odd",
    [
        {},
        {"run_id": 'a "quoted"\\ run\n', "prompt": "Désinfecter le lit \u2603 \x00"},
        {"progress": 1, "points_done": 0, "sent": 17, "last_seen": 1.5e-7},
        {"progress": math.nan, "sent": math.inf, "last_seen": -math.inf},
        {"faults": ["estop", 'odd "kind"', "é"], "online": False, "lamp": False},
        {"seq": 2**40, "invalid": 3, "state": "ABORTED", "sent": 1.7e9 + 0.123456789},
    ],
)
def test_sample_row_is_json_dumps_value(odd: dict[str, Any]) -> None:
    e = {
        "site": "ward-3",
        "robot": "uvd_01",
        "online": True,
        "state": "EXECUTE",
        "run_id": "r1",
        "prompt": "disinfect the bed rail",
        "progress": 0.25,
        "points_done": 100,
        "points_total": 400,
        "lamp": True,
        "faults": [],
        "last_seen": 1.7e9,
        "seq": 7,
        "sent": 1.7e9 - 0.01,
        "invalid": 0,
    } | odd
    want = json.dumps({"type": "robot", "robot": public(e) | {"seq": e["seq"], "sent": e["sent"]}})
    got = sample_row(e)
    assert got.isascii()
    a, b = json.loads(got), json.loads(want)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # NaN == NaN here
    assert list(a["robot"]) == list(b["robot"])


@pytest.mark.fast
def test_a_browser_that_reads_too_slowly_is_sent_to_the_end_of_its_stream() -> None:
    """Every open stream gets each event; one whose backlog reaches LISTENER_BACKLOG (a
    frozen tab) is emptied and ended (``None``), leaving the set, so the dashboard's memory
    stays bounded; its EventSource reconnects to a fresh snapshot. The others go on."""
    import asyncio

    from app.fleet.dashboard import LISTENER_BACKLOG, Listeners

    async def go() -> None:
        ls = Listeners()
        slow, quick = ls.open(), ls.open()
        for i in range(LISTENER_BACKLOG + 3):
            ls.send(f"data: {i}\n\n")
            assert quick.get_nowait() == f"data: {i}\n\n"  # read as it comes
        assert slow not in ls.queues and quick in ls.queues
        assert slow.qsize() == 1 and slow.get_nowait() is None
        ls.send("data: after\n\n")
        assert slow.empty() and quick.get_nowait() == "data: after\n\n"
        ls.close(quick)
        assert not ls.queues

    asyncio.run(go())
