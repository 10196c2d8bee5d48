"""A small Zenoh client for tests/fleet/test_netns.py, run inside a network namespace.

``robot CONFIG ENDPOINT SITE ROBOT ABORTS_FILE``: a robot's status (schema-valid, 20 Hz),
its liveliness token and a ``control/abort`` queryable that appends each query to
ABORTS_FILE. ``forge CONFIG ENDPOINT SITE ROBOT``: publishes status with state FAULT under
SITE/ROBOT's keys (with another robot's certificate), then asks that robot's abort
queryable; prints ``abort replies: N``; keeps forging until SIGTERM.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time

import zenoh

from app.fleet.sim import status


def session(config: str, endpoint: str) -> zenoh.Session:
    conf = zenoh.Config.from_file(config)
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def main(argv: list[str]) -> int:
    mode, config, endpoint, site, robot = argv[:5]
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())
    z = session(config, endpoint)
    keep = []
    pre = f"uvd/{site}/{robot}"
    if mode == "robot":
        aborts = argv[5]

        def on_abort(q: zenoh.Query) -> None:
            with open(aborts, "a") as f:
                f.write(f"{q.key_expr}\n")
            q.reply(q.key_expr, json.dumps({"accepted": True}))

        keep += [
            z.declare_queryable(f"{pre}/control/abort", on_abort),
            z.liveliness().declare_token(f"{pre}/alive"),
        ]
    pub = z.declare_publisher(f"{pre}/status")
    print(f"ns_robot {mode} {pre}: up", flush=True)
    seq, asked = 0, False
    while not done.is_set():
        msg = status(site, robot, seq, time.time())
        if mode == "forge":
            msg["state"] = "FAULT"
            if seq == 20 and not asked:
                replies = list(z.get(f"{pre}/control/abort", timeout=3.0))
                print(f"abort replies: {len(replies)}", flush=True)
                asked = True
        pub.put(json.dumps(msg))
        seq += 1
        done.wait(0.05)
    del keep
    z.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
