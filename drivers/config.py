"""Typed, frozen parameters of the arm driver."""

from __future__ import annotations

from pydantic import Field

from uvd.frozen import Frozen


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
