"""``uvd bench fleet``: N light status publishers (``uvd fleet-sim N``, 20 Hz each) through a
real ``uvd router`` on loopback to ``uvd dashboard``, read back from the dashboard's event
stream (``GET /events``, the Server-Sent Events a browser gets).

Per case: latency from the publisher's send time (the sample's ``time``, taken just before
the put) to the moment this process reads the row from the stream (one machine, one clock),
p50 / p99; samples lost, by sequence number (each robot's ``seq`` counts its rounds:
``sent`` is N x the rounds in the window, ``received`` the distinct (robot, seq) pairs seen,
each from a row that sample made: the dashboard batches the stream (an event per 20 ms at
most, every update in it, none coalesced), and a row carries a seq only when a status sample
made it, so a sample counts as delivered only when its own content reached the stream);
the router's and the dashboard's CPU (utime + stime from ``/proc/<pid>/stat`` over the
window, in % of one core). A warm-up (the first second of rounds) is left out of every
figure: the subscriptions reach the publishers through the router in that time. With TLS,
the router runs ``uvd fleet certs``' mutual TLS and access control; the one fleet-sim process
holds one certificate whose policy allows ``uvd/sim/**`` (one session publishes all N names),
so the ACL is one policy, not N.

Everything here (the bench process's reader, the publisher) shares the machine's cores with
the router and the dashboard: the figures are for the whole chain on one box.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from uvd.errors import UvdError

SITE = "sim"
SIM_NAME = "fleet-sim"
WARMUP_S = 1.0
DRAIN_S = 1.0


class BenchError(UvdError):
    """A process of the bench did not start or stopped early."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    """utime + stime of a process (all its threads), in seconds."""
    raw = Path(f"/proc/{pid}/stat").read_text()
    fields = raw[raw.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


class Proc:
    def __init__(self, tmp: Path, name: str, *args: str):
        self.name, self.log_path = name, tmp / f"{name}.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115  # closed in stop()
        self.p = subprocess.Popen(
            [sys.executable, "-m", "app", *args],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def log(self) -> str:
        return self.log_path.read_text()

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.log():
                return
            if self.p.poll() is not None:
                raise BenchError(f"{self.name} exited {self.p.returncode}: {self.log()[-600:]}")
            time.sleep(0.05)
        raise BenchError(f"{self.name}: no {text!r} within {timeout:g} s: {self.log()[-600:]}")

    def stop(self) -> None:
        if self.p.poll() is None:
            os.kill(self.p.pid, signal.SIGINT)
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                os.kill(self.p.pid, signal.SIGKILL)
                self.p.wait(10)
        self._log.close()


class Stream:
    """Reads the dashboard's ``/events`` in a thread: per (robot, seq) of ``SITE``'s robots,
    the latency in ms (first sight)."""

    def __init__(self, port: int):
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        self.conn.request("GET", "/events")
        self.sock = self.conn.sock  # kept: close() shuts it down under the reader
        self.resp = self.conn.getresponse()
        if self.resp.status != 200:
            raise BenchError(f"dashboard /events: HTTP {self.resp.status}")
        self.seen: dict[tuple[str, int], float] = {}
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.started = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True, name="sse")
        self.thread.start()
        if not self.started.wait(10):
            raise BenchError("dashboard /events: no snapshot within 10 s")

    def _read(self) -> None:
        with contextlib.suppress(OSError, ValueError, http.client.HTTPException):
            while not self.stop.is_set():
                line = self.resp.readline()
                if not line:
                    return
                if line.startswith(b"event: snapshot"):
                    self.started.set()
                if not line.startswith(b"data: ["):
                    continue
                now = time.time()
                got = []
                for item in json.loads(line[6:]):
                    if item.get("type") != "robot":
                        continue
                    r = item["robot"]
                    if r["site"] == SITE and r.get("seq") is not None:
                        got.append(((r["robot"], int(r["seq"])), (now - r["sent"]) * 1e3))
                with self.lock:
                    for k, ms in got:
                        self.seen.setdefault(k, ms)

    def close(self) -> None:
        self.stop.set()
        with contextlib.suppress(OSError):
            if self.sock is not None:
                self.sock.shutdown(socket.SHUT_RDWR)
        self.thread.join(5)  # before close(): the reader may be inside the response
        self.conn.close()


def _tls_setup(tmp: Path, ep: str) -> Path:
    """``uvd fleet certs`` for the dashboard and one sim identity; its policy widened from
    ``uvd/sim/fleet-sim/**`` to ``uvd/sim/**`` (one session publishes every name)."""
    certs = tmp / "certs"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "fleet",
            "certs",
            "--out",
            str(certs),
            "--robots",
            f"{SITE}/{SIM_NAME}",
            "--listen",
            ep,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    if r.returncode != 0:
        raise BenchError(f"uvd fleet certs: {r.stderr.strip()}")
    conf = json.loads((certs / "router.json5").read_text())
    for rule in conf["access_control"]["rules"]:
        if rule["id"] in (f"robot-in.{SITE}.{SIM_NAME}", f"robot-out.{SITE}.{SIM_NAME}"):
            rule["key_exprs"] = [f"uvd/{SITE}/**"]
    (certs / "router.json5").write_text(json.dumps(conf, indent=2))
    return certs


def _case(
    tmp: Path, ep: str, web: int, n: int, rate_hz: float, seconds: float, sim_cfg: list[str]
) -> dict[str, Any]:
    stream = Stream(web)
    sim = None
    try:
        total = WARMUP_S + seconds
        sim = Proc(
            tmp,
            f"sim-{n}",
            "fleet-sim",
            str(n),
            "--rate",
            f"{rate_hz:g}",
            "--duration",
            f"{total:g}",
            "--site",
            SITE,
            "--connect",
            ep,
            *sim_cfg,
        )
        sim.wait_for("publishers at", 60)
        return {"stream": stream, "sim": sim}
    except BaseException:
        stream.close()
        if sim is not None:
            sim.stop()
        raise


def bench_fleet(
    ns: tuple[int, ...] = (10, 50, 200),
    rate_hz: float = 20.0,
    seconds: float = 5.0,
    tls: tuple[bool, ...] = (False, True),
) -> dict[str, Any]:
    cases: list[dict[str, Any]] = []
    t_all = time.monotonic()
    for use_tls in tls:
        with tempfile.TemporaryDirectory(prefix="uvd-bench-fleet-") as d:
            tmp = Path(d)
            ep = f"{'tls' if use_tls else 'tcp'}/127.0.0.1:{_free_port()}"
            web = _free_port()
            procs: list[Proc] = []
            try:
                if use_tls:
                    certs = _tls_setup(tmp, ep)
                    router = Proc(tmp, "router", "router", "--config", str(certs / "router.json5"))
                    dyaml = tmp / "dashboard.yaml"
                    dyaml.write_text(
                        json.dumps(
                            {"status": {"zenoh": {"config_file": str(certs / "dashboard.json5")}}}
                        )
                    )
                    dash_args = ["--config", str(dyaml)]
                    sim_cfg = ["--zenoh-config", str(certs / f"robot.{SITE}.{SIM_NAME}.json5")]
                else:
                    router = Proc(tmp, "router", "router", "--listen", ep)
                    dash_args, sim_cfg = [], []
                procs.append(router)
                router.wait_for("uvd router: id", 60)
                dash = Proc(
                    tmp,
                    "dashboard",
                    "dashboard",
                    "--listen",
                    f"127.0.0.1:{web}",
                    "--connect",
                    ep,
                    *dash_args,
                )
                procs.append(dash)
                dash.wait_for("uvd dashboard: http", 60)
                _wait_http(web, dash)
                for n in ns:
                    cases.append(
                        _measure(tmp, ep, web, n, rate_hz, seconds, sim_cfg, router, dash)
                        | {"tls": use_tls}
                    )
            finally:
                for p in reversed(procs):
                    p.stop()
    return {
        "cases": cases,
        "machine": f"{os.cpu_count()} CPUs",
        "warmup_s": WARMUP_S,
        "seconds_total": round(time.monotonic() - t_all, 1),
    }


def _wait_http(port: int, dash: Proc) -> None:
    end = time.monotonic() + 30
    while time.monotonic() < end:
        try:
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            c.request("GET", "/api/robots")
            if c.getresponse().status == 200:
                c.close()
                return
        except OSError:
            time.sleep(0.1)
    raise BenchError(f"dashboard: /api/robots did not answer within 30 s: {dash.log()[-600:]}")


def _measure(
    tmp: Path,
    ep: str,
    web: int,
    n: int,
    rate_hz: float,
    seconds: float,
    sim_cfg: list[str],
    router: Proc,
    dash: Proc,
) -> dict[str, Any]:
    h = _case(tmp, ep, web, n, rate_hz, seconds, sim_cfg)
    stream, sim = h["stream"], h["sim"]
    try:
        time.sleep(WARMUP_S)  # fleet-sim's first rounds: left out (see the module's doc)
        c0 = (cpu_s(router.p.pid), cpu_s(dash.p.pid), time.monotonic())
        try:
            sim.p.wait(seconds + 60)
        except subprocess.TimeoutExpired:
            raise BenchError(f"fleet-sim {n} did not end: {sim.log()[-600:]}") from None
        c1 = (cpu_s(router.p.pid), cpu_s(dash.p.pid), time.monotonic())
        time.sleep(DRAIN_S)  # the last samples, in flight
    finally:
        stream.close()
    sim.stop()
    out = sim.log()
    if sim.p.returncode != 0 or "sent " not in out:
        raise BenchError(f"fleet-sim {n} exited {sim.p.returncode}: {out[-600:]}")
    rounds = int(out.rsplit("sent ", 1)[1].split()[0])
    first = round(WARMUP_S * rate_hz)
    with stream.lock:
        lat = [ms for (_r, seq), ms in stream.seen.items() if first <= seq < rounds]
    sent = n * max(0, rounds - first)
    wall = c1[2] - c0[2]
    return {
        "n": n,
        "rate_hz": rate_hz,
        "seconds": round((rounds - first) / rate_hz, 2),
        "sent": sent,
        "received": len(lat),
        "lost": sent - len(lat),
        "p50_ms": round(percentile(lat, 0.50), 2),
        "p99_ms": round(percentile(lat, 0.99), 2),
        "max_ms": round(max(lat), 2) if lat else float("nan"),
        "router_cpu_pct": round(100 * (c1[0] - c0[0]) / wall, 1),
        "dashboard_cpu_pct": round(100 * (c1[1] - c0[1]) / wall, 1),
    }


def print_table(res: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=(
            "fleet: uvd fleet-sim -> uvd router (loopback) -> uvd dashboard -> its event stream "
            f"({res['seconds_total']:.0f} s)"
        )
    )
    cols = (
        "link",
        "robots",
        "Hz",
        "s",
        "sent",
        "received",
        "lost",
        "p50 ms",
        "p99 ms",
        "max ms",
        "router CPU %",
        "dashboard CPU %",
    )
    for col in cols:
        t.add_column(col, justify="left" if col == "link" else "right")
    for c in res["cases"]:
        t.add_row(
            "TLS + ACL" if c["tls"] else "TCP",
            str(c["n"]),
            f"{c['rate_hz']:g}",
            f"{c['seconds']:g}",
            str(c["sent"]),
            str(c["received"]),
            str(c["lost"]),
            f"{c['p50_ms']:.1f}",
            f"{c['p99_ms']:.1f}",
            f"{c['max_ms']:.1f}",
            f"{c['router_cpu_pct']:.0f}",
            f"{c['dashboard_cpu_pct']:.0f}",
        )
    Console(width=150).print(t)
    print("goal: 200 robots at 20 Hz, p99 <= 100 ms, none lost (CPU: % of one core)")
