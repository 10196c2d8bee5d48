"""Typed, frozen parameters of a run: names, capture, status on Zenoh, the dry-run simulator."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, StringConstraints, field_validator

from drivers.config import KinematicsDeltas
from uvd.frozen import Frozen

#: site and robot names are Zenoh key chunks: no '/', '*', '$', '?' or '#'
Name = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
Vec3 = tuple[float, float, float]


class CaptureConfig(Frozen):
    """Where the wrist camera looks from for the capture (solved by IK each run)."""

    look_from_m: Vec3 = (0.35, 0.0, 0.75)
    look_at_m: Vec3 = (0.8, 0.0, 0.0)
    max_attempts: int = Field(3, ge=1, le=10, description="captures tried while no target is found")


class RunConfig(Frozen):
    site: Name = "site"
    robot_name: Name = "uvd-01"
    prompt: str = Field("white table", min_length=1)
    runs_dir: str = Field("runs", min_length=1)
    tick_hz: float = Field(20.0, ge=5.0, le=200.0)
    heartbeat_timeout_s: float = Field(0.5, gt=0.05, le=5.0)
    max_replans: int = Field(1, ge=0, le=5)
    min_cleaning_points: int = Field(1, ge=1, le=100000)
    arming_delay_s: float = Field(
        8.0, ge=0.0, le=120.0, description="warning output on, lamp off, before the lamp's stream"
    )
    max_lamp_on_s: float = Field(
        1800.0, gt=0.0, le=36000.0, description="lamp-on time per attempt of a run, s"
    )
    capture: CaptureConfig = CaptureConfig()


class ZenohConfig(Frozen):
    """Zenoh session settings. The defaults are Zenoh's own peer defaults (multicast
    scouting), so any Zenoh client on the machine or segment sees the status unconfigured."""

    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ()  # e.g. ["tcp/10.0.0.2:7447"]: a fleet's router
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    config_file: str | None = (
        None  # a Zenoh JSON5 config (TLS, access control); the keys above override it
    )


class StatusConfig(Frozen):
    enabled: bool = True
    required: bool = False  # true: a run does not start without its status session
    rate_hz: float = Field(
        20.0, ge=10.0, le=100.0, description="status messages per second during motion"
    )
    idle_rate_hz: float = Field(
        1.0, gt=0.0, le=10.0, description="otherwise (plus one per transition)"
    )
    zenoh: ZenohConfig = ZenohConfig()
    # uvd dashboard: a file holding the operators' bearer token for remote abort (16+
    # characters); none: the dashboard sends no abort
    dashboard_token_file: str | None = None


class SimSceneConfig(Frozen):
    """The simulated camera's scene: a table top with an ear thermometer, a phone and glasses."""

    table_size_m: tuple[float, float] = (0.6, 1.2)
    table_center_m: tuple[float, float] = (0.8, 0.0)
    table_top_z_m: float = 0.0
    objects: bool = True

    @field_validator("table_size_m")
    @classmethod
    def _size(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.1 <= s <= 3.0 for s in v):
            raise ValueError("each side must be 0.1 to 3.0 m")
        return v


class SimConfig(Frozen):
    """A dry run: the controller simulator and the simulated camera."""

    host: str = "127.0.0.1"
    fault_port: int = Field(30099, ge=1024, le=65535)
    scene: SimSceneConfig = SimSceneConfig()
    camera_noise: bool = True
    seed: int = 0
    # the simulator's controller loop is Python, sharing the CPU with perception and the
    # driver: its state can pause tens of ms where a real controller's never does. A dry
    # run therefore tolerates these instead of robot.stale_state_s / robot.watchdog_hz
    # (5 Hz, 200 ms, since 2026-12-15: dry runs on a 2-core VM saw the driver starved ~150 ms
    # at a stream's start, which a 10 Hz watchdog turned into false program-stopped and
    # tracking FAULTs; a real run sets robot.watchdog_hz, 25 Hz, on the controller)
    stale_state_s: float = Field(0.2, ge=0.01, le=1.0)
    watchdog_hz: float = Field(5.0, ge=2.0, le=500.0)
    speed_slider: float = Field(1.0, gt=0.0, le=1.0, description="the pendant slider at start")
    remote_control: bool = True
    kinematics: KinematicsDeltas | None = None  # the simulated arm's calibration deltas

    @field_validator("host")
    @classmethod
    def _loopback(cls, v: str) -> str:
        if not v.startswith("127."):
            raise ValueError("the simulator listens on loopback addresses only (127.x.y.z)")
        return v
