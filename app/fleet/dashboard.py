"""``uvd dashboard``: the operations desk's web page, fed by Zenoh (an ASGI app under uvicorn).

- It subscribes to ``uvd/*/*/status`` and ``uvd/*/*/events`` and to the robots' liveliness
  tokens (``uvd/*/*/alive``, with history: robots already running are seen at once); any
  publisher of schema-valid status (``app/schemas/status.schema.json``) is a robot. A
  sample that is not JSON, fails the schema, or names another robot than its key is counted
  per key and shown as such; it changes no robot.
- Late joiners: when a robot's token appears, its ``run`` queryable is asked for the run's
  summary (the prompt, and the state before the next status sample).
- ``GET /`` the page (one HTML file, no build step); ``GET /events`` Server-Sent Events,
  each a JSON list of updates, sent as soon as the Zenoh sample arrives;
  ``GET /api/robots``; ``GET /api/robots/<site>/<robot>/jobs`` (the robot's ``jobs``
  queryable); ``GET /robots/<site>/<robot>/runs/<run id>/report`` (fetched from the robot
  through Zenoh: the files live on the robot); ``POST /api/robots/<site>/<robot>/abort``
  with ``Authorization: Bearer <token>`` (``status.dashboard_token_file``): a Zenoh query
  on ``control/abort``. A wrong or missing token is refused (401) and logged; with no token
  configured, abort is off (403). Nothing starts a run from here.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import re
import threading
import time
from collections import deque
from importlib import resources
from pathlib import Path
from typing import Any

from app.status import SCHEMA_PATH, zenoh_config
from uvd.errors import ConfigError

log = logging.getLogger("uvd.dashboard")

NAME = re.compile(r"^[A-Za-z0-9_-]+$")
RUN_ID = re.compile(r"^[A-Za-z0-9_.-]+$")
FINAL = {"DONE", "FAULT", "ABORTED"}
ACTIVE = {"CONNECT", "HOME", "CAPTURE", "PERCEIVE", "SELECT", "PLAN", "EXECUTE", "VERIFY"}
LOG_LEN = 200
QUERY_TIMEOUT_S = 5.0
# The event stream sends at most one event per FLUSH_S: each event carries every update
# since the last (nothing coalesced or dropped), so 200 robots at 20 Hz cost 50 events a
# second, not 4,000 (one write, one loop wake-up each); an update waits at most FLUSH_S.
FLUSH_S = 0.02
#: Events a browser's stream may have waiting (about 5 s of them at the flush rate). A
#: browser that reads slower (a frozen tab, a stalled link) is sent to the end of its stream
#: instead of the dashboard's memory growing: its EventSource reconnects and starts again
#: from a fresh snapshot, so it misses nothing it would have shown.
LISTENER_BACKLOG = 256


class Listeners:
    """The open event streams' queues; ``send`` puts one event in each. A full queue is
    emptied and given ``None`` (its stream ends: :data:`LISTENER_BACKLOG`) and leaves the
    set."""

    def __init__(self) -> None:
        self.queues: set[asyncio.Queue[str | None]] = set()

    def open(self) -> asyncio.Queue[str | None]:
        q: asyncio.Queue[str | None] = asyncio.Queue(LISTENER_BACKLOG)
        self.queues.add(q)
        return q

    def close(self, q: asyncio.Queue[str | None]) -> None:
        self.queues.discard(q)

    def send(self, ev: str) -> None:
        for q in list(self.queues):
            try:
                q.put_nowait(ev)
            except asyncio.QueueFull:
                self.queues.discard(q)
                while not q.empty():
                    q.get_nowait()
                q.put_nowait(None)


STATES = frozenset(
    ("IDLE", "CONNECT", "HOME", "CAPTURE", "PERCEIVE", "SELECT", "PLAN", "EXECUTE", "VERIFY")
    + ("DONE", "FAULT", "ABORTED")
)
STATUS_KEYS = frozenset(
    ("schema", "site", "robot", "state", "run_id", "mode", "progress", "points_done")
    + ("points_total", "lamp", "q", "tcp_pose", "faults", "time", "version", "seq")
)


def _number(x: Any) -> bool:
    return type(x) is float or type(x) is int  # not bool (JSON true is not a number)


def _count(x: Any) -> bool:
    return type(x) is int and x >= 0


def _six(x: Any) -> bool:
    return x is None or (type(x) is list and len(x) == 6 and all(map(_number, x)))


def status_fast_ok(m: Any) -> bool:
    """True only for a valid ``uvd.status/1`` message of the usual shape (the schema's
    ``$defs/status``, checked by hand: about a third of the compiled validator's time, which
    was a quarter of the dashboard's per-sample work at 4,000 samples a second). False means
    "not shown valid here": the compiled validator then decides and names the problem, so
    this check may be stricter than the schema (an integer written 3.0, a NaN progress),
    never looser (tests/fleet/test_dashboard_fast.py holds it to jsonschema)."""
    if type(m) is not dict or m.keys() != STATUS_KEYS:
        return False
    p = m["progress"]
    if not (
        m["schema"] == "uvd.status/1"
        and type(m["site"]) is str
        and type(m["robot"]) is str
        and type(m["run_id"]) is str
        and type(m["version"]) is str
        and type(m["state"]) is str
        and m["state"] in STATES
        and (m["mode"] == "dry" or m["mode"] == "real")
        and _number(p)
        and 0 <= p <= 1
        and _count(m["points_done"])
        and _count(m["points_total"])
        and _count(m["seq"])
        and type(m["lamp"]) is bool
        and _number(m["time"])
        and _six(m["q"])
        and _six(m["tcp_pose"])
        and type(m["faults"]) is list
    ):
        return False
    for f in m["faults"]:
        if not (
            type(f) is dict
            and type(f.get("kind")) is str
            and type(f.get("detail")) is str
            and type(f.get("state")) is str
            and f["state"] in STATES
            and _number(f.get("time"))
            and ("t_reached_s" not in f or f["t_reached_s"] is None or _number(f["t_reached_s"]))
        ):
            return False
    return True


def schema_problem(msg: Any, fast: Any, full: Any) -> str | None:
    """None when ``msg`` is valid (``fast`` says so, or the compiled ``full`` finds nothing),
    else the compiled validator's message."""
    import fastjsonschema

    if fast is not None and fast(msg):
        return None
    try:
        full(msg)
    except fastjsonschema.JsonSchemaException as err:
        return str(getattr(err, "message", err))
    return None


def _validators() -> tuple[Any, Any]:
    """Compiled validators of the status and event messages (fastjsonschema: ~20 us a
    sample, so 200 robots at 20 Hz cost under a tenth of a core)."""
    import fastjsonschema

    s = json.loads(SCHEMA_PATH.read_text())

    def one(name: str) -> Any:
        sub = {"$schema": "http://json-schema.org/draft-07/schema#", **s["$defs"][name]}
        return fastjsonschema.compile({**sub, "$defs": s["$defs"]})

    return one("status"), one("event")


def parse_key(key: str) -> tuple[str, str] | None:
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != "uvd" or not (NAME.match(parts[1]) and NAME.match(parts[2])):
        return None
    return parts[1], parts[2]


class Fleet:
    """Robots, the event log and bad-sample counts; thread-safe (Zenoh calls in from its own
    threads). :meth:`drain` hands the pending updates to the event stream."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.robots: dict[str, dict[str, Any]] = {}
        self.log: deque[dict[str, Any]] = deque(maxlen=LOG_LEN)
        self.invalid: dict[str, int] = {}
        self.invalid_total = 0
        self._last_invalid_log: dict[str, float] = {}
        self._pending: list[str] = []  # the stream's updates, each JSON-encoded once
        self.notify: Any = None  # called (from any thread) when _pending becomes non-empty
        self.check_status, self.check_event = _validators()
        self.on_new_robot: Any = None
        self._asked: dict[str, str] = {}  # robot -> the run id whose summary was asked for
        self._kept: dict[str, str] = {}  # robot -> the ended run whose report was fetched
        self.on_final: Any = None

    def _entry(self, site: str, robot: str) -> dict[str, Any]:
        k = f"{site}/{robot}"
        e = self.robots.get(k)
        if e is None:
            e = self.robots[k] = {
                "site": site,
                "robot": robot,
                "online": False,
                "state": None,
                "run_id": "",
                "prompt": "",
                "progress": 0.0,
                "points_done": 0,
                "points_total": 0,
                "lamp": False,
                "faults": [],
                "last_seen": None,
                "seq": None,
                "sent": None,
                "invalid": 0,
            }
        return e

    def _push(self, item: dict[str, Any]) -> None:
        self._push_text(json.dumps(item))  # once, whatever the number of listeners

    def _push_text(self, text: str) -> None:
        first = not self._pending
        self._pending.append(text)
        if first and self.notify is not None:
            self.notify()

    def _push_robot(self, e: dict[str, Any], sample: bool = False) -> None:
        """A robot's row for the stream: ``/api/robots``' keys, and on a row that a status
        sample made, that sample's ``seq`` and send ``time`` (``sent``), which the benchmark
        reads (null on rows a liveliness change or a run summary made: those carry no new
        sample, and a robot's last seq there once counted as a delivery seconds late)."""
        if sample:
            self._push_text(sample_row(e))
        else:
            self._push({"type": "robot", "robot": public(e) | {"seq": None, "sent": None}})

    def _log(self, kind: str, site: str, robot: str, detail: str, t: float | None = None) -> None:
        ev = {
            "kind": kind,
            "site": site,
            "robot": robot,
            "detail": detail,
            "time": t or time.time(),
        }
        self.log.append(ev)
        self._push({"type": "log", "event": ev})

    def _bad(self, key: str, why: str) -> None:
        now = time.time()
        self.invalid[key] = self.invalid.get(key, 0) + 1
        self.invalid_total += 1
        sr = parse_key(key)
        if sr is not None and f"{sr[0]}/{sr[1]}" in self.robots:
            self.robots[f"{sr[0]}/{sr[1]}"]["invalid"] += 1
        self._push(
            {"type": "invalid", "key": key, "count": self.invalid[key], "total": self.invalid_total}
        )
        if now - self._last_invalid_log.get(key, 0.0) >= 1.0:  # at most one line a second
            self._last_invalid_log[key] = now
            site, robot = sr if sr else ("?", "?")
            self._log("invalid", site, robot, f"{key}: {why} ({self.invalid[key]} so far)", now)

    @staticmethod
    def _decode(payload: bytes) -> Any:
        return json.loads(payload.decode("utf-8"))

    def on_status(self, key: str, payload: bytes) -> None:
        with self.lock:
            sr = parse_key(key)
            if sr is None:
                self._bad(key, "not a uvd/<site>/<robot>/status key")
                return
            try:
                msg = self._decode(payload)
            except (ValueError, UnicodeDecodeError):
                self._bad(key, "not JSON")
                return
            # (apart: fastjsonschema's error is a ValueError, once reported as "not JSON")
            why = schema_problem(msg, status_fast_ok, self.check_status)
            if why is not None:
                self._bad(key, f"schema: {why}")
                return
            if (msg["site"], msg["robot"]) != sr:
                self._bad(key, f"names {msg['site']}/{msg['robot']}, not its key's robot")
                return
            e = self._entry(*sr)
            k = f"{sr[0]}/{sr[1]}"
            # a new run: its summary (the prompt) from the robot's ``run`` queryable
            new = bool(msg["run_id"]) and self._asked.get(k) != msg["run_id"]
            if new:
                self._asked[k] = msg["run_id"]
            faults = [f["kind"] for f in msg["faults"]]
            e.update(
                online=True if e["online"] or e["last_seen"] is None else e["online"],
                state=msg["state"],
                run_id=msg["run_id"],
                progress=msg["progress"],
                points_done=msg["points_done"],
                points_total=msg["points_total"],
                lamp=msg["lamp"],
                faults=faults,
                last_seen=time.time(),
                seq=msg["seq"],
                sent=msg["time"],
            )
            final = msg["state"] in FINAL and self._kept.get(k) != msg["run_id"]
            if final:
                self._kept[k] = msg["run_id"]
            self._push_robot(e, sample=True)
        if new and self.on_new_robot is not None:
            self.on_new_robot(*sr)
        if final and self.on_final is not None:
            self.on_final(sr[0], sr[1], msg["run_id"])

    def on_event(self, key: str, payload: bytes) -> None:
        with self.lock:
            sr = parse_key(key)
            try:
                msg = self._decode(payload)
            except (ValueError, UnicodeDecodeError):
                self._bad(key, "not JSON")
                return
            why = schema_problem(msg, None, self.check_event)
            if why is not None:
                self._bad(key, f"schema: {why}")
                return
            if sr is None or (msg["site"], msg["robot"]) != sr:
                self._bad(key, "names another robot than its key")
                return
            detail = msg["detail"]
            if msg["kind"] == "transition":
                detail = f"{msg.get('from', '?')} -> {msg.get('to', '?')}: {detail}"
            elif msg["kind"] == "fault":
                detail = f"{msg.get('fault', '?')}: {detail}"
            self._log(msg["kind"], sr[0], sr[1], detail, msg["time"])

    def on_alive(self, key: str, alive: bool) -> None:
        sr = parse_key(key)
        if sr is None:
            return
        with self.lock:
            e = self._entry(*sr)
            if e["online"] == alive:
                return
            e["online"] = alive
            if alive:
                e["last_seen"] = time.time()
            self._log(
                "online" if alive else "offline",
                sr[0],
                sr[1],
                "liveliness token " + ("declared" if alive else "gone"),
            )
            self._push_robot(e)
        if alive and self.on_new_robot is not None:
            self.on_new_robot(*sr)

    def on_run(self, site: str, robot: str, summary: dict[str, Any]) -> None:
        with self.lock:
            e = self._entry(site, robot)
            if not isinstance(summary, dict) or not summary.get("prompt"):
                self._asked.pop(f"{site}/{robot}", None)  # not there yet: ask again
                return
            e["prompt"] = str(summary.get("prompt", e["prompt"]))
            if e["state"] is None and "state" in summary:
                e.update(
                    state=summary["state"],
                    run_id=summary.get("run_id", ""),
                    points_done=summary.get("points_done", 0),
                    points_total=summary.get("points_planned", 0),
                )
            self._push_robot(e)

    def note(self, kind: str, site: str, robot: str, detail: str) -> None:
        with self.lock:
            self._log(kind, site, robot, detail)

    def drain(self) -> list[str]:
        with self.lock:
            out, self._pending = self._pending, []
        return out

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return self._snapshot()

    def snapshot_drain(self) -> tuple[dict[str, Any], list[str]]:
        """The snapshot and the pending updates, at one instant: the updates go to the
        listeners already there, the snapshot to a new one, which then gets every later
        update (none lost between the two, none twice)."""
        with self.lock:
            out, self._pending = self._pending, []
            return self._snapshot(), out

    def _snapshot(self) -> dict[str, Any]:
        robots = [public(e) for e in self.robots.values()]
        return {
            "robots": sorted(robots, key=lambda r: (r["site"], r["robot"])),
            "log": list(self.log),
            "invalid": dict(self.invalid),
            "invalid_total": self.invalid_total,
        }


_esc = json.encoder.encode_basestring_ascii  # json.dumps' own string encoder
_INF = float("inf")


def _num(x: Any) -> str:
    """``json.dumps``' text for an int or a float."""
    if type(x) is int:
        return int.__repr__(x)
    if x != x:
        return "NaN"
    if x == _INF or x == -_INF:
        return "Infinity" if x > 0 else "-Infinity"
    return float.__repr__(x)


def sample_row(e: dict[str, Any]) -> str:
    """The stream's row for a robot after a status sample, as JSON text: what ``json.dumps``
    gives for ``{"type": "robot", "robot": public(e) | {"seq", "sent"}}`` (the same value),
    written directly (a third of the time, which was a third of the per-sample work).
    Only for an entry that a schema-valid sample set: its fields have the schema's types."""
    return (
        f'{{"type":"robot","robot":{{"site":{_esc(e["site"])},"robot":{_esc(e["robot"])},'
        f'"online":{"true" if e["online"] else "false"},"state":{_esc(e["state"])},'
        f'"run_id":{_esc(e["run_id"])},"prompt":{_esc(e["prompt"])},'
        f'"progress":{_num(e["progress"])},"points_done":{_num(e["points_done"])},'
        f'"points_total":{_num(e["points_total"])},"lamp":{"true" if e["lamp"] else "false"},'
        f'"faults":[{",".join(map(_esc, e["faults"]))}],"last_seen":{_num(e["last_seen"])},'
        f'"invalid":{_num(e["invalid"])},"seq":{_num(e["seq"])},"sent":{_num(e["sent"])}}}}}'
    )


def public(e: dict[str, Any]) -> dict[str, Any]:
    """The ``/api/robots`` row."""
    keys = (
        "site",
        "robot",
        "online",
        "state",
        "run_id",
        "prompt",
        "progress",
        "points_done",
        "points_total",
        "lamp",
        "faults",
        "last_seen",
        "invalid",
    )
    return {k: e[k] for k in keys}


class Hub:
    """The Zenoh side of the dashboard: the session, the subscribers, the queries."""

    def __init__(self, session: Any, fleet: Fleet):
        import zenoh

        self.session, self.fleet = session, fleet
        self._asking: set[str] = set()
        fleet.on_new_robot = self._ask_run
        fleet.on_final = self._keep
        self._cache: dict[str, bytes] = {}
        self._cache_lock = threading.Lock()
        self._subs = [
            session.declare_subscriber(
                "uvd/*/*/status", lambda s: fleet.on_status(str(s.key_expr), s.payload.to_bytes())
            ),
            session.declare_subscriber(
                "uvd/*/*/events", lambda s: fleet.on_event(str(s.key_expr), s.payload.to_bytes())
            ),
            session.liveliness().declare_subscriber(
                "uvd/*/*/alive",
                lambda s: fleet.on_alive(str(s.key_expr), s.kind == zenoh.SampleKind.PUT),
                history=True,
            ),
        ]

    def _ask_run(self, site: str, robot: str) -> None:
        k = f"{site}/{robot}"
        if k in self._asking:
            return
        self._asking.add(k)

        def ask() -> None:
            try:
                ok, body = self.get(f"uvd/{site}/{robot}/run", 2.0)
                if ok:
                    self.fleet.on_run(site, robot, json.loads(body))
            except (ValueError, UnicodeDecodeError):
                pass
            finally:
                self._asking.discard(k)

        threading.Thread(target=ask, daemon=True, name=f"run-{k}").start()

    def _keep(self, site: str, robot: str, run_id: str) -> None:
        """A run ended: its history and report are fetched while the robot's process is
        still up (it exits soon after writing the report), and kept for when it is gone."""

        def keep() -> None:
            pre = f"uvd/{site}/{robot}"
            end = time.time() + 60.0
            while time.time() < end:
                self.cached_get(f"{pre}/jobs", 1.0)
                if self.cached_get(f"{pre}/report/{run_id}", 1.0)[0]:
                    return
                with self.fleet.lock:
                    if not self.fleet.robots[f"{site}/{robot}"]["online"]:
                        return
                time.sleep(0.1)

        threading.Thread(target=keep, daemon=True, name=f"keep-{site}/{robot}").start()

    def cached_get(self, key: str, timeout: float = QUERY_TIMEOUT_S) -> tuple[bool, bytes]:
        """:meth:`get`, kept: a robot that is off (between runs, its process is gone)
        is answered from the last reply it gave (history and reports do not change)."""
        ok, body = self.get(key, timeout)
        with self._cache_lock:
            if ok:
                self._cache[key] = body
                while len(self._cache) > 500:
                    self._cache.pop(next(iter(self._cache)))
            elif key in self._cache:
                return True, self._cache[key]
        return ok, body

    def get(
        self, key: str, timeout: float = QUERY_TIMEOUT_S, payload: str | None = None
    ) -> tuple[bool, bytes]:
        """The first reply to a query: (ok, body); (False, b"") when nobody answered."""
        kw: dict[str, Any] = {"timeout": timeout}
        if payload is not None:
            kw["payload"] = payload
        for r in self.session.get(key, **kw):
            if r.ok is not None:
                return True, r.ok.payload.to_bytes()
            return False, r.err.payload.to_bytes()
        return False, b""

    def close(self) -> None:
        self.session.close()


def read_token(path: str | None, resolve: Any = None) -> str | None:
    if not path:
        return None
    p = resolve(path) if resolve else Path(path)
    try:
        tok = p.read_text().strip()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: status.dashboard_token_file: cannot be read ({e})") from None
    if len(tok) < 16:
        raise ConfigError(f"{p}: status.dashboard_token_file: the token is under 16 characters")
    return tok


def page() -> str:
    return resources.files("app.fleet").joinpath("dashboard.html").read_text()


def build_app(hub: Hub, fleet: Fleet, token: str | None) -> Any:
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
    from starlette.routing import Route

    listeners = Listeners()
    state: dict[str, Any] = {"last": 0.0}

    def send(items: list[str]) -> None:
        if items:
            listeners.send(f"data: [{','.join(items)}]\n\n")  # one event, the same for all

    def flush() -> None:
        state["last"] = time.monotonic()
        send(fleet.drain())

    def schedule() -> None:  # on the loop: the next flush, FLUSH_S after the last one
        wait = state["last"] + FLUSH_S - time.monotonic()
        if wait <= 0:
            flush()
        else:
            state["loop"].call_later(wait, flush)

    def notify() -> None:  # from a Zenoh thread: the first update since the last flush
        loop = state.get("loop")
        if loop is not None:
            loop.call_soon_threadsafe(schedule)

    async def index(_r: Request) -> Response:
        return HTMLResponse(page(), headers={"Cache-Control": "no-store"})

    async def events(request: Request) -> Response:
        async def stream() -> Any:
            snap, before = fleet.snapshot_drain()  # on the loop, as flush(): no await between
            send(before)
            q = listeners.open()
            try:
                yield f"event: snapshot\ndata: {json.dumps(snap)}\n\n"
                while True:
                    try:
                        ev = await asyncio.wait_for(q.get(), 15.0)
                    except TimeoutError:
                        yield ": keep-alive\n\n"
                        continue
                    if ev is None:  # too far behind: the browser reconnects (a new snapshot)
                        return
                    yield ev
            finally:
                listeners.close(q)

        return StreamingResponse(
            stream(),
            media_type="text/event-stream",
            headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        )

    async def robots(_r: Request) -> Response:
        snap = fleet.snapshot()
        return JSONResponse({"robots": snap["robots"], "invalid_total": snap["invalid_total"]})

    def names(r: Request) -> tuple[str, str] | None:
        site, robot = r.path_params["site"], r.path_params["robot"]
        return (site, robot) if NAME.match(site) and NAME.match(robot) else None

    async def jobs(r: Request) -> Response:
        sr = names(r)
        if sr is None:
            return JSONResponse({"error": "site and robot: letters, digits, - and _"}, 400)
        ok, body = await run_in_threadpool(hub.cached_get, f"uvd/{sr[0]}/{sr[1]}/jobs")
        if not ok:
            return JSONResponse(
                {
                    "error": f"{sr[0]}/{sr[1]} did not answer",
                    "detail": body.decode(errors="replace"),
                },
                504 if not body else 502,
            )
        return Response(body, media_type="application/json")

    async def report(r: Request) -> Response:
        sr, run_id = names(r), r.path_params["run_id"]
        name = r.path_params.get("name", "report.html")
        if sr is None or not RUN_ID.match(run_id) or name not in ("report.html", "run.json"):
            return JSONResponse({"error": "bad site, robot, run id or file name"}, 400)
        key = f"uvd/{sr[0]}/{sr[1]}/report/{run_id}" + ("" if name == "report.html" else f"/{name}")
        ok, body = await run_in_threadpool(hub.cached_get, key)
        if not ok:
            why = body.decode(errors="replace") or "the robot did not answer (offline?)"
            return JSONResponse({"error": why}, 404 if body else 504)
        media = "text/html" if name == "report.html" else "application/json"
        return Response(body, media_type=media)

    async def abort(r: Request) -> Response:
        sr = names(r)
        who = r.client.host if r.client else "?"
        if sr is None:
            return JSONResponse({"error": "site and robot: letters, digits, - and _"}, 400)
        if token is None:
            return JSONResponse(
                {"error": "abort is off: no status.dashboard_token_file configured"}, 403
            )
        got = r.headers.get("authorization", "")
        if not (
            got.startswith("Bearer ") and hmac.compare_digest(got[7:].encode(), token.encode())
        ):
            log.warning("abort of %s/%s refused: wrong or missing token (from %s)", *sr, who)
            fleet.note("refused", sr[0], sr[1], f"abort refused: wrong or missing token ({who})")
            return JSONResponse(
                {"error": "wrong or missing bearer token"},
                401,
                headers={"WWW-Authenticate": "Bearer"},
            )
        fleet.note("abort", sr[0], sr[1], f"abort sent by the operator ({who})")
        ok, body = await run_in_threadpool(
            hub.get,
            f"uvd/{sr[0]}/{sr[1]}/control/abort",
            QUERY_TIMEOUT_S,
            json.dumps({"by": f"dashboard operator at {who}"}),
        )
        if not ok:
            fleet.note("abort", sr[0], sr[1], "abort not answered by the robot")
            return JSONResponse({"error": "the robot did not answer the abort"}, 504)
        return Response(body, media_type="application/json")

    async def startup() -> None:
        state["loop"] = asyncio.get_running_loop()
        fleet.notify = notify
        flush()

    routes = [
        Route("/", index),
        Route("/events", events),
        Route("/api/robots", robots),
        Route("/api/robots/{site}/{robot}/jobs", jobs),
        Route("/api/robots/{site}/{robot}/abort", abort, methods=["POST"]),
        Route("/robots/{site}/{robot}/runs/{run_id}/report", report),
        Route("/robots/{site}/{robot}/runs/{run_id}/{name}", report),
    ]
    from contextlib import asynccontextmanager

    @asynccontextmanager
    async def lifespan(_app: Any) -> Any:
        await startup()
        yield

    return Starlette(routes=routes, lifespan=lifespan)


def parse_listen(listen: str) -> tuple[str, int]:
    host, sep, port = listen.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--listen {listen!r}: HOST:PORT, e.g. 127.0.0.1:8080")
    return host.strip("[]"), int(port)


def serve(listen: str, connect: list[str], config_path: str | None) -> int:
    import uvicorn
    import zenoh

    from app.config import load_config, resolve_path
    from app.fleet.router import check_endpoint

    host, port = parse_listen(listen)
    for ep in connect:
        check_endpoint(ep, "--connect")
    cfg = load_config(config_path)
    zc = cfg.status.zenoh
    if connect:
        zc = zc.model_copy(
            update={"mode": "client", "connect": tuple(connect), "multicast_scouting": False}
        )
    token = read_token(cfg.status.dashboard_token_file, resolve_path)
    try:
        session = zenoh.open(zenoh_config(zc, resolve_path))
    except ConfigError:
        raise
    except Exception as e:  # broad on purpose: zenoh raises its own error types
        raise ConfigError(f"status.zenoh: the Zenoh session could not be opened ({e})") from None
    fleet = Fleet()
    hub = Hub(session, fleet)
    try:
        app = build_app(hub, fleet, token)
        print(
            f"uvd dashboard: http://{host}:{port}/ (abort {'on' if token else 'off'})", flush=True
        )
        server = uvicorn.Server(
            uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="on")
        )
        server.run()
        if not server.started:
            raise ConfigError(f"--listen {listen}: cannot listen there (in use, or not local)")
    finally:
        hub.close()
    return 0
