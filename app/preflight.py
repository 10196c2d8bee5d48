"""What a run checks before anything moves, and the per-cycle checks it hands the driver.

Preflight (at CONNECT, real and dry): robot mode RUNNING (brakes released), safety mode
NORMAL, remote control on, the speed slider at 100%, the controller's TCP offset and
payload as uvd set them (``planning.T_flange_lamp``, ``robot.payload_kg``,
``robot.payload_cog_m``), the controller's serial number (a dry run: the nonce its own
simulator was started with; a real run: ``robot.serial`` when set), and the controller's
reported TCP pose against uvd's forward kinematics of the same joint angles: more than
``robot.max_kinematics_error_m`` apart means the arm's calibrated kinematics are not uvd's
model. Each failed item is one line naming it and what to do; the run then ends FAULT
``preflight`` with nothing moved.

:func:`stream_checks` builds the driver's :class:`~drivers.arm.StreamChecks`: the lamp gate
(:class:`uvd.lamp_rule.LampGate`: uvd's DH with ``robot.kinematics``, the flange -> lamp
transform, the plan's targets and the planner's tolerances), the tracking bound and window,
and the TCP and payload to set.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from app.config import UvdConfig
from drivers.arm import Preflight, StreamChecks, servo_lag_s
from uvd.lamp_rule import LampGate, dh_lamp

if TYPE_CHECKING:
    from planning.robot import ArmModel, ArmSpec

#: UR's "base" frame is the DH base turned by pi about z.
T_BASE_DH = np.diag([-1.0, -1.0, 1.0, 1.0])


def pose_vector(t: NDArray[np.float64]) -> tuple[float, ...]:
    """4x4 -> [x, y, z, rx, ry, rz] (UR's pose form: position and rotation vector)."""
    rv = Rotation.from_matrix(t[:3, :3]).as_rotvec()
    return (*(float(v) for v in t[:3, 3]), *(float(v) for v in rv))


def pose_matrix(p: tuple[float, ...]) -> NDArray[np.float64]:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(np.asarray(p[3:6], np.float64)).as_matrix()
    t[:3, 3] = p[:3]
    return t


def arm_spec_of(cfg: UvdConfig) -> ArmSpec:
    """The arm the run drives: ``planning.robot``'s nominal DH plus ``robot.kinematics``
    (a UR calibration's deltas), the one model the planner, the preflight and the lamp
    gate all use."""
    from planning.robot import arm_spec

    spec = arm_spec(cfg.planning.robot)
    k = cfg.robot.kinematics
    if k is None:
        return spec
    return spec.calibrated(k.delta_a, k.delta_d, k.delta_alpha, k.delta_theta)


def arm_model(cfg: UvdConfig) -> ArmModel:
    """The planner's model of the arm the run drives (:func:`arm_spec_of`), with the lamp
    and camera of ``planning``: :func:`planning.planner.build_arm` with the calibration."""
    from planning.robot import ArmModel

    pc = cfg.planning
    return ArmModel(
        arm_spec_of(cfg),
        np.asarray(pc.T_flange_lamp, np.float64),
        np.asarray(pc.T_flange_camera, np.float64),
        pc.lamp_diameter_m,
        pc.lamp_length_m,
    )


def uvd_dh(cfg: UvdConfig) -> tuple[NDArray[np.float64], ...]:
    """uvd's DH model of the arm (:func:`arm_spec_of`): a, d, alpha, theta, (6,) each."""
    from planning.robot import dh_theta

    dh = arm_spec_of(cfg).dh
    a, d, al = (np.asarray(dh[k], np.float64) for k in ("a", "d", "alpha"))
    return a, d, al, dh_theta(dh)


def tcp_offset(cfg: UvdConfig) -> tuple[float, ...]:
    return pose_vector(np.asarray(cfg.planning.T_flange_lamp, np.float64))


def stream_checks(
    cfg: UvdConfig,
    dry: bool,
    targets: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
) -> StreamChecks:
    """The driver's per-cycle checks; ``targets`` (points, outward normals (N, 3)): the
    plan's, for the lamp gate (None: a motion with the lamp off, e.g. the home move)."""
    r = cfg.robot
    stale = cfg.sim.stale_state_s if dry else r.stale_state_s
    # the arm is on the commanded path about one servo time constant behind: allow three,
    # plus a controller pause up to the stale-state bound
    window = 3.0 * servo_lag_s(r.servo_lookahead_s, r.servo_gain) + stale
    gate = None
    if targets is not None:
        a, d, al, th = uvd_dh(cfg)
        pc = cfg.planning
        pts, nrm = (np.ascontiguousarray(x, np.float64) for x in targets)
        gate = LampGate(
            a,
            d,
            al,
            th,
            np.asarray(pc.T_flange_lamp, np.float64),
            pts,
            nrm,
            pc.standoff_m,
            pc.lamp_on_tolerance_m,
            pc.lamp_on_angle_deg,
            lateral_reach(cfg, pts, nrm),
        )
    return StreamChecks(
        gate=gate,
        track_tol_rad=r.track_tol_rad,
        track_window_s=window,
        tcp=tcp_offset(cfg),
        payload_kg=r.payload_kg,
        payload_cog_m=r.payload_cog_m,
    )


def lateral_reach(
    cfg: UvdConfig, points: NDArray[np.float64], normals: NDArray[np.float64]
) -> float:
    """The planner's lateral reach of the lamp-on rule (its strokes' largest gap):
    ``planning.stroke_max_gap_m``, else 1.6 times the median nearest-neighbour distance of
    the lamp positions (0.1 m for a single point), as ``planning.planner.visiting_order``."""
    if cfg.planning.stroke_max_gap_m is not None:
        return float(cfg.planning.stroke_max_gap_m)
    if len(points) < 2:
        return 0.1
    from scipy.spatial import cKDTree

    lamp = points + cfg.planning.standoff_m * normals
    nn, _ = cKDTree(lamp).query(lamp, k=2)
    return 1.6 * float(np.median(nn[:, 1]))


def preflight_problems(cfg: UvdConfig, pf: Preflight, expected_serial: str | None) -> list[str]:
    """Each failed preflight item as one line naming it and what to do (empty: all pass)."""
    out: list[str] = []
    if pf.robot_mode != 7:
        out.append(
            f"robot mode {pf.robot_mode}, not RUNNING: power the arm on and release the brakes "
            "on the pendant"
        )
    if pf.safety_mode != 1:
        out.append(
            f"safety mode {pf.safety_mode}, not NORMAL: clear the stop on the pendant "
            "(inspect its cause first)"
        )
    if pf.remote_control is None:
        out.append(
            f"remote control: the dashboard did not answer ({pf.detail.get('dashboard', '?')}): "
            "check the network and port 29999"
        )
    elif not pf.remote_control:
        out.append("remote control is off: switch the pendant to Remote Control")
    if pf.speed_slider < 0.999:
        out.append(
            f"speed slider at {100 * pf.speed_slider:.0f}%: set it to 100% on the pendant "
            "(the plan's timing and dose assume full speed)"
        )
    if expected_serial is not None and pf.serial != expected_serial:
        out.append(
            f"controller serial {pf.serial!r}, expected {expected_serial!r}: this is not the "
            "controller the run is configured for (robot.serial / robot.host)"
        )
    want_tcp = np.asarray(tcp_offset(cfg))
    if pf.tcp_offset is None:
        out.append(
            f"TCP and payload could not be set ({pf.detail.get('tcp', 'no answer')}): "
            "check remote control and that no other program runs"
        )
        return out
    if np.abs(np.asarray(pf.tcp_offset) - want_tcp).max() > 1e-5:
        out.append(
            f"TCP offset {list(np.round(pf.tcp_offset, 4))} is not planning.T_flange_lamp "
            f"{list(np.round(want_tcp, 4))}: set the TCP in the installation or let uvd set it"
        )
    if abs(pf.payload_kg - cfg.robot.payload_kg) > 1e-3 or (
        np.abs(np.asarray(pf.payload_cog_m) - np.asarray(cfg.robot.payload_cog_m)).max() > 1e-4
    ):
        out.append(
            f"payload {pf.payload_kg:g} kg at {list(pf.payload_cog_m)} is not robot.payload_kg "
            f"{cfg.robot.payload_kg:g} at {list(cfg.robot.payload_cog_m)}: set it on the pendant"
        )
    err_m, err_deg = kinematics_error(cfg, pf.q, pf.tcp_pose)
    if err_m > cfg.robot.max_kinematics_error_m:
        out.append(
            f"kinematics: the controller's TCP pose is {1000 * err_m:.1f} mm ({err_deg:.2f} deg) "
            f"from uvd's model of the same joint angles (allowed "
            f"{1000 * cfg.robot.max_kinematics_error_m:.1f} mm): the arm's calibration is not "
            "the nominal DH; give uvd its calibration as robot.kinematics (delta_a, delta_d, "
            "delta_alpha, delta_theta from the controller's calibration file)"
        )
    return out


def kinematics_error(
    cfg: UvdConfig, q: tuple[float, ...], tcp_pose: tuple[float, ...]
) -> tuple[float, float]:
    """Distance (m) and angle (deg) between the controller's TCP pose and uvd's FK."""
    a, d, al, th = uvd_dh(cfg)
    ours = T_BASE_DH @ dh_lamp(
        np.asarray(q, np.float64), a, d, al, th, np.asarray(cfg.planning.T_flange_lamp)
    )
    theirs = pose_matrix(tcp_pose)
    dist = float(np.linalg.norm(ours[:3, 3] - theirs[:3, 3]))
    c = (np.trace(ours[:3, :3].T @ theirs[:3, :3]) - 1.0) / 2.0
    return dist, float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
