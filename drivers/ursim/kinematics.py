"""The simulated controller's own kinematics: UR's published UR10e DH and joint limits.

A real controller computes its TCP pose and its Cartesian moves from its own (factory
calibrated) kinematics, not from uvd's model; so does the simulator. It therefore keeps its
own copy of UR's published numbers and imports nothing of uvd's planning (``drivers`` knows
none of the other packages). That the two models agree is what a test of the simulator
checks (``tests/drivers/test_ursim.py``), the way uvd's preflight would check a real arm.

UR10e: a = 0, -0.6127, -0.57155, 0, 0, 0 m; d = 0.1807, 0, 0, 0.17415, 0.11985, 0.11655 m;
alpha = pi/2, 0, 0, pi/2, -pi/2, 0 (standard DH: Rz(q) Tz(d) Tx(a) Rx(alpha)). Joint speed
limits 120 deg/s (base, shoulder) and 180 deg/s (elbow, wrists), as UR publishes them.

A real arm's calibrated kinematics differ from the nominal numbers by small deltas (UR's
calibration: ``delta_a``, ``delta_d``, ``delta_alpha``, ``delta_theta``, added to the
nominal DH, theta to the joint angle). :class:`Dh` holds such a set; the simulator takes
``sim.kinematics`` deltas so a dry run can show uvd's preflight refusing an arm whose
kinematics are not uvd's model.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: UR's published UR10e DH parameters (metres, radians).
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
DH_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
#: Joint speed limits, rad/s.
MAX_VEL = tuple(float(np.radians(v)) for v in (120.0, 120.0, 180.0, 180.0, 180.0, 180.0))
#: The accelerations the simulated servo allows, rad/s^2. A UR arm has no joint acceleration
#: limit of its own, only torque limits, and its controller accepts joint accelerations up to
#: 40 rad/s^2 (ur_rtde's UR_JOINT_ACCELERATION_MAX). These are estimates of what the UR10e's
#: joint torques give with the arm stretched out: base and shoulder 330 Nm over about
#: 20 kg m^2 (about 16 rad/s^2), the elbow 150 Nm over about 7 kg m^2 (about 20), the wrists
#: (56 Nm, small inertia) at the controller's 40. (Until 2026-12-15 the servo allowed twice
#: 2, 2, 3, 4, 4, 4: 4 to 8 rad/s^2, a servo that overshoots a held target by tens of mrad and
#: rings for up to half a second after a 100 ms send gap, which an arm with these motors
#: does not.)
MAX_ACC = (16.0, 16.0, 20.0, 40.0, 40.0, 40.0)
#: UR's "base" frame (the one poses are reported in) is the DH base turned by pi about z.
T_BASE_DH = np.diag([-1.0, -1.0, 1.0, 1.0])


def _dh(a: float, d: float, alpha: float, theta: float) -> NDArray[np.float64]:
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


@dataclass(frozen=True)
class Dh:
    """A DH parameter set (metres, radians; six each); ``theta`` is added to the joint angle."""

    a: tuple[float, ...] = DH_A
    d: tuple[float, ...] = DH_D
    alpha: tuple[float, ...] = DH_ALPHA
    theta: tuple[float, ...] = (0.0,) * 6

    @classmethod
    def with_deltas(cls, deltas: Mapping[str, Sequence[float]] | None) -> Dh:
        """The nominal UR10e plus calibration deltas (keys ``delta_a``, ``delta_d``,
        ``delta_alpha``, ``delta_theta``; a missing key is zeros)."""
        if not deltas:
            return cls()
        unknown = set(deltas) - {"delta_a", "delta_d", "delta_alpha", "delta_theta"}
        if unknown:
            raise ValueError(f"unknown kinematics keys {sorted(unknown)}")

        def add(base: tuple[float, ...], key: str) -> tuple[float, ...]:
            dv = [float(v) for v in deltas.get(key, (0.0,) * 6)]
            if len(dv) != 6 or not all(np.isfinite(dv)):
                raise ValueError(f"{key}: six finite numbers")
            return tuple(b + x for b, x in zip(base, dv, strict=True))

        return cls(
            add(DH_A, "delta_a"),
            add(DH_D, "delta_d"),
            add(DH_ALPHA, "delta_alpha"),
            add((0.0,) * 6, "delta_theta"),
        )


NOMINAL = Dh()


def flange_in_dh_base(q: NDArray[np.float64], dh: Dh = NOMINAL) -> NDArray[np.float64]:
    """DH base -> flange, 4x4, for joint angles ``q`` (6,) [rad]."""
    t = np.eye(4)
    for i in range(6):
        t = t @ _dh(dh.a[i], dh.d[i], dh.alpha[i], float(q[i]) + dh.theta[i])
    return t


def _axes_origins(
    q: NDArray[np.float64], dh: Dh = NOMINAL
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each joint's axis (z of frame i-1) and origin in the DH base, and the flange's origin."""
    t = np.eye(4)
    z = np.zeros((7, 3))
    o = np.zeros((7, 3))
    for i in range(6):
        z[i], o[i] = t[:3, 2], t[:3, 3]
        t = t @ _dh(dh.a[i], dh.d[i], dh.alpha[i], float(q[i]) + dh.theta[i])
    z[6], o[6] = t[:3, 2], t[:3, 3]
    return z, o


def _rotation_log(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation vector (axis * angle) of a rotation matrix."""
    c = float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    ang = float(np.arccos(c))
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if ang < 1e-9:
        return 0.5 * w
    if np.pi - ang < 1e-6:  # near pi: the axis from the symmetric part
        k = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        i = int(np.argmax(k))
        axis = (r[:, i] + r[i, :]) / (4.0 * k[i]) if k[i] > 1e-9 else k
        axis = axis / max(float(np.linalg.norm(axis)), 1e-12)
        return np.asarray(axis * ang, np.float64)
    return np.asarray(w * (ang / (2.0 * np.sin(ang))), np.float64)


def rotation_exp(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation matrix of a rotation vector (Rodrigues)."""
    ang = float(np.linalg.norm(w))
    if ang < 1e-12:
        return np.eye(3)
    k = w / ang
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + np.sin(ang) * kx + (1.0 - np.cos(ang)) * kx @ kx, np.float64)


def rotation_log(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation vector of a rotation matrix (the inverse of :func:`rotation_exp`)."""
    return _rotation_log(np.asarray(r, np.float64))


@dataclass(frozen=True)
class IkStep:
    """The outcome of :func:`solve_flange`: joint angles and whether they reach the pose."""

    q: NDArray[np.float64]
    ok: bool


def solve_flange(
    T_dh_flange: NDArray[np.float64],
    seed: NDArray[np.float64],
    max_iterations: int = 50,
    tol: float = 1e-6,
    dh: Dh = NOMINAL,
) -> IkStep:
    """Full 6-D IK of the flange (the DH base frame) by damped least squares from ``seed``.

    Used for moveL, where each cycle's target is a small step from the last solution, so a
    few iterations converge. Joint angles stay within +-2 pi.
    """
    q = np.clip(np.asarray(seed, np.float64).copy(), -2 * np.pi, 2 * np.pi)
    for _ in range(max_iterations):
        cur = flange_in_dh_base(q, dh)
        dp = T_dh_flange[:3, 3] - cur[:3, 3]
        dw = _rotation_log(T_dh_flange[:3, :3] @ cur[:3, :3].T)
        err = np.concatenate([dp, dw])
        if float(np.linalg.norm(err)) < tol:
            return IkStep(q, True)
        z, o = _axes_origins(q, dh)
        jac = np.zeros((6, 6))
        for i in range(6):
            jac[:3, i] = np.cross(z[i], o[6] - o[i])
            jac[3:, i] = z[i]
        dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), err)
        q = np.clip(q + dq, -2 * np.pi, 2 * np.pi)
    return IkStep(q, False)
