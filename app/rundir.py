"""A run's folder under ``run.runs_dir``: everything written atomically (temp file, rename),
so a crash or a fault never leaves a half-written file and a run can always be resumed.

Layout::

    runs/<run id>/
      run.json        mode, prompt, config hash, inject, attempts, outcome, per-stage times
      config.yaml     the effective configuration (every key): --resume reads it back
      progress.json   trajectory time reached, cleaning points done, last joint angles
      log.txt         one line per transition, fault and warning
      capture/        the frame as captured (color.png, depth.png, intrinsics.json)
      perception/     overlay.png, masks, clouds, cleaning_points.csv, summary.json
      plan/           plan.json, plan.png, trajectory.npz (per attempt: plan-2/, ...)
      report.html     self-contained (images inlined)

While the machine ticks, the writes it asks for (progress.json each second in EXECUTE, a
transition's progress.json and log line, views.json, the selection's cleaning_points.csv) go
to one writer thread (:class:`BackgroundWrites`), in the order they were asked for: a write
that waits on a busy disk (53 ms was measured beside a test suite) then waits in that thread,
not in the tick. A progress.json asked for while the previous one is still queued replaces
it (the latest wins). The queue is flushed before the run's closing files are written; a
process killed outright loses at most what was still queued (a second of progress at most:
progress.json is written each second anyway). A write that fails is raised, as
:class:`RunFolderError`, at the tick's next write (once: the fault path's own writes go on).
"""

from __future__ import annotations

import datetime as dt
import json
import os
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError, UvdError


class RunFolderError(UvdError):
    """The run folder could not be written (the disk is full or gone): the run stops safely
    (FAULT ``run-folder``), since a run that cannot keep its progress cannot be resumed."""

    kind = "run-folder"


def new_run_id(robot: str) -> str:
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-{robot}-{secrets.token_hex(2)}"


def atomic_write(path: Path, data: str | bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if isinstance(data, str):
        tmp.write_text(data)
    else:
        tmp.write_bytes(data)
    tmp.replace(path)


class BackgroundWrites:
    """One thread that does a run folder's writes in the order they are submitted. A
    submission with a ``key`` (a file name) replaces the last queued one when that has the
    same key and has not started: the latest wins, and nothing is reordered."""

    def __init__(self, name: str = "uvd-run-folder"):
        self._queue: deque[tuple[str | None, Callable[[], None]]] = deque()
        self._cond = threading.Condition()
        self._busy = False
        self._closed = False
        self.error: str | None = None  # the first failed write, one line
        self.error_raised = False  # raised once (at the next write), then kept for the stop
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[[], None], key: str | None = None) -> None:
        with self._cond:
            if self._closed:
                raise RuntimeError("the run folder's writer is closed")
            if key is not None and self._queue and self._queue[-1][0] == key:
                self._queue[-1] = (key, fn)
            else:
                self._queue.append((key, fn))
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closed:
                    self._cond.wait()
                if not self._queue:  # closed and drained
                    return
                _key, fn = self._queue.popleft()
                self._busy = True
            try:
                fn()
            except OSError as e:
                if self.error is None:
                    where = e.filename if e.filename else "the run folder"
                    self.error = f"{where}: cannot write the run folder ({e.strerror or e})"
            except Exception as e:  # broad on purpose: the thread must go on with the rest
                if self.error is None:
                    self.error = f"run folder write failed: {type(e).__name__}: {e}"
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()

    def flush(self, timeout: float = 30.0) -> bool:
        """Wait until every submitted write is done; False when ``timeout`` passed first."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._queue or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout: float = 30.0) -> bool:
        """Flush, then end the thread. Returns whether everything was written in time."""
        ok = self.flush(timeout)
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(max(0.0, timeout) if ok else 0.0)
        return ok


class RunDir:
    def __init__(self, path: Path):
        self.path = path
        self._bg: BackgroundWrites | None = None

    def start_background(self) -> None:
        """From now until :meth:`stop_background`, writes go to a writer thread."""
        if self._bg is None:
            self._bg = BackgroundWrites()

    def stop_background(self, timeout: float = 30.0) -> str | None:
        """Every queued write done, the thread ended: later writes are direct again.
        Returns the first write that failed (one line), or None."""
        bg, self._bg = self._bg, None
        if bg is None:
            return None
        if not bg.close(timeout):
            return f"{self.path}: run folder writes still waiting after {timeout:.0f} s"
        return bg.error

    def _later(self, fn: Callable[[], None], key: str | None = None) -> bool:
        """Queue ``fn`` when the writer runs; False when writes are direct. An earlier
        write's failure is raised here once (the machine's FAULT ``run-folder``); the fault
        path's own writes after it are queued as usual and cannot raise it again."""
        bg = self._bg
        if bg is None:
            return False
        if bg.error is not None and not bg.error_raised:
            bg.error_raised = True
            raise RunFolderError(bg.error)
        bg.submit(fn, key)
        return True

    @classmethod
    def create(cls, parent: Path, run_id: str) -> RunDir:
        try:
            parent.mkdir(parents=True, exist_ok=True)
            d = parent / run_id
            d.mkdir()
        except OSError as e:
            raise ConfigError(
                f"{parent}: run.runs_dir: cannot create a run folder there ({e.strerror})"
            ) from None
        return cls(d)

    @classmethod
    def open_existing(cls, path: Path) -> RunDir:
        if not (path / "run.json").is_file() or not (path / "config.yaml").is_file():
            raise ConfigError(
                f"{path}: --resume takes a run folder written by 'uvd run' "
                "(run.json and config.yaml missing)"
            )
        return cls(path)

    @property
    def run_id(self) -> str:
        return self.path.name

    def sub(self, name: str) -> Path:
        p = self.path / name
        p.mkdir(exist_ok=True)
        return p

    def write_json(self, name: str, data: Any) -> None:
        text = json.dumps(data, indent=2) + "\n"  # now: ``data`` may change after the call
        self.write_text(name, text)

    def write_text(self, name: str, text: str) -> None:
        """``name`` (relative to the run folder) written atomically; through the writer
        thread while it runs (a later write of the same file still queued replaces it)."""
        path = self.path / name
        if not self._later(lambda: atomic_write(path, text), key=name):
            atomic_write(path, text)

    def read_json(self, name: str) -> dict[str, Any]:
        p = self.path / name
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{p}: missing from the run folder") from None
        except (OSError, ValueError) as e:
            raise UvdError(f"{p}: unreadable ({e})") from None
        if not isinstance(data, dict):
            raise UvdError(f"{p}: unreadable (not a JSON object)")
        return data

    def log(self, line: str) -> None:
        text = f"{time.strftime('%Y-%m-%d %H:%M:%S')} {line}\n"  # stamped when it happened
        path = self.path / "log.txt"

        def append() -> None:
            with open(path, "a") as f:
                f.write(text)

        bg = self._bg
        if bg is not None:  # never raises: a fault's own log line must not stop its path
            try:
                bg.submit(append)
                return
            except RuntimeError:
                pass
        append()
