"""Typed, frozen parameters of the arm driver."""

from __future__ import annotations

import math

from pydantic import Field, field_validator

from uvd.frozen import Frozen


class KinematicsDeltas(Frozen):
    """A UR calibration's DH deltas, added to the nominal DH (metres, radians; six each)."""

    delta_a: tuple[float, float, float, float, float, float] = (0.0,) * 6
    delta_d: tuple[float, float, float, float, float, float] = (0.0,) * 6
    delta_alpha: tuple[float, float, float, float, float, float] = (0.0,) * 6
    delta_theta: tuple[float, float, float, float, float, float] = (0.0,) * 6

    @field_validator("delta_a", "delta_d", "delta_alpha", "delta_theta")
    @classmethod
    def _small(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(x) and abs(x) <= 0.1 for x in v):
            raise ValueError("six finite numbers, each within +-0.1 (m or rad)")
        return v


class RobotConfig(Frozen):
    """The UR controller uvd drives (a dry run replaces ``host`` with the simulator's)."""

    host: str = Field(
        "192.168.56.101", min_length=1, description="the controller's address (real runs)"
    )
    lamp_output: int = Field(
        0, ge=0, le=7, description="standard digital output switching the lamp"
    )
    interlock_input: int | None = Field(
        None, ge=0, le=7, description="standard digital input high while the door is closed"
    )
    servo_lookahead_s: float = Field(0.1, ge=0.03, le=0.2)
    servo_gain: float = Field(300.0, ge=100.0, le=2000.0)
    connect_timeout_s: float = Field(20.0, gt=0.0, le=120.0)
    stale_state_s: float = Field(
        0.05, ge=0.01, le=1.0, description="controller state older than this stops the stream"
    )
    watchdog_hz: float = Field(
        25.0,
        ge=2.0,
        le=500.0,
        description="the control script stops the program below this command rate",
    )
    payload_kg: float = Field(2.0, ge=0.0, le=12.5, description="lamp and camera mass, kg")
    payload_cog_m: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.05), description="the payload's centre of gravity, flange frame, m"
    )
    max_kinematics_error_m: float = Field(
        0.002,
        gt=0.0,
        le=0.05,
        description="preflight: controller TCP pose against uvd's FK of the same q, m",
    )
    kinematics: KinematicsDeltas | None = Field(
        None, description="the arm's calibration (DH deltas); null: UR's nominal DH"
    )
    track_tol_rad: float = Field(
        0.01, gt=0.0, le=0.1, description="tracking: measured q off the commanded path, rad"
    )
    presence_inputs: tuple[int, ...] = Field(
        (), description="digital inputs high while nobody is near (any low: lamp off, FAULT)"
    )
    warning_output: int | None = Field(
        None, ge=0, le=7, description="digital output on during the arming delay (beacon)"
    )
    serial: str | None = Field(
        None, description="the controller's serial number; a real run refuses another"
    )

    @field_validator("presence_inputs")
    @classmethod
    def _inputs(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if any(not 0 <= n <= 7 for n in v):
            raise ValueError("standard digital inputs are 0 to 7")
        return v
