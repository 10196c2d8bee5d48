"""The arm as a Pinocchio model built from UR's published DH parameters.

UR10e (the default): a = 0, -0.6127, -0.57155, 0, 0, 0 m; d = 0.1807, 0, 0, 0.17415, 0.11985,
0.11655 m; alpha = pi/2, 0, 0, pi/2, -pi/2, 0. Standard DH: T_{i-1,i} = Rz(q_i) Tz(d_i)
Tx(a_i) Rx(alpha_i), so joint i turns about z of frame i-1, and the fixed part
Tz(d_i) Tx(a_i) Rx(alpha_i) is the placement of joint i+1 in joint i (of the flange, for i = 6).
The base frame is the DH base frame (z up along the first axis); UR's controller reports
poses in a "base" frame turned by pi about z from it, which the drivers account for.

Frames added: ``flange``, ``lamp`` (``T_flange_lamp``: tool z along the lamp's axis, out of
the disc) and ``camera`` (``T_flange_camera``, the wrist camera's optical frame).

Collision geometry: one capsule per link along its DH segments (radii from UR's published
link diameters, rounded up), a cylinder for the lamp housing and a box for the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

UR10E_DH = {
    "a": (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0),
    "d": (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655),
    "alpha": (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0),
}
#: UR10e joint speed limits: 120 deg/s base and shoulder, 180 deg/s elbow and wrists.
UR10E_MAX_VEL = tuple(np.radians(v) for v in (120.0, 120.0, 180.0, 180.0, 180.0, 180.0))
#: Accelerations uvd allows (UR does not publish joint acceleration limits; these are the
#: order of the controller's defaults for moveJ, 1.4 rad/s^2, doubled for the small wrists):
#: conservative for a 2 kg lamp payload and smooth enough to keep servoJ tracking tight.
UR10E_MAX_ACC = (2.0, 2.0, 3.0, 4.0, 4.0, 4.0)
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")


def dh_transform(a: float, d: float, alpha: float, theta: float) -> NDArray[np.float64]:
    """Standard DH: Rz(theta) Tz(d) Tx(a) Rx(alpha), as a 4x4 matrix."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def dh_forward(q: NDArray[np.float64], dh: dict[str, tuple[float, ...]] = UR10E_DH) -> NDArray[np.float64]:
    """Base -> flange by chaining the DH matrices (an independent check of the model)."""
    t = np.eye(4)
    for i in range(6):
        t = t @ dh_transform(dh["a"][i], dh["d"][i], dh["alpha"][i], float(q[i]))
    return t


@dataclass(frozen=True)
class ArmSpec:
    """What defines an arm model."""

    name: str = "ur10e"
    dh: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(UR10E_DH))
    max_vel: tuple[float, ...] = UR10E_MAX_VEL
    max_acc: tuple[float, ...] = UR10E_MAX_ACC
    lower: tuple[float, ...] = (-2 * np.pi,) * 6
    upper: tuple[float, ...] = (2 * np.pi,) * 6
    link_radius_m: tuple[float, ...] = (0.08, 0.065, 0.055, 0.05, 0.05, 0.045)
