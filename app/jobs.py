"""Job records in SQLite (``<runs_dir>/jobs.sqlite``), one row per run, listed by ``uvd jobs``.

Each record names the process that runs it (``pid`` and the process's start time, so a pid
reused by another program is not mistaken for it). A record still RUNNING whose process is
gone (killed with SIGKILL, a power cut) is marked INTERRUPTED, with its run folder's
``run.json``, at the next ``uvd run`` and by ``uvd jobs``: :meth:`JobStore.mark_interrupted`.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError
from uvd.procs import pid_alive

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
    "pid",
    "pid_start",
    "reason",
)

#: The outcome of a record found RUNNING with no live process behind it.
INTERRUPTED = "INTERRUPTED"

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
  attempts integer not null default 1,
  pid integer,
  pid_start integer,
  reason text
)
"""
#: Columns added after the first release: added to an older file when it is opened.
_ADDED = {"pid": "integer", "pid_start": "integer", "reason": "text"}


def process_start(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (Linux), None if there is none."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat.rsplit(")", 1)[1].split()[19])  # field 22, after the command name
    except (IndexError, ValueError):
        return None


def process_alive(pid: int | None, start: int | None) -> bool:
    """Whether the process that wrote a record still runs (same pid, same start time)."""
    if pid is None:
        return False
    if Path("/proc/self/stat").exists():
        now = process_start(pid)
        return now is not None and (start is None or now == start)
    return pid_alive(pid)


class JobStore:
    def __init__(self, path: Path):
        self.path = path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with self._db() as db:
                db.execute(_SCHEMA)
                have = {r[1] for r in db.execute("pragma table_info(jobs)")}
                for col, typ in _ADDED.items():
                    if col not in have:
                        db.execute(f"alter table jobs add column {col} {typ}")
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

    def mark_interrupted(self) -> list[str]:
        """Records RUNNING with no live process behind them become INTERRUPTED (and their
        run folder's ``run.json`` too, if it still says RUNNING); returns their run ids."""
        with self._db() as db:
            rows = db.execute(
                "select run_id, pid, pid_start, run_dir from jobs where outcome = 'RUNNING'"
            ).fetchall()
        gone = [r for r in rows if not process_alive(r[1], r[2])]
        for run_id, pid, _start, run_dir in gone:
            why = (
                f"interrupted: process {pid} ended without recording an outcome"
                if pid is not None
                else "interrupted: the process ended without recording an outcome"
            )
            with self._db() as db:
                db.execute(
                    "update jobs set outcome = ?, reason = ? where run_id = ? and outcome = ?",
                    (INTERRUPTED, why, run_id, "RUNNING"),
                )
            _mark_run_json(Path(run_dir) / "run.json", why)
        return [r[0] for r in gone]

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


def _mark_run_json(path: Path, why: str) -> None:
    """The run folder's record says INTERRUPTED too, written atomically; a folder that is
    gone or unreadable is left as it is (the job record carries the outcome)."""
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    if not isinstance(meta, dict) or meta.get("outcome") != "RUNNING":
        return
    meta.update(outcome=INTERRUPTED, reason=why)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)


def format_jobs(rows: list[dict[str, Any]]) -> str:
    head = (
        f"{'run id':<34} {'started':<19} {'min':>5} {'outcome':<8} {'points':>9} {'mode':<4} "
        "prompt / faults"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r["started"]))
        mins = f"{(r['ended'] - r['started']) / 60:.1f}" if r["ended"] else "-"
        faults = "; ".join(f.get("kind", "?") for f in r["faults"] if isinstance(f, dict))
        if r.get("reason") and r["outcome"] != "DONE":
            faults = "; ".join(x for x in (faults, r["reason"]) if x)
        lines.append(
            f"{r['run_id']:<34} {started:<19} {mins:>5} {r['outcome']:<8} "
            f"{r['points_done']:>4}/{r['points_planned']:<4} {r['mode']:<4} {r['prompt']}"
            + (f" [{faults}]" if faults else "")
        )
    return "\n".join(lines)
