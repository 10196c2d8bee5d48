"""The controller simulator's own kinematics against uvd's planning model."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.ursim import kinematics as kin
from planning.robot import UR10E_DH, UR10E_MAX_VEL, dh_forward

pytestmark = pytest.mark.fast


def test_the_published_numbers_are_the_same_as_uvds_model() -> None:
    assert kin.DH_A == UR10E_DH["a"] and kin.DH_D == UR10E_DH["d"]
    assert kin.DH_ALPHA == UR10E_DH["alpha"]
    assert np.allclose(kin.MAX_VEL, UR10E_MAX_VEL)


def test_forward_kinematics_agree_with_planning() -> None:
    rng = np.random.default_rng(3)
    for q in rng.uniform(-np.pi, np.pi, (50, 6)):
        assert np.allclose(kin.flange_in_dh_base(q), dh_forward(q), atol=1e-12)


def test_flange_ik_round_trip_from_a_nearby_seed() -> None:
    rng = np.random.default_rng(4)
    for q in rng.uniform(-2.5, 2.5, (30, 6)):
        q[2] = np.sign(q[2]) * max(abs(q[2]), 0.4)  # away from the elbow singularity
        q[4] = np.sign(q[4]) * max(abs(q[4]), 0.4)  # and the wrist's
        target = kin.flange_in_dh_base(q)
        res = kin.solve_flange(target, q + rng.normal(0.0, 0.02, 6))
        assert res.ok
        assert np.allclose(kin.flange_in_dh_base(res.q), target, atol=1e-5)


def test_rotation_log_inverts_exp_including_near_pi() -> None:
    rng = np.random.default_rng(5)
    for _ in range(100):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = rng.uniform(0.0, np.pi - 1e-3)
        w = axis * ang
        assert np.allclose(kin.rotation_log(kin.rotation_exp(w)), w, atol=1e-7)
    w = np.array([0.0, 0.0, np.pi])
    assert np.allclose(kin.rotation_exp(kin.rotation_log(kin.rotation_exp(w))), kin.rotation_exp(w))
