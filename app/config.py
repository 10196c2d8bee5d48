"""The configuration tree: YAML files loaded into typed, validated, frozen objects.

``config/default.yaml`` holds every key with its default; a file given with ``--config`` is
laid over it key by key, so it needs only the keys it changes. Unknown keys, wrong types,
out-of-range values and missing files are :class:`uvd.ConfigError`, whose one-line message
names the file, the key and what is allowed.

Relative paths in the config (model files, run folders) are resolved against the project
home: the folder holding ``config/`` (the repository), or ``$UVD_HOME`` when set.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator
from pydantic_core import ErrorDetails

from app.run_config import CalibrationConfig, CalibrationResult, RunConfig, SimConfig, StatusConfig
from drivers.config import RobotConfig
from perception.config import PerceptionConfig
from planning.config import PlanningConfig
from selection.config import SelectionConfig
from uvd.frozen import Frozen
from uvd.errors import ConfigError

PROJECT_HOME = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = PROJECT_HOME / "config" / "default.yaml"


def project_home() -> Path:
    env = os.environ.get("UVD_HOME")
    return Path(env).resolve() if env else PROJECT_HOME


def resolve_path(p: str) -> Path:
    """A config path: absolute as given, relative to the project home otherwise."""
    path = Path(p).expanduser()
    return path if path.is_absolute() else project_home() / path


class CameraConfig(Frozen):
    """The camera of a run, and where it is: its pose in the arm's base frame, when known."""

    source: Literal["simulated", "realsense", "file"] = "simulated"
    mount: Literal["wrist", "fixed"] = (
        "wrist"  # wrist: pose from the arm's q and planning.T_flange_camera
    )
    file: str | None = None  # source file: an organized .pcd or a frame folder
    width: int = 640
    height: int = 480
    realsense_serial: str | None = None
    realsense_filters: tuple[Literal["spatial", "temporal", "hole_filling"], ...] = ()

    T_base_camera: tuple[tuple[float, ...], ...] | None = Field(
        None,
        description=(
            "4x4 row-major transform, base <- camera; null keeps clouds in the camera frame"
        ),
    )

    @field_validator("T_base_camera")
    @classmethod
    def _transform(
        cls, v: tuple[tuple[float, ...], ...] | None
    ) -> tuple[tuple[float, ...], ...] | None:
        if v is None:
            return v
        t = np.asarray(v, dtype=np.float64)
        if t.shape != (4, 4):
            raise ValueError("must be a 4x4 matrix (4 rows of 4 numbers)")
        if not np.allclose(t[3], [0, 0, 0, 1]) or not np.allclose(
            t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6
        ):
            raise ValueError("must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        return v

    @field_validator("height")
    @classmethod
    def _size(cls, v: int, info: Any) -> int:
        if (info.data.get("width"), v) not in ((640, 480), (1280, 720)):
            raise ValueError(
                "width x height must be 640 x 480 or 1280 x 720 (the D435i's colour modes)"
            )
        return v

    def transform(self) -> np.ndarray | None:
        return None if self.T_base_camera is None else np.asarray(self.T_base_camera, np.float64)


class ReportConfig(Frozen):
    """What the run's coverage figures are measured over (``coverage.json``, report.html)."""

    #: the target's free surface is its top minus the objects' footprint dilated by this (m)
    free_margin_m: float = Field(0.01, ge=0.0, le=0.2)


class UvdConfig(Frozen):
    """The root of the configuration tree."""

    perception: PerceptionConfig = PerceptionConfig()
    selection: SelectionConfig = SelectionConfig()
    planning: PlanningConfig = PlanningConfig()
    camera: CameraConfig = CameraConfig()
    robot: RobotConfig = RobotConfig()
    run: RunConfig = RunConfig()
    status: StatusConfig = StatusConfig()
    sim: SimConfig = SimConfig()
    report: ReportConfig = ReportConfig()
    calibration: CalibrationConfig = CalibrationConfig()  # uvd calibrate (issue 18)
    calibration_result: CalibrationResult | None = None  # written by uvd calibrate


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise ConfigError(f"{path}: no such config file")
    if not path.is_file():
        raise ConfigError(f"{path}: not a file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot be read ({e})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{path}: {where}YAML syntax error ({problem})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{path}: the top level must be a mapping of sections, got {type(data).__name__}"
        )
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _has_path(data: Any, loc: tuple[int | str, ...]) -> bool:
    for part in loc:
        if isinstance(data, dict) and part in data:
            data = data[part]
        elif isinstance(data, list) and isinstance(part, int) and part < len(data):
            data = data[part]
        else:
            return False
    return True


def _model_at(model: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The config class holding the key at ``loc`` (for listing the allowed keys)."""
    cur: type[BaseModel] = model
    for part in loc[:-1]:
        if not isinstance(part, str) or part not in cur.model_fields:
            return None
        ann = cur.model_fields[part].annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            cur = ann
        else:
            return None
    return cur


def _format_error(err: ErrorDetails, root: type[BaseModel]) -> str:
    loc = tuple(err.get("loc", ()))
    key = ".".join(str(p) for p in loc) or "(top level)"
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        holder = _model_at(root, loc)
        allowed = ", ".join(holder.model_fields) if holder else "see config/default.yaml"
        return f"{key}: unknown key (allowed here: {allowed})"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(ctx.values())) if ctx else "?"
        return f"{key}: {err.get('input')!r} is out of range (allowed: {op} {bound})"
    if kind == "literal_error":
        return f"{key}: {err.get('input')!r} is not allowed (allowed: {ctx.get('expected', '?')})"
    msg = str(err.get("msg", "invalid value"))
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    got = err.get("input")
    shown = "" if isinstance(got, dict) else f" (got {got!r})"
    return f"{key}: {msg}{shown}"


def _non_finite(node: Any, where: str = "") -> tuple[str, float] | None:
    """The first NaN or infinity in a YAML tree, with its dotted key (list items by index)."""
    import math

    if isinstance(node, float) and not math.isfinite(node):
        return where or "(top level)", node
    items = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for k, v in items:
        found = _non_finite(v, f"{where}.{k}" if where else str(k))
        if found is not None:
            return found
    return None


def load_config(path: str | os.PathLike[str] | None = None) -> UvdConfig:
    """Load ``config/default.yaml`` with ``path`` laid over it."""
    default = _read_yaml(DEFAULT_CONFIG)
    user = _read_yaml(Path(path)) if path is not None else {}
    bad = _non_finite(user)
    if bad is not None:  # .nan / .inf: never a meaningful setting (null means "none")
        raise ConfigError(f"{path}: {bad[0]}: must be a finite number (got {bad[1]})")
    merged = _merge(default, user)
    try:
        return UvdConfig.model_validate_json(json.dumps(merged), strict=True)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(err.get("loc", ()))
        src = (
            Path(path) if path is not None and _has_path(user, loc[:-1] or loc) else DEFAULT_CONFIG
        )
        more = f" (+{e.error_count() - 1} more)" if e.error_count() > 1 else ""
        raise ConfigError(f"{src}: {_format_error(err, UvdConfig)}{more}") from None
    except (TypeError, ValueError) as e:
        raise ConfigError(
            f"{path or DEFAULT_CONFIG}: values must be plain YAML scalars, lists and mappings ({e})"
        ) from None


def config_hash(cfg: UvdConfig) -> str:
    """A short, stable digest of every parameter (job records tell runs of one config apart)."""
    import hashlib

    return hashlib.sha256(cfg.model_dump_json().encode()).hexdigest()[:12]


def config_as_dict(cfg: UvdConfig) -> dict[str, Any]:
    """Every parameter, for summaries and reports."""
    out: dict[str, Any] = json.loads(cfg.model_dump_json())  # a model dumps an object
    return out


def shared_frames_dir() -> Path:
    """The real RGB-D frames: ``tests/data/pcl`` in the repository (PCL's test data, BSD).

    ``$UVD_SHARED`` may point at a ``shared/`` folder holding ``data/pcl`` with the same frames
    (or more); it is an option, never a need: when unset, or when that folder lacks the frames,
    the repository's own copies are used.
    """
    env = os.environ.get("UVD_SHARED")
    if env:
        d = Path(env) / "data" / "pcl"
        if all((d / name).is_file() for name in SHARED_FRAMES):
            return d
    return project_home() / "tests" / "data" / "pcl"


#: The shared frames and the prompt each is meant for.
SHARED_FRAMES = {
    "table_scene_mug_stereo_textured.pcd": "table",
    "milk_cartoon_all_small_clorox.pcd": "floor",
}
