"""Job records in SQLite (``<runs_dir>/jobs.sqlite``), one row per run, listed by ``uvd jobs``."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError

COLUMNS = (
    "run_id",
    "config_hash",
    "prompt",
    "mode",
    "started",
    "ended",
    "outcome",
    "points_planned",
    "points_done",
    "faults",
    "run_dir",
    "attempts",
)

_SCHEMA = """
create table if not exists jobs (
  run_id text primary key,
  config_hash text not null,
  prompt text not null,
  mode text not null,
  started real not null,
  ended real,
  outcome text not null,
  points_planned integer not null default 0,
  points_done integer not null default 0,
  faults text not null default '[]',
  run_dir text not null,
  attempts integer not null default 1
)
"""


class JobStore:
    def __init__(self, path: Path):
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with self._db() as db:
                db.execute(_SCHEMA)
        except (OSError, sqlite3.Error) as e:
            raise ConfigError(f"{path}: the job records cannot be opened ({e})") from None

    def _db(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, timeout=10.0)

    def upsert(self, **row: Any) -> None:
        row = {k: (json.dumps(v) if k == "faults" else v) for k, v in row.items()}
        keys = ", ".join(row)
        marks = ", ".join("?" for _ in row)
        update = ", ".join(f"{k} = excluded.{k}" for k in row if k != "run_id")
        with self._db() as db:
            db.execute(
                f"insert into jobs ({keys}) values ({marks}) "
                f"on conflict(run_id) do update set {update}",
                tuple(row.values()),
            )

    def list(self, limit: int = 50) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        with self._db() as db:
            rows = db.execute(
                f"select {', '.join(COLUMNS)} from jobs order by started desc limit ?", (limit,)
            ).fetchall()
        out = []
        for r in rows:
            d = dict(zip(COLUMNS, r, strict=True))
            d["faults"] = json.loads(d["faults"])
            out.append(d)
        return out


def format_jobs(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'run id':<34} {'started':<19} {'min':>5} {'outcome':<8} {'points':>9} {'mode':<4} "
        "prompt / faults"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r["started"]))
        mins = f"{(r['ended'] - r['started']) / 60:.1f}" if r["ended"] else "-"
        faults = "; ".join(f["kind"] for f in r["faults"])
        lines.append(
            f"{r['run_id']:<34} {started:<19} {mins:>5} {r['outcome']:<8} "
            f"{r['points_done']:>4}/{r['points_planned']:<4} {r['mode']:<4} {r['prompt']}"
            + (f" [{faults}]" if faults else "")
        )
    return "\n".join(lines)
