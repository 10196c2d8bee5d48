"""Schemas of the files uvd reads back from a run folder: ``run.json`` and ``progress.json``.

``uvd run --resume`` trusts nothing it reads: each file is parsed and checked against its
model here before anything starts, and a file that does not match is one line naming the
file, the field and what is allowed (:class:`~uvd.errors.ConfigError`, exit 2). The config
(``config.yaml``) is checked by :mod:`app.config`; a points CSV by
:func:`app.plan_cmd.read_points_csv`; a frame folder's ``intrinsics.json`` by
:mod:`drivers.frame_files`. Extra fields are allowed (a newer uvd may add some); those uvd
uses must be present with the right type and range.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from uvd.errors import ConfigError


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True, strict=False)


class RunRecord(_Model):
    """``run.json``: what a resume carries over."""

    run_id: str
    mode: Literal["dry", "real"]
    outcome: str
    started: float = Field(ge=0.0, allow_inf_nan=False)
    attempts: int = Field(ge=0)
    inject: list[str] = Field(default_factory=list)
    history: list[dict[str, Any]] = Field(default_factory=list)


class Progress(_Model):
    """``progress.json``: the points done and unreachable, and the last joint angles."""

    t_reached_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)
    done: list[int] = Field(default_factory=list)
    unreachable: dict[str, str] = Field(default_factory=dict)
    points: int = Field(default=0, ge=0)
    last_q: list[float] | None = None
    plan_attempts: int = Field(default=0, ge=0)
    lamp_on_s: float = Field(default=0.0, ge=0.0, allow_inf_nan=False)

    @field_validator("done")
    @classmethod
    def _done(cls, v: list[int]) -> list[int]:
        if any(i < 0 for i in v):
            raise ValueError("point indices are 0 or more")
        return v

    @field_validator("unreachable")
    @classmethod
    def _unreachable(cls, v: dict[str, str]) -> dict[str, str]:
        for k in v:
            if not k.isdigit():
                raise ValueError(f"keys are point indices (0 or more), got {k!r}")
        return v

    @field_validator("last_q")
    @classmethod
    def _last_q(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and (len(v) != 6 or not all(math.isfinite(x) for x in v)):
            raise ValueError("six finite joint angles in rad, or null")
        return v


def _one_line(path: Path, e: ValidationError) -> str:
    err = e.errors()[0]
    where = ".".join(
        str(x) if isinstance(x, int) or str(x).isidentifier() else repr(x) for x in err["loc"]
    )
    where = where or "(top level)"
    more = f" (and {len(e.errors()) - 1} more)" if len(e.errors()) > 1 else ""
    msg = " ".join(str(err["msg"]).removeprefix("Value error, ").split())
    return f"{path}: {where}: {msg}{more}"


def load_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; a missing, unreadable or non-object file is a ConfigError."""
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError:
        raise ConfigError(f"{path}: missing from the run folder") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror})") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: not valid JSON ({str(e).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def read_run_record(path: Path) -> RunRecord:
    try:
        return RunRecord.model_validate(load_json(path))
    except ValidationError as e:
        raise ConfigError(_one_line(path, e)) from None


def read_progress(path: Path) -> Progress:
    try:
        return Progress.model_validate(load_json(path))
    except ValidationError as e:
        raise ConfigError(_one_line(path, e)) from None
