"""``uvd fleet-sim N``: N light status publishers (no arm): schema-valid ``uvd.status/1``
at ``--rate`` Hz from N robot names (``sim-0000`` ...) in one process, each with its own
liveliness token, through one Zenoh session (``--connect`` a router). Each message carries
its send time and a sequence number, so the benchmark measures latency and loss."""

from __future__ import annotations

import json
import signal
import threading
import time
from typing import Any

from uvd import __version__
from uvd.errors import ConfigError

SLEEP_MIN_S = 0.001


def names(n: int) -> list[str]:
    return [f"sim-{i:04d}" for i in range(n)]


def status(site: str, robot: str, seq: int, t: float, n_points: int = 400) -> dict[str, Any]:
    done = seq % (n_points + 1)
    return {
        "schema": "uvd.status/1",
        "site": site,
        "robot": robot,
        "state": "EXECUTE",
        "run_id": f"{robot}-sim",
        "mode": "dry",
        "progress": done / n_points,
        "points_done": done,
        "points_total": n_points,
        "lamp": True,
        "q": None,
        "tcp_pose": None,
        "faults": [],
        "time": t,
        "version": __version__,
        "seq": seq,
    }


def run(
    n: int,
    rate_hz: float,
    duration_s: float | None,
    site: str,
    connect: list[str],
    config_file: str | None = None,
) -> int:
    import zenoh

    from app.fleet.router import check_endpoint, load_zenoh_file, widen_tx_queue

    if not 1 <= n <= 5000:
        raise ConfigError(f"N {n}: from 1 to 5000 publishers")
    if not 0.1 <= rate_hz <= 200.0:
        raise ConfigError(f"--rate {rate_hz:g}: from 0.1 to 200 Hz")
    for ep in connect:
        check_endpoint(ep, "--connect")
    conf = load_zenoh_file(config_file, "--zenoh-config") if config_file else zenoh.Config()
    if connect:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
    widen_tx_queue(conf)  # one session carries all N robots' status, as a router's link does
    session: Any = zenoh.open(conf)
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())
    try:
        robots = names(n)
        pubs = [session.declare_publisher(f"uvd/{site}/{r}/status") for r in robots]
        tokens = [session.liveliness().declare_token(f"uvd/{site}/{r}/alive") for r in robots]
        print(f"uvd fleet-sim: {n} publishers at {rate_hz:g} Hz", flush=True)
        period = 1.0 / rate_hz
        t0 = time.monotonic()
        seq = 0
        end = None if duration_s is None else t0 + duration_s
        while not done.is_set() and (end is None or time.monotonic() < end):
            # the N messages of one tick are spread over the period, not sent in one burst;
            # those due within SLEEP_MIN_S go together (at most one sleep a millisecond,
            # not one a message: 4,000 a second at 200 robots)
            tick = t0 + seq * period
            for i, (r, p) in enumerate(zip(robots, pubs, strict=True)):
                at = tick + period * i / n
                wait = at - time.monotonic()
                if wait > SLEEP_MIN_S:
                    time.sleep(wait)
                p.put(json.dumps(status(site, r, seq, time.time())))
            seq += 1
            lag = time.monotonic() - (t0 + seq * period)
            if lag > 1.0:  # fell behind (an overloaded machine): skip, do not burst
                t0 += lag
        print(f"uvd fleet-sim: sent {seq} rounds", flush=True)
        del tokens
    finally:
        session.close()
    return 0
