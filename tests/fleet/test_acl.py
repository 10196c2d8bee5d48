"""The router's access control and the dashboard's bad-input handling, on loopback: ``uvd
router`` (mutual TLS, ACL from ``uvd fleet certs``) and ``uvd dashboard`` as processes, Zenoh
clients with the robots' certificates in this process."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import pytest

from app.fleet.sim import status
from tests.fleet.conftest import TOKEN, Procs, dashboard_yaml, free_port, http, make_certs
from tests.fleet.conftest import robots_api as api

A, B = ("ward3", "uvd-01"), ("ward5", "uvd-02")


def client(certs: Path, name: str):
    import zenoh

    return zenoh.open(zenoh.Config.from_file(str(certs / f"{name}.json5")))


def until(what: str, fn, timeout: float):
    end = time.time() + timeout
    while time.time() < end:
        if v := fn():
            return v
        time.sleep(0.05)
    raise AssertionError(f"not within {timeout} s: {what}")


@pytest.mark.slow
def test_access_control_and_bad_input(tmp_path: Path, procs: Procs) -> None:
    ep = f"tls/127.0.0.1:{free_port()}"
    certs = make_certs(tmp_path / "certs", f"{A[0]}/{A[1]},{B[0]}/{B[1]}", ep)
    other = make_certs(tmp_path / "other-ca", f"{A[0]}/{A[1]}", ep)  # a CA the router lacks
    procs.start("router", "router", "--config", str(certs / "router.json5"))
    procs.wait_log("router", "access control on")
    web = free_port()
    base = f"http://127.0.0.1:{web}"
    procs.start(
        "dashboard",
        "dashboard",
        "--listen",
        f"127.0.0.1:{web}",
        "--config",
        str(dashboard_yaml(tmp_path, ep, certs)),
    )
    until("the dashboard", lambda: _answers(base), 30)
    a, b = client(certs, f"robot.{A[0]}.{A[1]}"), client(certs, f"robot.{B[0]}.{B[1]}")
    aborts: list[str] = []
    try:
        qa = a.declare_queryable(
            f"uvd/{A[0]}/{A[1]}/control/abort",
            lambda q: (aborts.append("x"), q.reply(q.key_expr, json.dumps({"accepted": True}))),
        )
        ta = a.liveliness().declare_token(f"uvd/{A[0]}/{A[1]}/alive")
        pa = a.declare_publisher(f"uvd/{A[0]}/{A[1]}/status")
        pb = b.declare_publisher(f"uvd/{B[0]}/{B[1]}/status")
        forged = b.declare_publisher(f"uvd/{A[0]}/{A[1]}/status")
        until("A online", lambda: api(base).get("/".join(A), {}).get("online"), 10)
        for seq in range(40):  # B forges A's status (state FAULT); A says EXECUTE
            forged.put(json.dumps({**status(*A, seq, time.time()), "state": "FAULT"}))
            pb.put(json.dumps(status(*B, seq, time.time())))
            pa.put(json.dumps(status(*A, seq, time.time())))
            time.sleep(0.02)
        until("B's own status", lambda: "/".join(B) in api(base), 5)
        time.sleep(0.5)
        assert api(base)["/".join(A)]["state"] == "EXECUTE"  # no forged sample got through

        # B may not abort A; the dashboard with the token may
        replies = list(b.get(f"uvd/{A[0]}/{A[1]}/control/abort", timeout=2.0))
        assert replies == [] and aborts == []
        for hdr in ({}, {"Authorization": "Bearer wrong-token"}, {"Authorization": TOKEN}):
            code, _ = http(f"{base}/api/robots/{A[0]}/{A[1]}/abort", "POST", hdr)
            assert code == 401
        assert aborts == []
        code, body = http(
            f"{base}/api/robots/{A[0]}/{A[1]}/abort", "POST", {"Authorization": f"Bearer {TOKEN}"}
        )
        assert code == 200 and json.loads(body)["accepted"] is True and aborts == ["x"]
        assert procs.log("dashboard").count("wrong or missing token") == 3  # each one logged

        # bad samples on B's own key: counted and shown, B unchanged, the page still served
        before = api(base)["/".join(B)]
        for bad in (
            b"{not json",
            json.dumps({"schema": "uvd.status/1"}).encode(),
            json.dumps({**status(*B, 99, time.time()), "progress": 7}).encode(),
        ):
            pb.put(bad)
        until("3 bad samples counted", lambda: _invalid(base) == 3, 5)
        after = api(base)["/".join(B)]
        assert after["invalid"] == 3
        keys = ("state", "progress", "points_done")
        assert {k: after[k] for k in keys} == {k: before[k] for k in keys}
        code, page = http(base + "/")
        assert code == 200 and b"EventSource" in page

        # a certificate from another CA: the router does not let it in
        failed = threading.Event()

        def intrude() -> None:
            try:
                s = client(other, f"robot.{A[0]}.{A[1]}")
            except Exception:  # zenoh's own error: no router accepted it
                failed.set()
                return
            s.close()

        t = threading.Thread(target=intrude, daemon=True)
        t.start()
        t.join(30)
        assert failed.is_set(), "a client with a certificate from another CA got in"
        del qa, ta
    finally:
        a.close()
        b.close()


def _answers(base: str) -> bool:
    try:
        return http(f"{base}/api/robots", timeout=2)[0] == 200
    except OSError:
        return False


def _invalid(base: str) -> int:
    return int(json.loads(http(f"{base}/api/robots")[1])["invalid_total"])
