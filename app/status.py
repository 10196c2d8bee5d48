"""Status of a robot on Zenoh, for fleet monitoring. Not safety-critical.

Key expressions (``site`` and ``robot`` from config ``run.site`` / ``run.robot_name``):

- ``uvd/<site>/<robot>/status``: JSON on every transition, at ``status.rate_hz`` during
  motion and at ``status.idle_rate_hz`` otherwise;
- ``uvd/<site>/<robot>/events``: JSON per transition, fault and warning;
- ``uvd/<site>/<robot>/alive``: a liveliness token while the program runs;
- ``uvd/<site>/<robot>/run``: a queryable answering the current run's summary.

The messages are described by ``app/schemas/status.schema.json``. If the session cannot
be opened the run goes on with a warning, unless ``status.required`` is true.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.run_config import StatusConfig, ZenohConfig
from uvd.errors import ConfigError

log = logging.getLogger(__name__)

SCHEMA_PATH = Path(__file__).with_name("schemas") / "status.schema.json"
STATUS_SCHEMA, EVENT_SCHEMA, RUN_SCHEMA = "uvd.status/1", "uvd.event/1", "uvd.run/1"


def key_prefix(site: str, robot: str) -> str:
    return f"uvd/{site}/{robot}"


def zenoh_config(zc: ZenohConfig, resolve: Callable[[str], Path] | None = None) -> Any:
    """A ``zenoh.Config``: Zenoh's peer defaults, or the JSON5 file, with our keys over it."""
    import zenoh

    if zc.config_file:
        path = resolve(zc.config_file) if resolve else Path(zc.config_file)
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as e:  # broad on purpose: zenoh raises its own error type
            raise ConfigError(
                f"{path}: status.zenoh.config_file: not a readable Zenoh config ({e})"
            ) from None
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(zc.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(zc.multicast_scouting))
    if zc.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(zc.connect)))
    if zc.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(zc.listen)))
    return conf


class StatusBus:
    """Publishes status and events; answers run-summary queries. ``enabled`` is False (and
    every call a no-op) when status is off or its session could not be opened.

    A context manager: ``with StatusBus(...) as bus:`` closes the session (and with it
    Zenoh's threads, which would otherwise keep the process alive) on every path out.
    """

    def __init__(
        self, cfg: StatusConfig, site: str, robot: str, resolve: Callable[[str], Path] | None = None
    ):
        self.prefix = key_prefix(site, robot)
        self.enabled = False
        self.warning: str | None = None
        self._summary: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._session: Any = None
        if not cfg.enabled:
            return
        try:
            import zenoh

            self._session = zenoh.open(zenoh_config(cfg.zenoh, resolve))
            self._status = self._session.declare_publisher(f"{self.prefix}/status")
            self._events = self._session.declare_publisher(f"{self.prefix}/events")
            self._token = self._session.liveliness().declare_token(f"{self.prefix}/alive")
            self._queryable = self._session.declare_queryable(f"{self.prefix}/run", self._on_query)
            self.enabled = True
        except ConfigError:
            raise
        except Exception as e:  # any Zenoh failure: status is not safety-critical
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            msg = f"status on Zenoh is off: the session could not be opened ({why})"
            if cfg.required:
                raise ConfigError(f"status.required is true but {msg}") from None
            self.warning = msg
            log.warning(msg)
            self.close()

    def _on_query(self, query: Any) -> None:
        with self._lock:
            body = json.dumps(self._summary)
        try:
            query.reply(query.key_expr, body)
        except Exception as e:  # any Zenoh failure: a query is not safety-critical
            log.debug("run query not answered: %s", e)

    def _put(self, pub: Any, msg: dict[str, Any]) -> None:
        if not self.enabled:
            return
        try:
            pub.put(json.dumps(msg))
        except Exception as e:  # any Zenoh failure: a lost network must not stop a run
            log.debug("status not sent: %s", e)

    def status(self, msg: dict[str, Any]) -> None:
        if self.enabled:
            self._put(self._status, msg)

    def event(self, msg: dict[str, Any]) -> None:
        if self.enabled:
            self._put(self._events, msg)

    def set_summary(self, summary: dict[str, Any]) -> None:
        with self._lock:
            self._summary = summary

    def serve_fleet(self, jobs_path: Path, on_abort: Callable[[str], None] | None) -> None:
        """The fleet queryables (``jobs``, ``report/<run id>``, ``control/abort``):
        :class:`app.fleet.robot.FleetQueryables`; undeclared with the session."""
        if not self.enabled:
            return
        from app.fleet.robot import FleetQueryables

        def run_id() -> str:
            with self._lock:
                return str(self._summary.get("run_id", ""))

        try:
            self._fleet: FleetQueryables | None = FleetQueryables(
                self._session, self.prefix, jobs_path, on_abort, run_id
            )
        except Exception as e:  # any Zenoh failure: status is not safety-critical
            log.warning("fleet queryables not declared: %s", e)

    def __enter__(self) -> StatusBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Idempotent: the second call does nothing."""
        fleet = getattr(self, "_fleet", None)
        if fleet is not None and self._session is not None:  # the report fetched first
            self._fleet = None
            fleet.linger(self._status)
        s, self._session, self.enabled = self._session, None, False
        if s is not None:
            try:
                s.close()
            except Exception:  # any Zenoh failure on close: the session is gone either way
                pass
