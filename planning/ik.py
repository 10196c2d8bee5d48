"""Inverse kinematics for a lamp pose with a free rotation about the lamp's axis.

Levenberg-Marquardt on the 5-D task (position, axis direction), Pinocchio for kinematics
and Jacobians. Residual e = [p(q) - p*, z(q) x z*]; with w the frame's angular velocity
Jacobian, d(z x z*) = (w x z) x z* gives J_r = -(z* . z) J_w + z (z*^T J_w). Seeded from the
previous waypoint, so a stroke keeps one arm configuration; joint limits are enforced by
clamping each step. Every failure says why.

A solution is returned at the turn of each joint nearest the seed (:func:`nearest_turn`):
the UR joints range over +-2 pi, and a solve that wanders may converge a full turn away on
several joints; that is the same arm shape, but to the planner a configuration 2 pi from
the start, with no path found to it (a multi-view run's last view, 2026-12-25).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planning.robot import ArmModel


@dataclass(frozen=True)
class IkResult:
    q: NDArray[np.float64]
    ok: bool
    iterations: int
    position_error_m: float
    angle_error_rad: float
    reason: str = ""


class LampIk:
    """IK solver bound to one arm model (reuses its Pinocchio data)."""

    def __init__(
        self,
        arm: ArmModel,
        tol_position_m: float = 1e-4,
        tol_angle_rad: float = 1e-3,
        max_iterations: int = 60,
        damping: float = 1e-4,
    ):
        self.arm = arm
        self.tol_p, self.tol_a = tol_position_m, tol_angle_rad
        self.max_iter, self.damping = max_iterations, damping

    def solve(
        self, position: NDArray[np.float64], axis: NDArray[np.float64], seed: NDArray[np.float64]
    ) -> IkResult:
        import pinocchio as pin

        arm = self.arm
        m, d, fid = arm.model, arm.data, arm.lamp_frame
        zt = axis / np.linalg.norm(axis)
        q = np.clip(np.asarray(seed, np.float64).copy(), arm.lower, arm.upper)
        lam = self.damping
        ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        err_p = err_a = np.inf
        cost = np.inf
        eye = np.eye(6)
        e = np.empty(6)
        A = np.empty((6, 6))
        for it in range(1, self.max_iter + 1):
            pin.computeJointJacobians(m, d, q)  # forward kinematics included
            o = pin.updateFramePlacement(m, d, fid)
            rot = o.rotation
            z = rot[:, 2]
            e[:3] = o.translation - position
            e[3] = z[1] * zt[2] - z[2] * zt[1]
            e[4] = z[2] * zt[0] - z[0] * zt[2]
            e[5] = z[0] * zt[1] - z[1] * zt[0]
            err_p = float(np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]))
            s_ang = float(np.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]))
            c_ang = float(z @ zt)
            if err_p < self.tol_p and s_ang < self.tol_a and c_ang > 0:
                q = nearest_turn(q, seed, arm.lower, arm.upper)
                return IkResult(q, True, it, err_p, float(np.arctan2(s_ang, c_ang)))
            err_a = float(np.arctan2(s_ang, c_ang))
            c = err_p * err_p + s_ang * s_ang
            lam = lam * 10.0 if c > cost else max(lam / 3.0, 1e-9)
            cost = c
            J = pin.getFrameJacobian(m, d, fid, ref)
            Jw = J[3:]
            A[:3] = J[:3]
            A[3:] = np.outer(z, zt @ Jw) - c_ang * Jw
            dq = np.linalg.solve(A.T @ A + lam * eye, A.T @ e)
            q = np.clip(q - dq, arm.lower, arm.upper)
        reason = (
            f"no IK solution: {err_p * 1000:.1f} mm and {np.degrees(err_a):.2f} deg off after "
            f"{self.max_iter} iterations"
        )
        return IkResult(q, False, self.max_iter, err_p, err_a, reason)


def nearest_turn(
    q: NDArray[np.float64],
    ref: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``q`` with each joint moved by whole turns (2 pi) to the angle nearest ``ref`` that
    lies within [``lower``, ``upper``] (a joint with no such turn is left as it is). The
    forward kinematics do not change: every joint of the arm is revolute."""
    q = np.asarray(q, np.float64)
    ref = np.asarray(ref, np.float64)
    two_pi = 2.0 * np.pi
    near = ref + (q - ref + np.pi) % two_pi - np.pi
    out, done = q.copy(), np.zeros(len(q), bool)
    for k in (0.0, two_pi, -two_pi):  # the nearest turn, else the one on its other side
        cand = near + k
        take = (cand >= lower) & (cand <= upper) & ~done
        out[take] = cand[take]
        done |= take
    return out


def canonical_seeds(position: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Starting configurations for a first IK solve, best guess first: the arm turned toward
    the target (at q = 0 the UR arm points along the base's -x), elbow up, wrist down; then
    elbow-down and turned-away variants."""
    yaw = float(np.arctan2(position[1], position[0])) + np.pi
    yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
    r = float(np.hypot(position[0], position[1]))
    lift = -0.3 - 0.6 * max(0.0, 1.0 - r)  # nearer targets: shoulder higher
    out = []
    for q2, q3 in ((lift - 0.6, 1.6), (lift - 0.3, 1.2), (lift - 1.0, 2.2), (0.3, -1.4)):
        q4 = -(q2 + q3) - np.pi / 2
        out.append(np.array([yaw, q2, q3, q4, -np.pi / 2, 0.0]))
    out.append(np.array([yaw - np.pi, -np.pi + 0.6, -1.6, -np.pi / 2 + 1.0, np.pi / 2, 0.0]))
    return out


def solve_flange_pose(
    arm: ArmModel,
    T_target: NDArray[np.float64],
    seed: NDArray[np.float64],
    max_iterations: int = 50,
    tol: float = 1e-6,
) -> IkResult:
    """Full 6-D IK of the flange (for Cartesian moves of the controller simulator)."""
    import pinocchio as pin

    m, d, fid = arm.model, arm.data, arm.flange_frame
    target = pin.SE3(
        np.asarray(T_target[:3, :3], np.float64).copy(),
        np.asarray(T_target[:3, 3], np.float64).copy(),
    )
    q = np.clip(np.asarray(seed, np.float64).copy(), arm.lower, arm.upper)
    err = np.full(6, np.inf)
    for it in range(1, max_iterations + 1):
        pin.framesForwardKinematics(m, d, q)
        cur = d.oMf[fid]
        err = pin.log6(cur.actInv(target)).vector  # in the frame: (v, w)
        if np.linalg.norm(err) < tol:
            return IkResult(
                q, True, it, float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            )
        J = pin.computeFrameJacobian(m, d, q, fid, pin.ReferenceFrame.LOCAL)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), err)
        q = np.clip(q + dq, arm.lower, arm.upper)
    return IkResult(
        q,
        False,
        max_iterations,
        float(np.linalg.norm(err[:3])),
        float(np.linalg.norm(err[3:])),
        "no IK solution for the flange pose",
    )
