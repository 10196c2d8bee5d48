"""``uvd router``: a Zenoh router (eclipse-zenoh's session in router mode) that routes
between the robots and dashboards that connect to it as clients.

``--listen`` endpoints (``tcp/HOST:PORT``, ``tls/HOST:PORT``) add to the config file's; the
file (Zenoh JSON5, e.g. ``router.json5`` from ``uvd fleet certs``) brings TLS with client
certificates and access control. Multicast scouting is off: clients name the router.
Runs until SIGINT/SIGTERM; prints one line per listen endpoint once they are open.
"""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError

ENDPOINT_PROTOCOLS = ("tcp", "tls", "udp", "quic", "ws", "unixsock-stream")
# A link's queue of data-priority batches (64 KiB each; Zenoh's default is 2). The router's
# link to a dashboard carries every robot's status (200 robots at 20 Hz: 4,000 samples, about
# 1.2 MB a second): 2 batches hold about 0.1 s of it, and a put that finds the queue full for
# 1 ms (``congestion_control/drop/wait_before_drop``) is dropped, so a dashboard or router
# held off the CPU for a tenth of a second lost samples. 16 hold about 0.8 s. Allocated
# lazily: a quiet link does not use them. A config file's own value other than the default
# is kept.
TX_QUEUE_KEY = "transport/link/tx/queue/size/data"
TX_QUEUE_DEFAULT = 2
TX_QUEUE_DATA = 16


def widen_tx_queue(conf: Any) -> None:
    """:data:`TX_QUEUE_DATA` batches unless the config names its own queue size."""
    try:
        now = int(json.loads(conf.get_json(TX_QUEUE_KEY)))
    except Exception:  # broad on purpose: an unexpected config shape keeps Zenoh's own
        return
    if now == TX_QUEUE_DEFAULT:
        conf.insert_json5(TX_QUEUE_KEY, str(TX_QUEUE_DATA))


def check_endpoint(ep: str, flag: str) -> str:
    proto, sep, addr = ep.partition("/")
    if not sep or proto not in ENDPOINT_PROTOCOLS or not addr:
        raise ConfigError(
            f"{flag} {ep!r}: a Zenoh endpoint PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447 "
            f"(protocols: {', '.join(ENDPOINT_PROTOCOLS)})"
        )
    return ep


def load_zenoh_file(path: str, what: str) -> Any:
    import zenoh

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{what} {path}: no such file")
    try:
        return zenoh.Config.from_file(str(p))
    except Exception as e:  # broad on purpose: zenoh raises its own error type
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError(f"{what} {path}: not a valid Zenoh config ({first})") from None


def router_zenoh_config(listen: list[str], config_file: str | None) -> Any:
    import zenoh

    conf = load_zenoh_file(config_file, "--config") if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    widen_tx_queue(conf)
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


def open_router(listen: list[str], config_file: str | None) -> Any:
    import zenoh

    for ep in listen:
        check_endpoint(ep, "--listen")
    conf = router_zenoh_config(listen, config_file)
    try:
        eps = json.loads(conf.get_json("listen/endpoints"))
    except Exception:  # a config without the key
        eps = []
    if not isinstance(eps, list) or not eps:  # a dict is Zenoh's default: every interface
        raise ConfigError(
            "uvd router: name a listen endpoint (--listen, or listen/endpoints in --config)"
        )
    try:
        return zenoh.open(conf), eps
    except Exception as e:  # broad on purpose: zenoh raises its own error types
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError(
            f"uvd router: cannot listen on {', '.join(map(str, eps))} ({first})"
        ) from None


def serve(listen: list[str], config_file: str | None) -> int:
    done = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: done.set())
    session, eps = open_router(listen, config_file)
    try:
        acl = json.loads(session_config_get(config_file, "access_control/enabled") or "false")
        for ep in eps:
            print(f"uvd router: listening on {ep}", flush=True)
        print(
            f"uvd router: id {session.zid()}, access control {'on' if acl else 'off'}",
            flush=True,
        )
        done.wait()
    finally:
        session.close()
    print("uvd router: stopped", flush=True)
    return 0


def session_config_get(config_file: str | None, key: str) -> str | None:
    if not config_file:
        return None
    try:
        return str(load_zenoh_file(config_file, "--config").get_json(key))
    except ConfigError:
        raise
    except Exception:  # key absent
        return None
