from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from app.config import DEFAULT_CONFIG, load_config
from uvd.errors import ConfigError

pytestmark = pytest.mark.fast


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_defaults_are_the_papers_numbers() -> None:
    m = load_config().perception.masks
    assert (m.target_box_threshold, m.target_erode_px, m.inverse_erode_px) == (0.35, 10, 20)
    assert (m.fine_prompt, m.fine_box_threshold, m.fine_max_area_px) == (
        "string. accessories",
        0.2,
        20000,
    )


def test_overlay_changes_only_given_keys(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "perception:\n  masks:\n    target_erode_px: 4\n"))
    assert cfg.perception.masks.target_erode_px == 4
    assert cfg.perception.masks.inverse_erode_px == 20


def test_a_mount_as_16_numbers_row_major_or_4_rows(tmp_path: Path) -> None:
    flat = (
        "planning:\n  T_flange_camera: [0, -1, 0, 0.01, 1, 0, 0, -0.08,"
        " 0, 0, 1, 0.03, 0, 0, 0, 1]\n"
    )
    cfg = load_config(write(tmp_path, flat))
    assert cfg.planning.T_flange_camera[1] == (1.0, 0.0, 0.0, -0.08)
    rows = (
        "planning:\n  T_flange_camera: [[0, -1, 0, 0.01], [1, 0, 0, -0.08],"
        " [0, 0, 1, 0.03], [0, 0, 0, 1]]\n"
    )
    assert (
        load_config(write(tmp_path, rows)).planning.T_flange_camera == cfg.planning.T_flange_camera
    )
    with pytest.raises(ConfigError, match="T_flange_camera"):
        load_config(write(tmp_path, "planning:\n  T_flange_camera: [1, 0, 0, 0, 0, 1, 0, 0]\n"))


def test_config_is_frozen() -> None:
    import pydantic

    cfg = load_config()
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        cfg.perception.masks.target_erode_px = 3  # type: ignore[misc]  # the frozen field
    assert cfg.perception.masks.target_erode_px == 10


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "perception:\n  masks:\n    erode: 3\n",
            ["c.yaml", "perception.masks.erode", "unknown key", "target_erode_px"],
        ),
        (
            "perception:\n  masks:\n    target_erode_px: ten\n",
            ["c.yaml", "perception.masks.target_erode_px", "integer"],
        ),
        (
            "perception:\n  masks:\n    target_box_threshold: 1.5\n",
            ["c.yaml", "target_box_threshold", "<= 1"],
        ),
        (
            "perception:\n  detector:\n    backend: yolo\n",
            ["c.yaml", "perception.detector.backend", "geometric", "grounding-dino"],
        ),
        ("perception: [1, 2\n", ["c.yaml", "YAML syntax error", "line"]),
        ("- 1\n- 2\n", ["c.yaml", "mapping"]),
        ("camera:\n  T_base_camera: [[1, 0], [0, 1]]\n", ["c.yaml", "camera.T_base_camera", "4x4"]),
    ],
)
def test_bad_configs_name_file_key_and_what_is_allowed(
    tmp_path: Path, text: str, expected: list[str]
) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(write(tmp_path, text))
    msg = str(e.value)
    assert "\n" not in msg
    for part in expected:
        assert part in msg, (part, msg)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "nope.yaml")


def test_default_file_lists_every_key() -> None:
    """Every key of the schema appears in config/default.yaml, so the file documents them."""
    import pydantic
    import yaml

    from app.config import UvdConfig

    data = yaml.safe_load(DEFAULT_CONFIG.read_text())

    walked = []

    def walk(model: type[pydantic.BaseModel], d: dict, path: str) -> None:
        walked.append(path)
        for name, field in model.model_fields.items():
            assert name in d, f"{path}{name} missing from default.yaml"
            ann = field.annotation
            if isinstance(ann, type) and issubclass(ann, pydantic.BaseModel):
                walk(ann, d[name], f"{path}{name}.")

    walk(UvdConfig, data, "")
    # the walk went into the nested sections (perception.masks, planning, run.capture, ...)
    assert {"perception.", "perception.masks.", "run.capture."} <= set(walked), walked


@pytest.mark.slow  # uvd in a subprocess
def test_cli_bad_config_exits_2_with_one_line(tmp_path: Path) -> None:
    p = write(tmp_path, "perception:\n  masks:\n    bogus: 1\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "perceive",
            "x.pcd",
            "--prompt",
            "t",
            "--out",
            str(tmp_path / "o"),
            "--config",
            str(p),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert "perception.masks.bogus" in r.stderr
