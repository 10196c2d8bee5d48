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
"""

from __future__ import annotations

import datetime as dt
import json
import os
import secrets
import time
from pathlib import Path
from typing import Any

from uvd.errors import ConfigError, UvdError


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


class RunDir:
    def __init__(self, path: Path):
        self.path = path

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
        atomic_write(self.path / name, json.dumps(data, indent=2) + "\n")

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
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        with open(self.path / "log.txt", "a") as f:
            f.write(f"{stamp} {line}\n")
