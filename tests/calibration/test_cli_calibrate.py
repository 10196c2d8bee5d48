"""``uvd calibrate`` end to end on the controller simulator and the simulated camera: a dry
hand-eye calibration finds the simulator's true mount, its overlay loads as a config and
passes ``uvd calibrate check`` where the nominal mount fails it; bad input exits 2 with one
line and writes nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from app.config import load_config
from planning.handeye import mount_error

pytestmark = pytest.mark.slow

NOMINAL = np.array(
    [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, -0.085], [0.0, 0.0, 1.0, 0.03], [0.0, 0.0, 0.0, 1.0]]
)


def _off(mm: float, deg: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([1.0, 2.0, -1.0]) / np.sqrt(6.0) * np.radians(deg))[0]
    T[:3, 3] = np.array([2.0, -2.0, 1.0]) / 3.0 * mm * 1e-3
    return T


TRUE = NOMINAL @ _off(3.0, 1.5)


def uvd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=600
    )


def _config(tmp_path: Path, name: str, extra: dict[str, object] | None = None) -> Path:
    cfg: dict[str, object] = {"sim": {"T_flange_camera_true": TRUE.tolist()}, **(extra or {})}
    p = tmp_path / name
    p.write_text(yaml.safe_dump(cfg))
    return p


def test_a_dry_calibration_finds_the_true_mount_and_its_overlay_passes_the_check(
    tmp_path: Path,
) -> None:
    out = tmp_path / "cal"
    r = uvd(
        "calibrate", "hand-eye", "--dry-run", "--config", str(_config(tmp_path, "c.yaml")),
        "--out", str(out), "--views", "10",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == str(out / "calibration.yaml")
    overlay = load_config(out / "calibration.yaml")  # the overlay is a config
    X = np.asarray(overlay.planning.T_flange_camera)
    mm, deg = mount_error(X, TRUE)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    res = overlay.calibration_result
    assert res is not None and res.dry_run and res.views_used >= 8
    assert set(res.methods) == {"tsai", "park", "horaud", "andreff", "daniilidis"}
    report = (out / "report.html").read_text()
    assert "daniilidis" in report and "views/view_01.jpg" in report
    assert len(list((out / "views").glob("view_*.jpg"))) == 10
    assert not list(tmp_path.glob(".cal.partial-*"))  # staged, then moved into place

    # the check: the calibrated mount (the overlay plus the simulator's true mount) passes,
    # the nominal one (1.5 degrees off the truth) fails with exit 3
    both = yaml.safe_load((out / "calibration.yaml").read_text())
    both["sim"] = {"T_flange_camera_true": TRUE.tolist()}
    calibrated = tmp_path / "calibrated.yaml"
    calibrated.write_text(yaml.safe_dump(both))
    ok = uvd("calibrate", "check", "--dry-run", "--config", str(calibrated), "--quiet")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "within calibration.check_max_mm" in ok.stdout
    bad = uvd("calibrate", "check", "--dry-run", "--config", str(_config(tmp_path, "n.yaml")))
    assert bad.returncode == 3, bad.stdout + bad.stderr
    assert "OVER calibration.check_max_mm" in bad.stdout


def test_a_board_of_another_dictionary_is_named_and_nothing_is_written(tmp_path: Path) -> None:
    # the simulated board is DICT_5X5_100; the config says DICT_4X4_50
    board = {
        "calibration": {"board": {"dictionary": "DICT_4X4_50"}},
        "sim": {"board_dictionary": "DICT_5X5_100", "T_flange_camera_true": TRUE.tolist()},
    }
    out = tmp_path / "cal"
    r = uvd(
        "calibrate", "hand-eye", "--dry-run", "--config",
        str(_config(tmp_path, "c.yaml", board)), "--out", str(out), "--views", "5", "--quiet",
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("uvd: error: calibration.board.dictionary: DICT_4X4_50")
    assert "DICT_5X5" in lines[-1]
    assert not out.exists() and not list(tmp_path.glob(".cal.*"))


def test_bad_arguments_exit_2_with_one_line(tmp_path: Path) -> None:
    r = uvd("calibrate", "hand-eye", "--dry-run", "--out", str(tmp_path / "c"), "--views", "3")
    assert r.returncode == 2
    assert r.stderr.strip() == "uvd: error: --views 3: allowed 5 to 60"
    p = tmp_path / "b.yaml"
    p.write_text(yaml.safe_dump({"calibration": {"board": {"dictionary": "DICT_9X9_1"}}}))
    r = uvd("calibrate", "check", "--dry-run", "--config", str(p))
    assert r.returncode == 2
    assert r.stderr.startswith(f"uvd: error: {p}: calibration.board.dictionary")
    assert len(r.stderr.strip().splitlines()) == 1
    p.write_text(yaml.safe_dump({"camera": {"source": "file"}}))
    r = uvd("calibrate", "hand-eye", "--config", str(p), "--out", str(tmp_path / "c"))
    assert r.returncode == 2 and "add --dry-run" in r.stderr
    assert not (tmp_path / "c").exists()


def test_a_fixed_camera_is_found_with_the_board_on_the_flange(tmp_path: Path) -> None:
    from uvd.geometry import look_at

    rough = look_at((0.95, 0.75, 0.7), (0.65, 0.15, 0.35))
    true = rough @ _off(10.0, 2.0)  # the camera 10 mm and 2 degrees off its rough pose
    p = tmp_path / "fixed.yaml"
    p.write_text(
        yaml.safe_dump(
            {
                "camera": {"mount": "fixed", "T_base_camera": rough.tolist()},
                "sim": {"T_base_camera_true": true.tolist()},
            }
        )
    )
    out = tmp_path / "cal"
    r = uvd("calibrate", "hand-eye", "--dry-run", "--config", str(p), "--out", str(out),
            "--views", "6", "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr
    overlay = load_config(out / "calibration.yaml")
    assert overlay.camera.mount == "fixed" and overlay.camera.T_base_camera is not None
    mm, deg = mount_error(np.asarray(overlay.camera.T_base_camera), true)
    assert mm < 1.0 and deg < 0.2, (mm, deg)
    assert overlay.calibration_result is not None
    assert set(overlay.calibration_result.methods) == {"shah", "li"}
