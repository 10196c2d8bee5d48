"""Start the controller simulator as a subprocess and talk to its fault channel."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from drivers.ursim.server import FAULT_PORT, RTDE_PORT
from uvd.errors import DriverError


class SimulatorProcess:
    """``uvd sim-robot`` on ``host``; ``fault(...)`` sends fault-channel commands."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        fault_port: int = FAULT_PORT,
        start_timeout_s: float = 15.0,
        initial_q: Sequence[float] | None = None,
        inputs_high: Sequence[int] = (),
    ):
        if not host.startswith("127."):
            raise DriverError(
                f"{host}: the simulator listens on loopback addresses only (127.x.y.z)"
            )
        self.host, self.fault_port = host, fault_port
        extra = (
            ["--initial-q", ",".join(f"{float(v):.9f}" for v in initial_q)]
            if initial_q is not None
            else []
        )
        for n in inputs_high:
            extra += ["--input-high", str(int(n))]
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app",
                "sim-robot",
                "--host",
                host,
                "--fault-port",
                str(fault_port),
                *extra,
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + start_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = (
                    (self.proc.stderr.read().decode() if self.proc.stderr else "")
                    .strip()
                    .splitlines()
                )
                raise DriverError(f"simulator on {host} exited: {err[-1] if err else 'no output'}")
            try:
                with socket.create_connection((host, RTDE_PORT), timeout=0.2):
                    pass
                with socket.create_connection((host, fault_port), timeout=0.2):
                    pass
                time.sleep(0.1)
                if self.proc.poll() is not None:  # the ports belong to another simulator
                    raise DriverError(f"{host}: the simulator's ports are taken by another process")
                return
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise DriverError(
            f"simulator on {host} did not open its ports within {start_timeout_s:.0f} s"
        )

    def fault(self, command: str) -> str:
        with socket.create_connection((self.host, self.fault_port), timeout=5.0) as s:
            f = s.makefile("rwb")
            f.write((command + "\n").encode())
            f.flush()
            return f.readline().decode().strip()

    def state(self, brief: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = json.loads(self.fault("state brief" if brief else "state"))
        return out  # the simulator answers "state" with a JSON object

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.fault("quit")
            except OSError:
                pass
            try:
                self.proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(3.0)

    def __enter__(self) -> SimulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
