from __future__ import annotations

import numpy as np
import pytest

from planning.robot import UR10E_MAX_VEL, ArmModel, ArmSpec, dh_forward

pytestmark = pytest.mark.fast


def arm() -> ArmModel:
    t = np.eye(4)
    t[2, 3] = 0.12
    c = np.eye(4)
    c[:3, 3] = [0.0, -0.08, 0.03]
    return ArmModel(ArmSpec(), t, c)


def test_forward_kinematics_matches_independent_dh() -> None:
    a = arm()
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = rng.uniform(-2 * np.pi, 2 * np.pi, 6)
        assert np.abs(a.pose(q, "flange") - dh_forward(q)).max() < 1e-9
        assert np.abs(a.pose(q, "lamp") - dh_forward(q) @ a.T_flange_lamp).max() < 1e-9
        assert np.abs(a.pose(q, "camera") - dh_forward(q) @ a.T_flange_camera).max() < 1e-9


def test_batched_poses_equal_the_numpy_chain_and_pinocchio() -> None:
    from planning.robot import dh_forward_batch

    a = arm()
    q = np.random.default_rng(3).uniform(-2 * np.pi, 2 * np.pi, (500, 6))
    ref = dh_forward_batch(q)
    for frame, tail in (
        ("flange", np.eye(4)),
        ("lamp", a.T_flange_lamp),
        ("camera", a.T_flange_camera),
    ):
        got = a.poses(q, frame)
        assert got.shape == (500, 4, 4) and np.abs(got - ref @ tail).max() < 1e-12
        assert np.abs(got[17] - a.pose(q[17], frame)).max() < 1e-9
    assert a.poses(q[0]).shape == (1, 4, 4) and a.poses(np.zeros((0, 6))).shape == (0, 4, 4)


def test_known_pose_at_zero() -> None:
    # at q = 0 the UR10e's flange sits at x = -(0.6127 + 0.57155), y = -(0.17415 + 0.11655)
    t = dh_forward(np.zeros(6))
    assert np.allclose(t[:3, 3], [-1.18425, -0.2907, 0.1807 - 0.11985], atol=1e-9)


def test_limits_and_geometry() -> None:
    a = arm()
    assert np.allclose(a.max_vel, UR10E_MAX_VEL)
    assert np.allclose(np.degrees(a.max_vel), [120, 120, 180, 180, 180, 180])
    # +-2 pi, but the elbow +-pi (past that its forearm meets the upper arm)
    turn = np.array([2, 2, 1, 2, 2, 2]) * np.pi
    assert np.allclose(a.upper, turn) and np.allclose(a.lower, -turn)
    names = [o.name for o in a.geom.geometryObjects]
    assert "lamp" in names and "camera" in names and sum(n.startswith("link") for n in names) == 6
    assert len(a.geom.collisionPairs) > 0


def test_ur10_meshes_follow_the_urdf() -> None:
    """The second model: UR10 (CB-series) DH kinematics with example-robot-data's meshes."""
    import pinocchio as pin

    from planning.robot import T_URDF_DH, arm_spec, ur10_urdf

    t = np.eye(4)
    t[2, 3] = 0.12
    a = ArmModel(arm_spec("ur10"), t, np.eye(4))
    urdf, share = ur10_urdf()
    um = pin.buildModelFromUrdf(urdf)
    ug = pin.buildGeomFromUrdf(um, urdf, pin.GeometryType.COLLISION, package_dirs=[share])
    ud, ugd = um.createData(), pin.GeometryData(ug)
    names = [o.name for o in ug.geometryObjects]
    # the geometries both models have (uvd adds the lamp and the camera): every arm link
    shared = [k for k, obj in enumerate(a.geom.geometryObjects) if obj.name in names]
    assert sum(a.geom.geometryObjects[k].name.endswith("_link_0") for k in shared) >= 6
    rng = np.random.default_rng(5)
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        assert np.abs(a.pose(q, "flange") - dh_forward(q, a.spec.dh)).max() < 1e-9
        pin.updateGeometryPlacements(um, ud, ug, ugd, q)
        pin.updateGeometryPlacements(a.model, a.data, a.geom, a.geom_data, q)
        for k in shared:
            name = a.geom.geometryObjects[k].name
            expected = np.linalg.inv(T_URDF_DH) @ ugd.oMg[names.index(name)].homogeneous
            assert np.abs(expected - a.geom_data.oMg[k].homogeneous).max() < 1e-9
