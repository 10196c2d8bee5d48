"""The interfaces the run's state machine drives: an arm and a camera.

:class:`drivers.arm.UrRtdeArm` is the real and simulated arm; the cameras are
:mod:`drivers.cameras`. Tests drive the machine with scripted ones
(``tests/app/test_machine.py``). Units: joint angles rad, times s, poses 4x4 in the base
frame (metres).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.arm import (
    ArmState,
    Preflight,
    StreamChecks,
    StreamProgress,
    StreamResult,
    UrRtdeArm,
)
from uvd.frame import RgbdFrame


class Arm(Protocol):
    """What :class:`app.machine.Machine` uses of an arm."""

    @property
    def streaming(self) -> bool:
        """A trajectory is streaming (between :meth:`start_execute` and its end)."""
        ...

    def connect(self, timeout_s: float = 20.0) -> None:
        """Connect to the controller (s); raises :class:`~uvd.errors.DriverError`."""
        ...

    def preflight(self, checks: StreamChecks, timeout_s: float = 15.0) -> Preflight:
        """The controller's readings before any motion; sets uvd's TCP and payload."""
        ...

    def state(self, timeout_s: float = 1.0) -> ArmState:
        """The controller's state; :class:`~drivers.arm.StateTimeout` past ``timeout_s``."""
        ...

    def lamp(self, on: bool, timeout_s: float = 1.0) -> None:
        """Switch the lamp output (between motions)."""
        ...

    def set_output(self, n: int, on: bool, timeout_s: float = 1.0) -> None:
        """A standard digital output other than the lamp's (the warning beacon)."""
        ...

    def start_execute(
        self,
        t: NDArray[np.float64],
        q: NDArray[np.float64],
        lamp: NDArray[np.bool_],
        timeout_s: float | None = None,
        checks: StreamChecks | None = None,
    ) -> None:
        """Start streaming ``q`` (N, 6) rad at ``t`` (N,) s, 2 ms apart, lamp (N,) bool."""
        ...

    def poll_execute(self, wait_s: float = 0.0) -> StreamProgress | StreamResult:
        """Progress or the result; a fault raises :class:`~drivers.arm.StreamFault`."""
        ...

    def request_stop(self) -> None:
        """Ask the stream to stop at its next cycle (servoStop, lamp off)."""
        ...

    def abandon_stream(self) -> None:
        """Give up on a silent stream (the driver is killed; the controller's watchdog stops)."""
        ...

    def disconnect(self) -> None:
        """Stop a running stream first, then end the connection."""
        ...


class Camera(Protocol):
    """A source of frames; the pose is given per capture, never set on the camera."""

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        """One frame; ``T_base_camera`` (4x4, base frame, m): the wrist camera's pose from
        the arm, or None (a fixed camera's own ``camera.T_base_camera``)."""
        ...

    def close(self) -> None:
        """Release the device (nothing for a file or the simulated camera)."""
        ...


def as_arm(arm: UrRtdeArm) -> Arm:
    """The real arm as the protocol (mypy checks that it conforms)."""
    return arm
