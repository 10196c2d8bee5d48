"""Typed, frozen parameters of a run: names, capture, status on Zenoh, the dry-run simulator."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, StringConstraints, ValidationInfo, field_validator

from drivers.config import KinematicsDeltas
from uvd.frozen import Frozen

#: site and robot names are Zenoh key chunks: no '/', '*', '$', '?' or '#'
Name = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
Vec3 = tuple[float, float, float]


class CaptureConfig(Frozen):
    """Where the wrist camera looks from for the capture (solved by IK each run)."""

    look_from_m: Vec3 = (0.35, 0.0, 0.75)
    look_at_m: Vec3 = (0.8, 0.0, 0.0)
    max_attempts: int = Field(3, ge=1, le=10, description="captures tried while no target is found")
    # multi-view (issue 21): further wrist-camera views chosen over the first view's target,
    # fused into one voxel map before selection; off: one frame, as before
    multi_view: bool = False
    max_views: int = Field(4, ge=1, le=12, description="views per capture with multi_view on")
    min_gain_m2: float = Field(
        0.01, ge=0.0, le=10.0, description="no further view when less unseen area is left, m^2"
    )
    # the next view is chosen from a depth-only scout of this one (geometric detector, the
    # perception process) while the view's full perception runs during the move
    pipelined: bool = Field(
        True, description="perceive each view during the move to the next (multi_view)"
    )


class RunConfig(Frozen):
    site: Name = "site"
    robot_name: Name = "uvd-01"
    prompt: str = Field("white table", min_length=1)
    runs_dir: str = Field("runs", min_length=1)
    tick_hz: float = Field(20.0, ge=5.0, le=200.0)
    planner_process: bool = Field(
        True, description="plan in a child process (false: a thread of the run's own process)"
    )
    perception_process: bool = Field(
        True,
        description="perceive and select in a child process (false: a thread of the run's own)",
    )
    heartbeat_timeout_s: float = Field(0.5, gt=0.05, le=5.0)
    max_replans: int = Field(1, ge=0, le=5)
    min_cleaning_points: int = Field(1, ge=1, le=100000)
    arming_delay_s: float = Field(
        8.0, ge=0.0, le=120.0, description="warning output on, lamp off, before the lamp's stream"
    )
    max_lamp_on_s: float = Field(
        1800.0,
        gt=0.0,
        le=36000.0,
        description="lamp-on time per run, s (a resume counts what the run had on before)",
    )
    capture: CaptureConfig = CaptureConfig()


class ZenohConfig(Frozen):
    """Zenoh session settings. The defaults are Zenoh's own peer defaults (multicast
    scouting), so any Zenoh client on the machine or segment sees the status unconfigured."""

    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ()  # e.g. ["tcp/10.0.0.2:7447"]: a fleet's router
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    config_file: str | None = (
        None  # a Zenoh JSON5 config (TLS, access control); the keys above override it
    )


class StatusConfig(Frozen):
    enabled: bool = True
    required: bool = False  # true: a run does not start without its status session
    rate_hz: float = Field(
        20.0, ge=10.0, le=100.0, description="status messages per second during motion"
    )
    idle_rate_hz: float = Field(
        1.0, gt=0.0, le=10.0, description="otherwise (plus one per transition)"
    )
    zenoh: ZenohConfig = ZenohConfig()
    # uvd dashboard: a file holding the operators' bearer token for remote abort (16+
    # characters); none: the dashboard sends no abort
    dashboard_token_file: str | None = None


class SimSceneConfig(Frozen):
    """The simulated camera's scene: a table top with an ear thermometer, a phone and glasses."""

    table_size_m: tuple[float, float] = (0.6, 1.2)
    table_center_m: tuple[float, float] = (0.8, 0.0)
    table_top_z_m: float = 0.0
    objects: bool = True
    # 'table': the table above; 'wide table' (1.2 x 0.6 m, objects to both ends) and 'bed
    # side rail' (2 m): fixed scenes larger than one frame (drivers/sim_scenes.py, issue 21)
    kind: Literal["table", "wide table", "bed side rail"] = "table"

    @field_validator("table_size_m")
    @classmethod
    def _size(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.1 <= s <= 3.0 for s in v):
            raise ValueError("each side must be 0.1 to 3.0 m")
        return v


Matrix4 = tuple[tuple[float, float, float, float], ...]


def _rigid4(v: Matrix4) -> Matrix4:
    t = np.asarray(v, np.float64)
    if (
        t.shape != (4, 4)
        or not np.allclose(t[3], [0, 0, 0, 1])
        or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6)
        or np.linalg.det(t[:3, :3]) < 0
    ):
        raise ValueError("must be a rigid transform: 4 rows of 4, a rotation, last row 0 0 0 1")
    return v


class BoardConfig(Frozen):
    """The ChArUco board (OpenCV's ``cv2.aruco.CharucoBoard``): squares across (x) and down
    (y), the sides of a square and of a marker (m), the ArUco dictionary, and OpenCV's
    pre-4.6 pattern (``legacy_pattern``: boards printed from older OpenCV or from calib.io
    with an even number of rows)."""

    squares_x: int = Field(9, ge=3, le=40)
    squares_y: int = Field(6, ge=3, le=40)
    square_m: float = Field(0.03, gt=0.005, le=0.3)
    marker_m: float = Field(0.022, gt=0.003, le=0.3)
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False

    @field_validator("dictionary")
    @classmethod
    def _dictionary(cls, v: str) -> str:
        from perception.charuco import DICTIONARIES

        if v not in DICTIONARIES:
            raise ValueError(
                f"'{v}' is not an ArUco dictionary (allowed: {', '.join(DICTIONARIES)})"
            )
        return v

    @field_validator("marker_m")
    @classmethod
    def _marker(cls, v: float, info: ValidationInfo) -> float:
        sq = info.data.get("square_m")
        if sq is not None and v >= sq:
            raise ValueError(f"must be smaller than square_m ({sq})")
        return v


class CalibrationConfig(Frozen):
    """``uvd calibrate``: the board, where it roughly lies, the viewpoints and the checks."""

    board: BoardConfig = BoardConfig()
    board_center_m: Vec3 = (0.8, 0.0, 0.0)  # the board's centre, roughly (base frame, m)
    views: int = Field(15, ge=5, le=60, description="viewpoints of uvd calibrate hand-eye")
    distance_m: tuple[float, float] = (0.33, 0.52)  # camera to board centre, range
    tilt_deg: tuple[float, float] = (12.0, 38.0)  # view direction off the board's normal
    roll_deg: float = Field(40.0, ge=0.0, le=90.0)  # about the optical axis, +/-
    min_corners: int = Field(12, ge=4, le=1000)  # a view with fewer is left out
    max_reprojection_px: float = Field(1.0, gt=0.0, le=10.0)  # a view above is left out
    min_views: int = Field(5, ge=3, le=60)  # usable views the solvers need
    min_rotation_spread_deg: float = Field(10.0, gt=0.0, le=90.0)  # about a second axis
    settle_s: float = Field(0.3, ge=0.0, le=5.0)  # the arm still this long before a capture
    # the calibration's moves at this share of planning.velocity_scale (near a board, and
    # a driver delayed by a loaded machine then jumps less between servo targets)
    velocity_scale: float = Field(0.5, gt=0.0, le=1.0)
    check_views: int = Field(3, ge=2, le=20)  # uvd calibrate check
    check_max_mm: float = Field(2.0, gt=0.0, le=100.0)  # corner spread over: exit 3
    # camera.mount fixed: the board on the flange, roughly (flange <- board frame: origin at
    # the outer corner of the first square, z into the board; default: the 9 x 6 board
    # centred on the flange's axis 10 mm out, facing out), and how far in front of the
    # camera its centre is held (m)
    T_flange_board: Matrix4 = (
        (1.0, 0.0, 0.0, -0.135),
        (0.0, -1.0, 0.0, 0.09),
        (0.0, 0.0, -1.0, 0.01),
        (0.0, 0.0, 0.0, 1.0),
    )
    fixed_distance_m: float = Field(0.45, gt=0.1, le=2.0)

    @field_validator("distance_m", "tilt_deg")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 <= v[0] <= v[1]:
            raise ValueError("must be [low, high] with 0 <= low <= high")
        return v

    @field_validator("T_flange_board")
    @classmethod
    def _board_mount(cls, v: Matrix4) -> Matrix4:
        return _rigid4(v)


class MethodResidual(Frozen):
    rotation_deg: float
    translation_mm: float


class CalibrationResult(Frozen):
    """What ``uvd calibrate`` wrote with the mount (a record; nothing reads it to plan)."""

    date: str
    mount: Literal["wrist", "fixed"] = "wrist"
    method: str
    dry_run: bool = False
    views_used: int
    views_left_out: tuple[str, ...] = ()
    residual_rotation_deg: float
    residual_translation_mm: float
    board_spread_mm: float  # max over corners of their base-frame spread across views
    methods: dict[str, MethodResidual] = {}


class SimConfig(Frozen):
    """A dry run: the controller simulator and the simulated camera."""

    host: str = "127.0.0.1"
    fault_port: int = Field(30099, ge=1024, le=65535)
    scene: SimSceneConfig = SimSceneConfig()
    camera_noise: bool = True
    seed: int = 0
    # the simulator's controller loop is Python, sharing the CPU with perception and the
    # driver: its state can pause tens of ms where a real controller's never does. A dry
    # run therefore tolerates these instead of robot.stale_state_s / robot.watchdog_hz
    # (5 Hz, 200 ms, since 2026-12-15: dry runs on a 2-core VM saw the driver starved ~150 ms
    # at a stream's start, which a 10 Hz watchdog turned into false program-stopped and
    # tracking FAULTs; a real run sets robot.watchdog_hz, 25 Hz, on the controller)
    stale_state_s: float = Field(0.2, ge=0.01, le=1.0)
    watchdog_hz: float = Field(5.0, ge=2.0, le=500.0)
    speed_slider: float = Field(1.0, gt=0.0, le=1.0, description="the pendant slider at start")
    remote_control: bool = True
    kinematics: KinematicsDeltas | None = None  # the simulated arm's calibration deltas
    # the simulated wrist camera's true mount (flange <- optical frame, 4 rows of 4); null:
    # planning.T_flange_camera (the simulator's camera sits where uvd's model says)
    T_flange_camera_true: Matrix4 | None = None
    # where the simulated calibration board really lies: calibration.board_center_m moved
    # by this (m, base frame) and turned by board_yaw_deg about z (the rough pose is rough)
    board_offset_m: Vec3 = (0.012, -0.008, 0.0)
    board_yaw_deg: float = Field(4.0, ge=-180.0, le=180.0)
    # camera.mount fixed: where the simulated fixed camera really is (null:
    # camera.T_base_camera) and the board really sits on the flange (null:
    # calibration.T_flange_board); 4 rows of 4
    T_base_camera_true: Matrix4 | None = None
    T_flange_board_true: Matrix4 | None = None
    # the simulated board's ArUco dictionary (null: calibration.board.dictionary): a board
    # that is not the one the config names
    board_dictionary: str | None = None

    @field_validator("board_dictionary")
    @classmethod
    def _sim_dictionary(cls, v: str | None) -> str | None:
        return None if v is None else BoardConfig._dictionary(v)

    @field_validator("T_flange_camera_true", "T_base_camera_true", "T_flange_board_true")
    @classmethod
    def _true_mount(cls, v: Matrix4 | None) -> Matrix4 | None:
        return None if v is None else _rigid4(v)

    @field_validator("host")
    @classmethod
    def _loopback(cls, v: str) -> str:
        if not v.startswith("127."):
            raise ValueError("the simulator listens on loopback addresses only (127.x.y.z)")
        return v
