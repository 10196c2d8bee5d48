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

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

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
#: The CB-series UR10 (UR's published DH), the second model: its collision meshes come from
#: example-robot-data, which ships this robot (not the e-series).
UR10_DH = {
    "a": (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0),
    "d": (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922),
    "alpha": (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0),
}
#: example-robot-data's URDF base_link is UR's DH base turned by pi about z.
T_URDF_DH = np.diag([-1.0, -1.0, 1.0, 1.0])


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


def dh_theta(dh: Mapping[str, tuple[float, ...]]) -> NDArray[np.float64]:
    """The joint angle offsets of a DH table (``theta``, a calibration's ``delta_theta``;
    zero when the table has none), shape (6,), rad."""
    return np.asarray(dh.get("theta", (0.0,) * 6), np.float64)


def dh_forward(
    q: NDArray[np.float64], dh: Mapping[str, tuple[float, ...]] = UR10E_DH
) -> NDArray[np.float64]:
    """Base -> flange by chaining the DH matrices (an independent check of the model)."""
    t = np.eye(4)
    th = dh_theta(dh)
    for i in range(6):
        t = t @ dh_transform(dh["a"][i], dh["d"][i], dh["alpha"][i], float(q[i]) + th[i])
    return t


@dataclass(frozen=True)
class ArmSpec:
    """What defines an arm model."""

    name: str = "ur10e"
    dh: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(UR10E_DH))
    max_vel: tuple[float, ...] = UR10E_MAX_VEL
    max_acc: tuple[float, ...] = UR10E_MAX_ACC
    #: +-2 pi on every joint but the elbow, +-pi: past that the forearm meets the upper arm
    #: (UR's own ROS description limits the elbow so, "due to hardware limitations"; the
    #: collision model cannot see it, a configuration a turn away having the same shape)
    lower: tuple[float, ...] = (-2 * np.pi, -2 * np.pi, -np.pi, -2 * np.pi, -2 * np.pi, -2 * np.pi)
    upper: tuple[float, ...] = (2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi)
    link_radius_m: tuple[float, ...] = (0.08, 0.065, 0.055, 0.05, 0.05, 0.045)
    meshes: bool = False  # collision from example-robot-data's UR10 meshes instead of capsules

    def calibrated(
        self,
        delta_a: tuple[float, ...],
        delta_d: tuple[float, ...],
        delta_alpha: tuple[float, ...],
        delta_theta: tuple[float, ...],
    ) -> ArmSpec:
        """This arm with a UR calibration's DH deltas added (m, m, rad, rad; six each):
        the model a calibrated robot's controller uses (``robot.kinematics``)."""
        dh = self.dh
        out = {
            k: tuple(float(v) for v in np.asarray(dh[k], np.float64) + np.asarray(dv, np.float64))
            for k, dv in (("a", delta_a), ("d", delta_d), ("alpha", delta_alpha))
        }
        out["theta"] = tuple(float(v) for v in dh_theta(dh) + np.asarray(delta_theta, np.float64))
        from dataclasses import replace

        return replace(self, dh=out)


def arm_spec(name: str) -> ArmSpec:
    """The arm models uvd knows: 'ur10e' (capsules) and 'ur10' (CB-series, meshes)."""
    if name == "ur10e":
        return ArmSpec()
    if name == "ur10":
        return ArmSpec(name="ur10", dh=dict(UR10_DH), meshes=True)
    raise ValueError(f"unknown robot {name!r} (known: ur10e, ur10)")


def ur10_urdf() -> tuple[str, str]:
    """Paths of example-robot-data's UR10 URDF and of the folder its package:// URLs start in."""
    import importlib.metadata as md
    from pathlib import Path

    files = md.files("example-robot-data") or []
    hits = [f for f in files if str(f).endswith("ur_description/urdf/ur10_robot.urdf")]
    if not hits:
        raise FileNotFoundError("example-robot-data does not ship ur10_robot.urdf")
    urdf = Path(str(hits[0].locate()))
    return str(urdf), str(urdf.parents[4])  # .../share, which holds example-robot-data/


def _se3(t: NDArray[np.float64]) -> Any:  # a pinocchio.SE3 (pinocchio ships no stubs)
    import pinocchio as pin

    return pin.SE3(
        np.asarray(t[:3, :3], np.float64).copy(), np.asarray(t[:3, 3], np.float64).copy()
    )


def _fixed_dh(a: float, d: float, alpha: float) -> NDArray[np.float64]:
    return dh_transform(a, d, alpha, 0.0)


class ArmModel:
    """Pinocchio model, data and collision geometry of one arm with its lamp and camera.

    Attributes:
        model, data: Pinocchio kinematic model and its workspace.
        geom: Pinocchio GeometryModel of the robot (links, lamp, camera), coal shapes.
        lamp_frame, flange_frame, camera_frame: frame ids.
        lower, upper, max_vel, max_acc: joint limits, shape (6,), rad, rad/s, rad/s^2.
    """

    def __init__(
        self,
        spec: ArmSpec,
        T_flange_lamp: NDArray[np.float64],
        T_flange_camera: NDArray[np.float64],
        lamp_diameter_m: float = 0.125,
        lamp_length_m: float = 0.08,
    ):
        import coal
        import pinocchio as pin

        # what pickling sends (Pinocchio's geometry data does not pickle): the model is built
        # again from these on the other side (the planner runs in a process of its own)
        self._args = (spec, T_flange_lamp, T_flange_camera, lamp_diameter_m, lamp_length_m)
        self.spec = spec
        m = pin.Model()
        m.name = spec.name
        dh = spec.dh
        theta = dh_theta(dh)  # a calibration's joint offsets: Rz(q + theta) = Rz(q) Rz(theta)
        self.theta = theta
        parent = 0
        placement = pin.SE3.Identity()
        joint_ids = []
        for i in range(6):
            jid = m.addJoint(
                parent,
                pin.JointModelRZ(),
                placement,
                JOINT_NAMES[i],
                np.array([330.0]),
                np.array([spec.max_vel[i]]),
                np.array([spec.lower[i]]),
                np.array([spec.upper[i]]),
            )
            # kinematics only: a small inertia keeps the model well formed
            m.appendBodyToJoint(jid, pin.Inertia.FromSphere(1.0, 0.05), pin.SE3.Identity())
            joint_ids.append(jid)
            placement = _se3(dh_transform(dh["a"][i], dh["d"][i], dh["alpha"][i], theta[i]))
            parent = jid
        self.flange_frame = m.addFrame(
            pin.Frame("flange", parent, placement, pin.FrameType.OP_FRAME)
        )
        T_fl = np.asarray(T_flange_lamp, np.float64)
        T_fc = np.asarray(T_flange_camera, np.float64)
        self.T_flange_lamp = T_fl
        self.T_flange_camera = T_fc
        flange = placement
        self.lamp_frame = m.addFrame(
            pin.Frame("lamp", parent, flange * _se3(T_fl), pin.FrameType.OP_FRAME)
        )
        self.camera_frame = m.addFrame(
            pin.Frame("camera", parent, flange * _se3(T_fc), pin.FrameType.OP_FRAME)
        )
        self.model = m
        self.data = m.createData()
        self.lower = np.asarray(spec.lower, np.float64)
        self.upper = np.asarray(spec.upper, np.float64)
        self.max_vel = np.asarray(spec.max_vel, np.float64)
        self.max_acc = np.asarray(spec.max_acc, np.float64)

        g = pin.GeometryModel()
        r = spec.link_radius_m
        link_of: list[int] = []
        if spec.meshes:
            link_of = self._add_meshes(g, joint_ids)
        for i in range(6 if not spec.meshes else 0):
            # collision geometry: a capsule along each DH segment of a link, in its joint's frame
            jid = joint_ids[i]
            a, d = dh["a"][i], dh["d"][i]
            # the segment from this joint's origin along z by d, then along the rotated x by a
            segs = []
            ct, st = np.cos(theta[i]), np.sin(theta[i])
            if abs(d) > 1e-6:
                segs.append((np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, d])))
            if abs(a) > 1e-6:
                segs.append((np.array([0.0, 0.0, d]), np.array([a * ct, a * st, d])))
            for s_i, (p0, p1) in enumerate(segs):
                length = float(np.linalg.norm(p1 - p0))
                axis = (p1 - p0) / length
                rot = _rotation_z_to(axis)
                place = pin.SE3(rot, (p0 + p1) / 2)
                obj = pin.GeometryObject(
                    f"link{i + 1}_{s_i}", jid, place, coal.Capsule(r[i], length)
                )
                g.addGeometryObject(obj)
                link_of.append(i)
        # the lamp housing: a cylinder behind the lamp's disc, along tool z
        lamp_place = (
            flange * _se3(T_fl) * pin.SE3(np.eye(3), np.array([0.0, 0.0, -lamp_length_m / 2]))
        )
        g.addGeometryObject(
            pin.GeometryObject(
                "lamp", joint_ids[5], lamp_place, coal.Cylinder(lamp_diameter_m / 2, lamp_length_m)
            )
        )
        link_of.append(6)
        cam_place = flange * _se3(T_fc) * pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.0125]))
        g.addGeometryObject(
            pin.GeometryObject("camera", joint_ids[5], cam_place, coal.Box(0.09, 0.025, 0.025))
        )
        link_of.append(7)
        self.geom = g
        self.link_of = tuple(link_of)  # 0..5 links, 6 lamp, 7 camera
        # self-collision pairs: bodies more than one joint apart (the lamp and camera ride on
        # the flange, so they are checked against links 1 to 4)
        for ia in range(len(link_of)):
            for ib in range(ia + 1, len(link_of)):
                la, lb = link_of[ia], link_of[ib]
                body_a, body_b = min(la, 5), min(lb, 5)
                if abs(body_a - body_b) > 1 or ({la, lb} & {6, 7} and min(la, lb) <= 3):
                    if {la, lb} == {6, 7}:
                        continue
                    g.addCollisionPair(pin.CollisionPair(ia, ib))
        self.geom_data = pin.GeometryData(g)

    def __reduce__(self) -> tuple[type[ArmModel], tuple[Any, ...]]:  # noqa: D105
        return (ArmModel, self._args)

    def _add_meshes(self, g: Any, joint_ids: list[int]) -> list[int]:  # g: pin.GeometryModel
        """example-robot-data's UR10 collision meshes, moved onto this model's DH joints.

        Both models turn about the same physical axes, so each URDF link sits at a fixed
        placement in the DH joint frame of the same joint: found once at q = 0."""
        import pinocchio as pin

        urdf, share = ur10_urdf()
        um = pin.buildModelFromUrdf(urdf)
        ug = pin.buildGeomFromUrdf(um, urdf, pin.GeometryType.COLLISION, package_dirs=[share])
        ud = um.createData()
        q0 = np.zeros(6)
        pin.forwardKinematics(um, ud, q0)
        pin.forwardKinematics(self.model, self.data, q0)
        to_dh = _se3(np.linalg.inv(T_URDF_DH))
        link_of = []
        for obj in ug.geometryObjects:
            uj = obj.parentJoint
            if uj == 0:
                continue  # the base mesh: the mounting, not a moving link
            dj = joint_ids[uj - 1]
            world = to_dh * ud.oMi[uj] * obj.placement
            place = self.data.oMi[dj].inverse() * world
            mesh = pin.GeometryObject(obj.name, dj, place, obj.geometry)
            g.addGeometryObject(mesh)
            link_of.append(uj - 1)
        return link_of

    def forward(self, q: NDArray[np.float64]) -> None:
        """Update every frame placement for configuration ``q``."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, np.float64))

    def poses(self, q: NDArray[np.float64], frame: str = "lamp") -> NDArray[np.float64]:
        """(N, 4, 4) poses of ``frame`` for (N, 6) configurations: the DH chain, compiled
        (``planning.fk_kernel``; :func:`dh_forward_batch` is its numpy reference)."""
        from planning.fk_kernel import dh_chain

        tail = {"lamp": self.T_flange_lamp, "camera": self.T_flange_camera}.get(frame, np.eye(4))
        dh = self.spec.dh
        qq = np.ascontiguousarray(np.atleast_2d(np.asarray(q, np.float64)) + self.theta)
        return dh_chain(
            qq,
            np.asarray(dh["a"], np.float64),
            np.asarray(dh["d"], np.float64),
            np.asarray(dh["alpha"], np.float64),
            np.ascontiguousarray(tail, np.float64),
        )

    def pose(self, q: NDArray[np.float64], frame: str = "lamp") -> NDArray[np.float64]:
        """4x4 pose of ``frame`` ('flange', 'lamp' or 'camera') in the base frame."""
        fid = {"flange": self.flange_frame, "lamp": self.lamp_frame, "camera": self.camera_frame}[
            frame
        ]
        self.forward(q)
        return np.array(self.data.oMf[fid].homogeneous, np.float64)  # a copy


def _rotation_z_to(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """A rotation taking z to ``axis`` (unit)."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    c = float(z @ axis)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], np.float64)
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def dh_forward_batch(
    q: NDArray[np.float64], dh: Mapping[str, tuple[float, ...]] = UR10E_DH
) -> NDArray[np.float64]:
    """Base -> flange for many configurations at once: (N, 6) -> (N, 4, 4)."""
    q = np.atleast_2d(np.asarray(q, np.float64)) + dh_theta(dh)
    n = len(q)
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i in range(6):
        a, d, al = dh["a"][i], dh["d"][i], dh["alpha"][i]
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = np.cos(al), np.sin(al)
        m = np.zeros((n, 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, d
        m[:, 3, 3] = 1.0
        t = t @ m
    return t
