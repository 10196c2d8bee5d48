"""The robot's side of fleet operations: three Zenoh queryables next to its status.

- ``uvd/<site>/<robot>/jobs``: the run history, from the job records (:mod:`app.jobs`):
  JSON ``{"schema": "uvd.jobs/1", "jobs": [...]}``, newest first;
- ``uvd/<site>/<robot>/report/<run id>[/<file>]``: the run folder's ``report.html`` (or
  ``run.json``), for a run id that the job records know (never a path from the query);
- ``uvd/<site>/<robot>/control/abort``: ends the current run ABORTED by the same path as
  SIGINT (lamp off, read back). Who may send it is the router's access control (only the
  dashboard's certificate may query ``control/**``, see :mod:`app.fleet.certs`); the robot
  answers ``{"accepted": true, ...}``. There is no remote start, on purpose: a run starts
  at the robot, where someone can see that the room is empty.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

JOBS_SCHEMA = "uvd.jobs/1"
REPORT_FILES = {"report.html": "text/html", "run.json": "application/json"}
#: the most records one ``jobs`` reply carries
JOBS_LIMIT = 100
#: at the end of a watched run, the longest wait for the dashboard to fetch the report (s)
LINGER_S = 2.0


def _reply(query: Any, body: str | bytes, encoding: str = "application/json") -> None:
    import zenoh

    try:
        query.reply(query.key_expr, body, encoding=zenoh.Encoding(encoding))
    except Exception as e:  # any Zenoh failure: a query is not safety-critical
        log.debug("query %s not answered: %s", query.key_expr, e)


def _reply_err(query: Any, why: str) -> None:
    try:
        query.reply_err(json.dumps({"error": why}))
    except Exception as e:  # any Zenoh failure: a query is not safety-critical
        log.debug("query %s not answered: %s", query.key_expr, e)


class FleetQueryables:
    """Declares the three queryables on an open Zenoh session; :meth:`close` undeclares."""

    def __init__(
        self,
        session: Any,
        prefix: str,
        jobs_path: Path,
        on_abort: Callable[[str], None] | None,
        run_id: Callable[[], str] = lambda: "",
    ):
        self.prefix = prefix
        self.jobs_path = jobs_path
        self.on_abort = on_abort
        self.run_id = run_id
        self.aborts = 0
        self._served: set[str] = set()  # run ids whose report.html a query has fetched
        self._served_now = threading.Condition()
        self._decl = [
            session.declare_queryable(f"{prefix}/jobs", self._on_jobs),
            session.declare_queryable(f"{prefix}/report/**", self._on_report),
            session.declare_queryable(f"{prefix}/control/abort", self._on_abort),
        ]

    def _records(self) -> list[dict[str, Any]]:
        from app.jobs import JobStore

        if not self.jobs_path.exists():
            return []
        return JobStore(self.jobs_path).list(JOBS_LIMIT)

    def _on_jobs(self, query: Any) -> None:
        try:
            rows = self._records()
        except Exception as e:  # a locked or broken file: said in the reply, run goes on
            _reply_err(query, f"job records unreadable: {e}")
            return
        _reply(query, json.dumps({"schema": JOBS_SCHEMA, "jobs": rows}))

    def _on_report(self, query: Any) -> None:
        rest = str(query.key_expr)[len(self.prefix) + len("/report/") :].split("/")
        run_id, name = rest[0], (rest[1] if len(rest) > 1 else "report.html")
        if len(rest) > 2 or name not in REPORT_FILES:
            _reply_err(query, f"no such report file {name!r}; one of {sorted(REPORT_FILES)}")
            return
        try:
            known = {r["run_id"]: r["run_dir"] for r in self._records()}
        except Exception as e:  # as in _on_jobs
            _reply_err(query, f"job records unreadable: {e}")
            return
        if run_id not in known:
            _reply_err(query, f"no run {run_id!r} in this robot's job records")
            return
        path = Path(known[run_id]) / name
        try:
            data = path.read_bytes()
        except OSError:
            _reply_err(query, f"run {run_id}: {name} not written (yet)")
            return
        _reply(query, data, REPORT_FILES[name])
        if name == "report.html":
            with self._served_now:
                self._served.add(run_id)
                self._served_now.notify_all()

    def linger(self, status_pub: Any, max_s: float = LINGER_S) -> None:
        """At the run's end, while a dashboard subscribes to this robot's status: wait (at
        most ``max_s``) until it has fetched the run's report, which lives on the robot and
        could not be fetched once this process is gone. The lamp is already off."""
        run_id = self.run_id()
        try:
            watched = bool(status_pub.matching_status.matching)
        except Exception:  # any Zenoh failure: no one to wait for
            watched = False
        if not run_id or not watched:
            return
        with self._served_now:
            self._served_now.wait_for(lambda: run_id in self._served, timeout=max_s)

    def _on_abort(self, query: Any) -> None:
        self.aborts += 1
        who = "a remote operator"
        try:
            if query.payload is not None:
                who = json.loads(query.payload.to_string()).get("by", who)
        except (ValueError, AttributeError, UnicodeDecodeError):
            pass
        run_id = self.run_id()
        if self.on_abort is None:
            _reply(query, json.dumps({"accepted": False, "run_id": run_id, "why": "no run"}))
            return
        log.warning("remote abort requested by %s", who)
        self.on_abort(f"aborted remotely by {who} (Zenoh control/abort)")
        _reply(query, json.dumps({"accepted": True, "run_id": run_id}))

    def close(self) -> None:
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # any Zenoh failure on close: the session is going away
                pass
        self._decl = []


def remote_abort(stop: Any, why: str) -> None:
    """A remote abort takes the SIGINT path: the run's :class:`app.lifecycle.StopSignals`
    gets the reason and then the signal itself, so the state machine aborts at its next
    tick (or start-up stops at its next step), lamp off and read back, exit 4. Where the
    handlers are not installed (``run`` driven from a thread), the stop is asked directly."""
    if stop.reason is None:
        stop.reason = why
    handler = signal.getsignal(signal.SIGINT)
    if getattr(handler, "__self__", None) is stop:
        os.kill(os.getpid(), signal.SIGINT)
    elif stop.on_stop is not None:
        stop.on_stop(why)
