"""``uvd monitor``: every robot seen on Zenoh, live (state, progress, lamp, last seen, faults).

Robots are found by their liveliness tokens (``uvd/<site>/<robot>/alive``) and status
messages; a robot is marked offline as soon as its token goes away (a process that dies
takes its token with it when its Zenoh session closes).
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

from app.config import UvdConfig, resolve_path
from app.status import zenoh_config
from uvd.errors import ConfigError


class Fleet:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.robots: dict[str, dict[str, Any]] = {}

    def _entry(self, key: str) -> dict[str, Any]:
        parts = key.split("/")
        site, robot = (parts[1], parts[2]) if len(parts) >= 3 else ("?", key)
        return self.robots.setdefault(
            f"{site}/{robot}",
            {
                "site": site,
                "robot": robot,
                "online": True,
                "state": "-",
                "run_id": "",
                "progress": 0.0,
                "points_done": 0,
                "points_total": 0,
                "lamp": False,
                "last_seen": 0.0,
                "faults": [],
                "offline_since": None,
            },
        )

    def on_status(self, sample: Any) -> None:
        try:
            msg = json.loads(sample.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            return
        with self.lock:
            e = self._entry(str(sample.key_expr))
            e.update(
                state=msg.get("state", "?"),
                run_id=msg.get("run_id", ""),
                progress=float(msg.get("progress", 0.0)),
                points_done=msg.get("points_done", 0),
                points_total=msg.get("points_total", 0),
                lamp=bool(msg.get("lamp")),
                last_seen=time.time(),
                faults=[f.get("kind", "?") for f in msg.get("faults", [])],
            )

    def on_live(self, sample: Any) -> None:
        import zenoh

        with self.lock:
            e = self._entry(str(sample.key_expr))
            if sample.kind == zenoh.SampleKind.DELETE:
                e.update(online=False, offline_since=time.time())
            else:
                e.update(
                    online=True, offline_since=None, last_seen=max(e["last_seen"], time.time())
                )

    def snapshot(self) -> list[dict[str, Any]]:
        now = time.time()
        with self.lock:
            rows = [dict(v) for v in self.robots.values()]
        for r in rows:
            r["last_seen_s_ago"] = round(now - r["last_seen"], 2) if r["last_seen"] else None
            del r["last_seen"]
        return sorted(rows, key=lambda r: (r["site"], r["robot"]))


def table(rows: list[dict[str, Any]]) -> Any:
    from rich.table import Table

    t = Table(title=f"uvd fleet ({sum(r['online'] for r in rows)} online of {len(rows)})")
    for c in (
        "site",
        "robot",
        "online",
        "state",
        "progress",
        "points",
        "lamp",
        "last seen",
        "faults",
        "run",
    ):
        t.add_column(c)
    for r in rows:
        seen = "-" if r["last_seen_s_ago"] is None else f"{r['last_seen_s_ago']:.1f} s ago"
        t.add_row(
            r["site"],
            r["robot"],
            "yes" if r["online"] else "[red]OFFLINE[/red]",
            r["state"],
            f"{100 * r['progress']:.0f}%",
            f"{r['points_done']}/{r['points_total']}",
            "[magenta]ON[/magenta]" if r["lamp"] else "off",
            seen,
            ", ".join(r["faults"]) or "-",
            r["run_id"],
        )
    return t


def monitor(cfg: UvdConfig, site: str | None, once: bool, as_json: bool, wait_s: float) -> int:
    import zenoh

    if site is not None and not site.replace("-", "").replace("_", "").isalnum():
        raise ConfigError(f"--site {site!r}: letters, digits, - and _ only")
    if as_json and not once:
        raise ConfigError("--json needs --once")
    try:
        session = zenoh.open(zenoh_config(cfg.status.zenoh, resolve_path))
    except ConfigError:
        raise
    except Exception as e:  # broad on purpose: zenoh raises its own error types
        raise ConfigError(f"status.zenoh: the Zenoh session could not be opened ({e})") from None
    fleet = Fleet()
    s = site or "*"
    subs = [
        session.declare_subscriber(f"uvd/{s}/*/status", fleet.on_status),
        session.liveliness().declare_subscriber(f"uvd/{s}/*/alive", fleet.on_live, history=True),
    ]
    try:
        if once:
            time.sleep(max(0.1, wait_s))
            rows = fleet.snapshot()
            if as_json:
                print(json.dumps({"robots": rows}))
            else:
                from rich.console import Console

                Console().print(table(rows))
            return 0
        from rich.live import Live

        try:
            with Live(table(fleet.snapshot()), refresh_per_second=4) as live:
                while True:
                    time.sleep(0.25)
                    live.update(table(fleet.snapshot()))
        except KeyboardInterrupt:
            return 0
    finally:
        for x in subs:
            try:
                x.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stub: no return type
            except Exception:  # a subscriber already gone: undeclare the others still
                pass
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stub: no return type
