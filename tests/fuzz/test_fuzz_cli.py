"""The command line fuzzed as a user drives it (subprocesses, so few examples each): whatever
the file, ``uvd`` exits 0 or 2 with one ``uvd: error:`` line, never a traceback. A resume
folder can never start a run here: the fuzzed folders have no cleaning points."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest
import yaml
from hypothesis import given, settings

from tests.fuzz.test_fuzz_inputs import (
    config_tree,
    csv_text,
    pcd_bytes,
    progress_records,
    run_records,
)

pytestmark = pytest.mark.slow


def uvd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=60
    )


def clean(r: subprocess.CompletedProcess[str], ok: tuple[int, ...] = (0, 2)) -> None:
    assert "Traceback" not in r.stderr, r.stderr
    assert r.returncode in ok, (r.returncode, r.stderr)
    if r.returncode == 2:
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("uvd: error:"), r.stderr


@settings(max_examples=8, deadline=None)
@given(text=csv_text)
def test_plan_with_fuzzed_points(tmp_path_factory: Any, text: str) -> None:
    d = tmp_path_factory.mktemp("plan")
    (d / "p.csv").write_text(text, errors="surrogatepass")
    r = uvd("plan", "--points", str(d / "p.csv"), "--out", str(d / "o"), "--quiet")
    clean(r)


@settings(max_examples=6, deadline=None)
@given(data=pcd_bytes())
def test_perceive_with_fuzzed_pcd(tmp_path_factory: Any, data: bytes) -> None:
    d = tmp_path_factory.mktemp("pcd")
    (d / "f.pcd").write_bytes(data)
    r = uvd("perceive", str(d / "f.pcd"), "--prompt", "table", "--out", str(d / "o"), "--quiet")
    clean(r)


@settings(max_examples=8, deadline=None)
@given(tree=config_tree())
def test_config_through_the_cli(tmp_path_factory: Any, tree: Any) -> None:
    d = tmp_path_factory.mktemp("cfg")
    (d / "c.yaml").write_text(yaml.safe_dump(tree))
    r = uvd("jobs", "--config", str(d / "c.yaml"), "--runs-dir", str(d / "runs"))
    clean(r)


@settings(max_examples=8, deadline=None)
@given(run=run_records, prog=progress_records)
def test_resume_with_fuzzed_folders(tmp_path_factory: Any, run: Any, prog: Any) -> None:
    d = tmp_path_factory.mktemp("runs") / "r"
    d.mkdir()
    (d / "config.yaml").write_text(yaml.safe_dump({"status": {"enabled": False}}))
    (d / "run.json").write_text(json.dumps(run))
    (d / "progress.json").write_text(json.dumps(prog))
    r = uvd("run", "--resume", str(d))
    clean(r, ok=(2,))
    assert (d / "run.json").read_text() == json.dumps(run)  # nothing written before the door
