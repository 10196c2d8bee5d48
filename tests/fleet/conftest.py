"""Fleet tests: real processes (``uvd router``, ``uvd dashboard``, dry-run robots), TLS
certificates from ``uvd fleet certs``, loopback addresses only (or namespaces a test makes).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

TOKEN = "operator-token-0123456789"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class Procs:
    """Processes a test started, each in its own session; all stopped at teardown (by pid)."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.procs: list[tuple[str, subprocess.Popen[str]]] = []

    def start(self, name: str, *args: str, prefix: tuple[str, ...] = ()) -> subprocess.Popen[str]:
        log = open(self.tmp / f"{name}.log", "w")  # noqa: SIM115  # closed with the process
        p = subprocess.Popen(
            [*prefix, sys.executable, "-m", "app", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.procs.append((name, p))
        return p

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def wait_log(self, name: str, text: str, timeout: float = 30.0) -> None:
        end = time.time() + timeout
        while time.time() < end:
            if text in self.log(name):
                return
            p = dict(self.procs)[name]
            if p.poll() is not None:
                raise AssertionError(f"{name} exited {p.returncode}:\n{self.log(name)}")
            time.sleep(0.1)
        raise AssertionError(f"{name}: no {text!r} within {timeout} s:\n{self.log(name)}")

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        p = dict(self.procs)[name]
        if p.poll() is None:
            os.kill(p.pid, sig)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(10)
        return p.returncode

    def close(self) -> None:
        for name, p in reversed(self.procs):
            if p.poll() is None:
                self.stop(name, signal.SIGTERM, 10.0)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path)
    try:
        yield ps
    finally:
        ps.close()


def make_certs(out: Path, robots: str, listen: str, hosts: str = "127.0.0.1,localhost") -> Path:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "app",
            "fleet",
            "certs",
            "--out",
            str(out),
            "--robots",
            robots,
            "--listen",
            listen,
            "--router-hosts",
            hosts,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    return out


def robot_yaml(tmp: Path, site: str, robot: str, endpoint: str, certs: Path, sim_host: str) -> Path:
    cfg: dict[str, Any] = {
        "run": {
            "site": site,
            "robot_name": robot,
            "runs_dir": str(tmp / f"runs-{robot}"),
            "prompt": "white table",
            "capture": {"look_from_m": [0.45, 0.0, 0.8], "look_at_m": [0.78, 0.0, 0.0]},
        },
        "robot": {"interlock_input": 0},
        "sim": {
            "host": sim_host,
            "fault_port": free_port(sim_host),
            "scene": {"table_size_m": [0.45, 0.55], "table_center_m": [0.78, 0.0]},
        },
        "status": {
            "required": True,
            "zenoh": {
                "mode": "client",
                "multicast_scouting": False,
                "connect": [endpoint],
                "config_file": str(certs / f"robot.{site}.{robot}.json5"),
            },
        },
    }
    p = tmp / f"{site}-{robot}.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def dashboard_yaml(tmp: Path, endpoint: str, certs: Path | None, token: str | None = TOKEN) -> Path:
    tok = None
    if token is not None:
        tok = tmp / "token"
        tok.write_text(token + "\n")
    z: dict[str, Any] = {"mode": "client", "multicast_scouting": False, "connect": [endpoint]}
    if certs is not None:
        z["config_file"] = str(certs / "dashboard.json5")
    p = tmp / "dashboard.yaml"
    p.write_text(
        yaml.safe_dump({"status": {"zenoh": z, "dashboard_token_file": str(tok) if tok else None}})
    )
    return p


def http(
    url: str, method: str = "GET", headers: dict[str, str] | None = None, timeout: float = 10.0
) -> tuple[int, bytes]:
    req = urllib.request.Request(url, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def robots_api(base: str) -> dict[str, dict[str, Any]]:
    code, body = http(f"{base}/api/robots")
    assert code == 200
    return {f"{r['site']}/{r['robot']}": r for r in json.loads(body)["robots"]}


def need_browser() -> None:
    """Fails (never skips) when Debian's chromium or chromium-driver is missing."""
    missing = [b for b in ("chromium", "chromedriver") if shutil.which(b) is None]
    if missing:
        pytest.fail(
            f"{', '.join(missing)} not found: the browser test needs Debian's chromium and "
            "chromium-driver (make test installs them; or apt-get install -y chromium "
            "chromium-driver)"
        )


def chromium(profile: Path) -> Any:
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    need_browser()
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "chromium"
    for a in (
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        "--window-size=1500,900",
        f"--user-data-dir={profile}",
    ):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=opts)
