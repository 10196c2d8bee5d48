"""The fleet across network namespaces (root, ``ip netns``): the router and the dashboard in
one namespace, a robot in each of two others, joined only by veth pairs with addresses in
10.231.<x>.0/24 that exist only inside these namespaces (nothing reaches outside); multicast
off, mutual TLS and access control on. The test makes its own namespaces and removes every
one (and so its veths) in a ``finally``, also on failure."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.fleet.conftest import TOKEN, Procs, dashboard_yaml, make_certs

ROOT = Path(__file__).resolve().parents[2]
A, B = ("nsa", "sim-0000"), ("nsb", "sim-0000")


def need_root_netns() -> None:
    """Fails (never skips) when the test cannot make namespaces."""
    if shutil.which("ip") is None:
        pytest.fail("ip not found: the namespace test needs iproute2 (make test installs it)")
    if os.geteuid() != 0:
        pytest.fail("the namespace test must run as root (it makes network namespaces)")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise AssertionError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


def ns_http(ns: str, url: str, method: str = "GET", token: str | None = None) -> tuple[int, str]:
    """An HTTP request from inside ``ns`` (the dashboard listens on that namespace's
    loopback)."""
    code = (
        "import sys, urllib.request, urllib.error\n"
        "h = {'Authorization': 'Bearer ' + sys.argv[3]} if sys.argv[3] else {}\n"
        "req = urllib.request.Request(sys.argv[1], method=sys.argv[2], headers=h)\n"
        "try:\n"
        "    r = urllib.request.urlopen(req, timeout=10)\n"
        "    print(r.status); print(r.read().decode())\n"
        "except urllib.error.HTTPError as e:\n"
        "    print(e.code); print(e.read().decode())\n"
        "except OSError as e:\n"
        "    print(0); print(e)\n"
    )
    r = subprocess.run(
        ["ip", "netns", "exec", ns, sys.executable, "-c", code, url, method, token or ""],
        capture_output=True,
        text=True,
        timeout=30,
    )
    status, _, body = r.stdout.partition("\n")
    return int(status or 0), body


def until(what: str, fn, timeout: float, step: float = 0.2):
    end = time.time() + timeout
    while time.time() < end:
        if v := fn():
            return v
        time.sleep(step)
    raise AssertionError(f"not within {timeout} s: {what}")


@pytest.mark.slow
def test_fleet_across_namespaces(tmp_path: Path, procs: Procs) -> None:
    need_root_netns()
    pid = os.getpid()
    x = 20 + pid % 200
    net = f"10.231.{x}"
    r, a, b = (f"uvdt-{pid}-{s}" for s in ("r", "a", "b"))
    made: list[str] = []
    try:
        for ns in (r, a, b):
            ip("netns", "add", ns)
            made.append(ns)
        # router side .1/25 to A (.2), .129/25 to B (.130): two veth pairs, no bridge
        for peer, (mine, theirs) in ((a, (1, 2)), (b, (129, 130))):
            s = peer[-1]
            ip("link", "add", f"r{s}{pid}", "netns", r, "type", "veth",
               "peer", "name", f"{s}r{pid}", "netns", peer)  # fmt: skip
            ip("-n", r, "addr", "add", f"{net}.{mine}/25", "dev", f"r{s}{pid}")
            ip("-n", peer, "addr", "add", f"{net}.{theirs}/25", "dev", f"{s}r{pid}")
            ip("-n", r, "link", "set", f"r{s}{pid}", "up")
            ip("-n", peer, "link", "set", f"{s}r{pid}", "up")
        for ns in (r, a, b):
            ip("-n", ns, "link", "set", "lo", "up")
        ep_a, ep_b = f"tls/{net}.1:7447", f"tls/{net}.129:7447"
        certs = make_certs(
            tmp_path / "certs", f"{A[0]}/{A[1]},{B[0]}/{B[1]}", ep_a, f"{net}.1,{net}.129"
        )
        inns = {n: ("ip", "netns", "exec", n) for n in (r, a, b)}
        procs.start("router", "router", "--listen", ep_a, "--listen", ep_b,
                    "--config", str(certs / "router.json5"), prefix=inns[r])  # fmt: skip
        procs.wait_log("router", "access control on")
        dash = dashboard_yaml(tmp_path, ep_a, certs)
        procs.start("dashboard", "dashboard", "--listen", "127.0.0.1:8080",
                    "--config", str(dash), prefix=inns[r])  # fmt: skip
        procs.wait_log("dashboard", "uvd dashboard: http")
        base = "http://127.0.0.1:8080"
        aborts = tmp_path / "aborts-a.txt"
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}

        def helper(name: str, ns: str, *args: str) -> None:
            log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115  # closed with the process
            p = subprocess.Popen(
                [*inns[ns], sys.executable, "-m", "tests.fleet.ns_robot", *args],
                stdout=log, stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env,
                start_new_session=True,
            )  # fmt: skip
            procs.procs.append((name, p))

        # robot A: status, token and an abort queryable, in namespace A
        helper("a", a, "robot", str(certs / f"robot.{A[0]}.{A[1]}.json5"), ep_a, *A, str(aborts))
        # robot B: uvd fleet-sim with B's certificate, in namespace B
        procs.start("b", "fleet-sim", "1", "--site", B[0], "--connect", ep_b,
                    "--zenoh-config", str(certs / f"robot.{B[0]}.{B[1]}.json5"),
                    prefix=inns[b])  # fmt: skip

        def robots() -> dict[str, dict]:
            code, body = ns_http(r, f"{base}/api/robots")
            return (
                {f"{x['site']}/{x['robot']}": x for x in json.loads(body)["robots"]}
                if code == 200
                else {}
            )

        both = until(
            "both robots on /api/robots",
            lambda: (rs := robots())
            and all(
                rs.get("/".join(w), {}).get("online") and rs["/".join(w)]["state"] for w in (A, B)
            )
            and rs,
            60,
        )
        assert both["/".join(A)]["state"] == "EXECUTE" and both["/".join(B)]["state"] == "EXECUTE"

        # a client in B with B's certificate forges A's status (FAULT) and asks A's abort
        helper("forge", b, "forge", str(certs / f"robot.{B[0]}.{B[1]}.json5"), ep_b, *A)
        procs.wait_log("forge", "abort replies:", 30)
        assert "abort replies: 0" in procs.log("forge"), procs.log("forge")
        time.sleep(1.5)  # forged samples keep coming meanwhile
        rs = robots()
        assert rs["/".join(A)]["state"] == "EXECUTE" and rs["/".join(A)]["faults"] == []
        assert rs["/".join(A)]["invalid"] == 0  # they never reached the dashboard at all
        assert not aborts.exists() or aborts.read_text() == "", "B's abort reached A"

        # the dashboard (its certificate, the token) may abort A, across the namespaces
        code, body = ns_http(r, f"{base}/api/robots/{A[0]}/{A[1]}/abort", "POST", TOKEN)
        assert code == 200, body
        assert json.loads(body)["accepted"] is True
        assert aborts.read_text().strip() == f"uvd/{A[0]}/{A[1]}/control/abort"
    finally:
        procs.close()
        for ns in made:
            ip("netns", "del", ns, check=False)
        left = [n for n in (r, a, b) if n in ip("netns", "list", check=False).stdout]
        assert not left, f"namespaces left behind: {left}"
