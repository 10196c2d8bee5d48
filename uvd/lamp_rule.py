"""The lamp-on rule, one implementation for the planner and the arm driver.

The lamp may be on only where it is over a target point's surface at the standoff and
facing it: for a lamp at ``p`` with its axis ``z`` (unit, out of the disc) and the target
point nearest ``p`` (``c`` with outward unit normal ``n``), the height ``h = (p - c) . n``
is within ``tol_m`` of ``standoff_m``, the facing ``-z . n`` is at least ``cos(angle)``,
and the lateral offset ``|(p - c) - h n|`` is at most ``lateral_m`` (the gap between
waypoints: a stroke's lamp is between two of them).

The planner applies it to every sample of a plan (the commanded pose); the driver applies
it every 2 ms to the *measured* joint angles (:func:`gate_allows`): the lamp is switched on
only when the schedule says on and the measured lamp pose passes the rule, so a pendant
slider, a push or a slow controller cannot light the lamp away from the target.

:class:`LampGate` carries what the driver needs (the driver imports nothing of planning):
the DH parameters of uvd's model (nominal plus ``robot.kinematics`` deltas), the flange ->
lamp transform, the targets and the tolerances. The forward kinematics here are the same DH
chain as :mod:`planning.robot` (tested equal); one configuration costs about a microsecond
compiled, and the rule a few microseconds for a few hundred targets (``uvd bench
streaming`` measures both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvd.jit import njit


@njit(cache=True, nogil=True)
def dh_lamp(
    q: NDArray[np.float64],
    a: NDArray[np.float64],
    d: NDArray[np.float64],
    alpha: NDArray[np.float64],
    theta: NDArray[np.float64],
    tail: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(6,) -> (4, 4): DH base -> flange (standard DH, joint i at ``q[i] + theta[i]``), times
    ``tail`` (flange -> lamp)."""
    t = np.eye(4)
    m = np.eye(4)
    for i in range(6):
        ct, st = np.cos(q[i] + theta[i]), np.sin(q[i] + theta[i])
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        m[0, 0], m[0, 1], m[0, 2], m[0, 3] = ct, -st * ca, st * sa, a[i] * ct
        m[1, 0], m[1, 1], m[1, 2], m[1, 3] = st, ct * ca, -ct * sa, a[i] * st
        m[2, 0], m[2, 1], m[2, 2], m[2, 3] = 0.0, sa, ca, d[i]
        t = t @ m
    out: NDArray[np.float64] = t @ tail
    return out


@njit(cache=True, nogil=True, inline="always")
def rule_at(
    p: NDArray[np.float64],
    z: NDArray[np.float64],
    c: NDArray[np.float64],
    n: NDArray[np.float64],
    standoff_m: float,
    tol_m: float,
    cos_angle: float,
    lateral_m: float,
) -> bool:
    """The rule itself, the one place it is written: lamp at ``p`` with axis ``z`` over the
    target point ``c`` with outward unit normal ``n`` (each (3,))."""
    rx, ry, rz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    h = rx * n[0] + ry * n[1] + rz * n[2]
    lx, ly, lz = rx - h * n[0], ry - h * n[1], rz - h * n[2]
    lateral = np.sqrt(lx * lx + ly * ly + lz * lz)
    facing = -(z[0] * n[0] + z[1] * n[1] + z[2] * n[2])
    ok: bool = abs(h - standoff_m) <= tol_m and facing >= cos_angle and lateral <= lateral_m
    return ok


@njit(cache=True, nogil=True)
def rule_one(
    p: NDArray[np.float64],
    z: NDArray[np.float64],
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    standoff_m: float,
    tol_m: float,
    cos_angle: float,
    lateral_m: float,
) -> bool:
    """The rule for one lamp position ``p`` (3,) and axis ``z`` (3,): nearest target by brute
    force (a few hundred targets: microseconds, no tree to build in the driver)."""
    n = points.shape[0]
    if n == 0:
        return False
    best, j = np.inf, 0
    for i in range(n):
        dx, dy, dz = p[0] - points[i, 0], p[1] - points[i, 1], p[2] - points[i, 2]
        dd = dx * dx + dy * dy + dz * dz
        if dd < best:
            best, j = dd, i
    return rule_at(p, z, points[j], normals[j], standoff_m, tol_m, cos_angle, lateral_m)


@njit(cache=True, nogil=True)
def _rule_rows(
    p: NDArray[np.float64],
    z: NDArray[np.float64],
    c: NDArray[np.float64],
    n: NDArray[np.float64],
    standoff_m: float,
    tol_m: float,
    cos_angle: float,
    lateral_m: float,
) -> NDArray[np.bool_]:
    out = np.zeros(p.shape[0], np.bool_)
    for k in range(p.shape[0]):
        out[k] = rule_at(p[k], z[k], c[k], n[k], standoff_m, tol_m, cos_angle, lateral_m)
    return out


def rule_many(
    p: NDArray[np.float64],
    z: NDArray[np.float64],
    nearest_points: NDArray[np.float64],
    nearest_normals: NDArray[np.float64],
    standoff_m: float,
    tol_m: float,
    angle_deg: float,
    lateral_m: float,
) -> NDArray[np.bool_]:
    """The rule for N poses (``p``, ``z`` (N, 3)) given each one's nearest target (the
    planner finds those with a k-d tree): :func:`rule_at` on every row."""
    f = np.float64
    return _rule_rows(
        np.ascontiguousarray(p, f),
        np.ascontiguousarray(z, f),
        np.ascontiguousarray(nearest_points, f),
        np.ascontiguousarray(nearest_normals, f),
        float(standoff_m),
        float(tol_m),
        float(np.cos(np.radians(angle_deg))),
        float(lateral_m),
    )


@dataclass(frozen=True)
class LampGate:
    """The rule's data for the driver: uvd's DH model (``a``, ``d``, ``alpha``, ``theta``
    offsets, (6,) each, metres and radians, in the DH base frame, which is uvd's base),
    ``tail`` (4, 4) flange -> lamp, the targets' points and outward normals (N, 3), the
    standoff, its tolerance (m), the facing angle (deg) and the lateral reach (m)."""

    a: NDArray[np.float64]
    d: NDArray[np.float64]
    alpha: NDArray[np.float64]
    theta: NDArray[np.float64]
    tail: NDArray[np.float64]
    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    standoff_m: float
    tol_m: float
    angle_deg: float
    lateral_m: float

    def lamp_pose(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        return dh_lamp(np.asarray(q, np.float64), self.a, self.d, self.alpha, self.theta, self.tail)

    def allows(self, q: NDArray[np.float64]) -> bool:
        """Whether the lamp may be on at joint angles ``q`` (6,)."""
        return gate_allows(self, np.asarray(q, np.float64))


@njit(cache=True, nogil=True)
def lamp_allows(
    q: NDArray[np.float64],
    a: NDArray[np.float64],
    d: NDArray[np.float64],
    alpha: NDArray[np.float64],
    theta: NDArray[np.float64],
    tail: NDArray[np.float64],
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    standoff_m: float,
    tol_m: float,
    cos_angle: float,
    lateral_m: float,
) -> bool:
    """FK of the measured ``q`` and the rule, in one compiled call (the driver's 2 ms cycle)."""
    t = dh_lamp(q, a, d, alpha, theta, tail)
    return rule_one(
        t[:3, 3].copy(), t[:3, 2].copy(), points, normals, standoff_m, tol_m, cos_angle, lateral_m
    )


def gate_allows(g: LampGate, q: NDArray[np.float64], cos_angle: float | None = None) -> bool:
    """Whether the lamp may be on at ``q`` (6,); ``cos_angle`` precomputed by a hot loop."""
    ca = float(np.cos(np.radians(g.angle_deg))) if cos_angle is None else cos_angle
    return bool(
        lamp_allows(
            np.asarray(q, np.float64),
            g.a,
            g.d,
            g.alpha,
            g.theta,
            g.tail,
            g.points,
            g.normals,
            g.standoff_m,
            g.tol_m,
            ca,
            g.lateral_m,
        )
    )


def lamp_errors(
    g: LampGate, q: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """For N configurations (N, 6): each lamp pose's distance from the standoff point over
    its nearest target (m) and its facing error (deg), the figures a dry run's record is
    checked against."""
    q = np.atleast_2d(np.asarray(q, np.float64))
    dist = np.zeros(len(q))
    ang = np.zeros(len(q))
    for k in range(len(q)):
        t = dh_lamp(q[k], g.a, g.d, g.alpha, g.theta, g.tail)
        p, z = t[:3, 3], t[:3, 2]
        j = int(np.argmin(((g.points - p) ** 2).sum(axis=1)))
        n = g.normals[j]
        rel = p - g.points[j]
        h = float(rel @ n)
        dist[k] = abs(h - g.standoff_m)
        ang[k] = float(np.degrees(np.arccos(np.clip(-(z @ n), -1.0, 1.0))))
    return dist, ang
