"""robot.kinematics (a UR calibration's DH deltas) in the planner's model: the Pinocchio
model, its compiled FK, the DH reference and the driver's lamp gate agree on one arm."""

from __future__ import annotations

import numpy as np
import pytest

from app.config import load_config
from app.preflight import arm_model, uvd_dh
from drivers.config import KinematicsDeltas
from planning.robot import ArmSpec, dh_forward, dh_forward_batch
from uvd.lamp_rule import dh_lamp

DELTAS = KinematicsDeltas(
    delta_a=(0.001, -0.002, 0.0005, 0.0, 0.0, 0.0),
    delta_d=(0.0003, 0.0, 0.0, 0.001, -0.0004, 0.0002),
    delta_alpha=(0.001, 0.0, -0.002, 0.0005, 0.0, 0.001),
    delta_theta=(0.002, -0.001, 0.0015, 0.0, 0.003, -0.002),
)


def _cfg(kin: KinematicsDeltas | None):  # type: ignore[no-untyped-def]
    cfg = load_config("config/kiosk.yaml")
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"kinematics": kin})})


@pytest.mark.fast
def test_calibrated_spec_adds_the_deltas() -> None:
    nominal = ArmSpec()
    cal = nominal.calibrated(DELTAS.delta_a, DELTAS.delta_d, DELTAS.delta_alpha, DELTAS.delta_theta)
    for key, delta in (("a", DELTAS.delta_a), ("d", DELTAS.delta_d), ("alpha", DELTAS.delta_alpha)):
        np.testing.assert_allclose(
            np.subtract(cal.dh[key], nominal.dh[key]), delta, atol=1e-15, err_msg=key
        )
    np.testing.assert_allclose(cal.dh["theta"], DELTAS.delta_theta, atol=1e-15)
    assert "theta" not in nominal.dh  # the nominal table is left as it was


@pytest.mark.fast
def test_every_fk_of_the_calibrated_model_agrees() -> None:
    cfg = _cfg(DELTAS)
    arm = arm_model(cfg)
    q = np.random.default_rng(3).uniform(-3.0, 3.0, (40, 6))
    t_fl = np.asarray(cfg.planning.T_flange_lamp, np.float64)
    pin_lamp = np.array([arm.pose(qi, "lamp") for qi in q])
    # the DH reference, the compiled batch FK, and the lamp gate's FK (from uvd_dh)
    ref = np.array([dh_forward(qi, arm.spec.dh) @ t_fl for qi in q])
    np.testing.assert_allclose(pin_lamp, ref, atol=1e-12)
    np.testing.assert_allclose(arm.poses(q, "lamp"), pin_lamp, atol=1e-12)
    np.testing.assert_allclose(dh_forward_batch(q, arm.spec.dh) @ t_fl, pin_lamp, atol=1e-12)
    a, d, al, th = uvd_dh(cfg)
    gate = np.array([dh_lamp(qi, a, d, al, th, t_fl) for qi in q])
    np.testing.assert_allclose(gate, pin_lamp, atol=1e-12)


@pytest.mark.fast
def test_calibration_moves_the_planners_lamp() -> None:
    """Millimetre deltas move the model's lamp by millimetres: the planner plans for the
    calibrated arm, not the nominal one."""
    q = np.array([3.0, -1.2, 1.5, -1.9, -1.6, 0.3])
    nominal = arm_model(_cfg(None)).pose(q, "lamp")
    calibrated = arm_model(_cfg(DELTAS)).pose(q, "lamp")
    moved_mm = 1000 * float(np.linalg.norm(calibrated[:3, 3] - nominal[:3, 3]))
    assert 0.5 < moved_mm < 20.0
    np.testing.assert_allclose(
        arm_model(_cfg(None)).pose(q, "lamp"),
        dh_forward(q, ArmSpec().dh) @ np.asarray(_cfg(None).planning.T_flange_lamp),
        atol=1e-12,
    )


@pytest.mark.fast
def test_the_machine_plans_with_the_calibrated_model() -> None:
    from tests.app.test_machine import machine

    cfg = _cfg(DELTAS)
    m = machine(cfg)
    q = np.array([3.0, -1.2, 1.5, -1.9, -1.6, 0.3])
    np.testing.assert_allclose(m.arm_model.pose(q, "lamp"), arm_model(cfg).pose(q, "lamp"))
    assert m.arm_model.spec.dh["theta"] == DELTAS.delta_theta
    m.close()
