"""Start the controller simulator as a subprocess and talk to its fault channel."""

from __future__ import annotations

import json
import secrets
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from drivers.ursim.server import DASHBOARD_PORT, FAULT_PORT, RTDE_PORT, SCRIPT_PORT
from uvd.errors import DriverError

#: How many loopback addresses a dry run tries for a port set nobody holds (127.0.0.x up).
FREE_HOST_TRIES = 16


def new_serial() -> str:
    """A serial number no other simulator has: the identity a dry run checks (digits only,
    as ur_rtde requires)."""
    return "2023" + "".join(secrets.choice("0123456789") for _ in range(12))


def dashboard_serial(host: str, timeout_s: float = 2.0) -> str:
    """The serial number the controller's dashboard on ``host`` reports."""
    with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout_s) as s:
        f = s.makefile("rwb")
        f.readline()  # the welcome line
        f.write(b"get serial number\n")
        f.flush()
        return f.readline().decode(errors="replace").strip()


class SimulatorProcess:
    """``uvd sim-robot`` on ``host``; ``fault(...)`` sends fault-channel commands.

    It starts with a fresh serial number (:attr:`serial`) and checks that the dashboard
    answering on ``host`` reports it: a stale simulator holding the ports is never driven.
    Its stderr goes to ``log_path`` (a file nobody has to read for it not to block), or is
    discarded."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        fault_port: int = FAULT_PORT,
        start_timeout_s: float = 15.0,
        initial_q: Sequence[float] | None = None,
        inputs_high: Sequence[int] = (),
        speed_slider: float = 1.0,
        remote_control: bool = True,
        kinematics: Mapping[str, Sequence[float]] | None = None,
        lamp_output: int = 0,
        log_path: Path | None = None,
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
        self.serial = new_serial()
        extra += ["--serial", self.serial, "--speed-slider", repr(float(speed_slider))]
        extra += ["--lamp-output", str(int(lamp_output))]
        if not remote_control:
            extra.append("--no-remote-control")
        if kinematics:
            extra += ["--kinematics", json.dumps({k: list(v) for k, v in kinematics.items()})]
        self.log_path = log_path
        self._log: IO[bytes] | None = open(log_path, "ab") if log_path is not None else None  # noqa: SIM115 - kept open for the child's life, closed in stop()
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
            stderr=self._log if self._log is not None else subprocess.DEVNULL,
        )
        deadline = time.monotonic() + start_timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                err = self._log_tail()
                self._close_log()
                raise DriverError(f"simulator on {host} exited: {err or 'no output'}")
            try:
                with socket.create_connection((host, RTDE_PORT), timeout=0.2):
                    pass
                with socket.create_connection((host, fault_port), timeout=0.2):
                    pass
                time.sleep(0.1)
                if self.proc.poll() is not None:  # the ports belong to another simulator
                    self._close_log()
                    raise DriverError(f"{host}: the simulator's ports are taken by another process")
                got = dashboard_serial(host)
                if got != self.serial:
                    self.stop()
                    raise DriverError(
                        f"{host}: the controller answering there reports serial {got!r}, not "
                        "the simulator just started: a stale simulator holds the ports"
                    )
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

    def record(self) -> dict[str, Any]:
        """The brief state with ``output_changes`` and ``q_trace`` (``state record``)."""
        out: dict[str, Any] = json.loads(self.fault("state record"))
        return out

    def _log_tail(self) -> str:
        if self.log_path is None:
            return ""
        try:
            lines = Path(self.log_path).read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None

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
        self._close_log()

    def __enter__(self) -> SimulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def ports_held(host: str, fault_port: int = FAULT_PORT) -> bool:
    """Whether anything accepts connections on one of the simulator's ports on ``host``."""
    for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT, fault_port):
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            continue
    return False


def next_loopback(host: str) -> str:
    """The loopback address after ``host`` (127.a.b.c -> 127.a.b.c+1, wrapping within .1-.254)."""
    parts = [int(v) for v in host.split(".")]
    parts[3] = parts[3] % 254 + 1
    return ".".join(str(v) for v in parts)


def start_on_free_host(host: str, fault_port: int = FAULT_PORT, **kwargs: Any) -> SimulatorProcess:
    """A simulator on ``host``, or on the next loopback address whose port set nobody holds.

    ur_rtde's ports are fixed (29999, 30003, 30004), so a dry run finds its own port set by
    address. An address whose ports answer (an orphaned or another run's simulator) is
    skipped without being driven; the started child is then recognised by its serial number
    (:class:`SimulatorProcess`), so a process that takes the ports in between is never driven
    either. Raises :class:`DriverError` when no address of ``FREE_HOST_TRIES`` is free.
    """
    tried: list[str] = []
    cur = host
    for _ in range(FREE_HOST_TRIES):
        if not ports_held(cur, fault_port):
            try:
                return SimulatorProcess(cur, fault_port, **kwargs)
            except DriverError as e:
                if "taken" not in str(e) and "stale" not in str(e):
                    raise
        tried.append(cur)
        cur = next_loopback(cur)
    raise DriverError(
        f"{host}: the simulator's ports are held on {len(tried)} loopback addresses "
        f"({tried[0]} to {tried[-1]}): stop the other simulators (uvd sim-robot)"
    )
