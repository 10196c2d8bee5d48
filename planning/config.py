"""Typed, frozen parameters of planning."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from uvd.frozen import Frozen

Matrix4 = tuple[tuple[float, float, float, float], ...]


def _translation(x: float, y: float, z: float) -> Matrix4:
    return ((1.0, 0.0, 0.0, x), (0.0, 1.0, 0.0, y), (0.0, 0.0, 1.0, z), (0.0, 0.0, 0.0, 1.0))


class BoxObstacle(Frozen):
    """A static box in the base frame: table slab, wall, mobile base."""

    name: str
    size_m: tuple[float, float, float]
    center_m: tuple[float, float, float]
    yaw_deg: float = 0.0

    @field_validator("size_m")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(v) <= 0:
            raise ValueError("every side must be > 0")
        return v

    def transform(self) -> np.ndarray:
        c, s = np.cos(np.radians(self.yaw_deg)), np.sin(np.radians(self.yaw_deg))
        t = np.eye(4)
        t[:2, :2] = [[c, -s], [s, c]]
        t[:3, 3] = self.center_m
        return t


class DoseConfig(Frozen):
    """UV dose: the lamp model, the dose to deliver, and how the dose map is sampled.

    ``required_mJ_cm2`` 10 stands for about a 3-log (99.9%) reduction of vegetative bacteria
    such as E. coli and S. aureus on clean, smooth surfaces under 254 to 275 nm UVC, the range
    of published UVC studies (some need up to twice that); bacterial spores (C. difficile)
    and some fungi need several times more. Set it for the organisms that matter.
    """

    enabled: bool = True
    required_mJ_cm2: float = Field(10.0, gt=0.0, le=10000.0)
    irradiance_mW_cm2: float = Field(
        4.0, gt=0.0, le=10000.0
    )  # on the lamp's axis at reference_distance_m
    reference_distance_m: float = Field(0.038, gt=0.0, le=2.0)
    sample_spacing_m: float = Field(
        0.01, ge=0.002, le=0.05
    )  # target surface samples of the dose map
    time_step_s: float = Field(0.04, ge=0.002, le=0.2)  # trajectory samples of the dose map
    margin: float = Field(1.01, ge=1.0, le=2.0)  # aim this much over the required dose
    max_iterations: int = Field(6, ge=0, le=20)  # speed corrections after the first dose map
    # how the strokes' speeds are set: 'lp' solves for every knot's speed at once (least lamp
    # time that doses every sample, a linear programme), then corrects; 'iterative' only
    # slows knots near samples under the dose, map after map
    speed_solver: Literal["lp", "iterative"] = "lp"
    #: the most dose an object sample (the non-target points the buffer is taken from,
    #: thinned as the target's samples) may get, as a share of required_mJ_cm2: a constraint
    #: of the linear programme, where coverage yields on a conflict; null (the default): no
    #: bound. Not on by default: measured on the kiosk scene (docs/benchmarks.md), 0.1 takes
    #: the free surface dosed at D from 60% to 15% while the objects' true dose only falls
    #: from 0.59 to 0.23 D (the lamp cannot hold 0.1 at its speed cap without switching off
    #: over an interval, which the programme does not do yet)
    object_max_fraction: float | None = Field(None, ge=0.0, le=10.0)
    #: with object_max_fraction: the programme may switch the lamp off over part of a stroke
    #: (flown at the speed cap there), so the bound holds where the cap alone cannot hold it
    lamp_off_intervals: bool = True
    #: the target samples that must get the dose: those farther than this from an object
    #: (the report's free surface: report.free_margin_m is 0.01) under the lamp's disc from a
    #: cleaning point, the programme deciding how the lamp doses what lies between the buffer
    #: and the objects; null (the default): the paper's rule, the samples the cleaning points
    #: stand for outside the selection buffer. Not the default: measured on the kiosk scene
    #: (docs/benchmarks.md, "coverage against spill"), 0.01 takes the free surface at D from
    #: 66% to 88% but the objects from 0.39 to 1.39 D and lamp time 2.2x: the lamp slows
    #: beside the objects. With object_max_fraction it is the frontier between the two.
    required_margin_m: float | None = Field(None, ge=0.0, le=0.5)
    #: the surface whose samples the dose is computed over: 'segmented' (the default), the
    #: target as the segmenter gave it less the detected objects, held to the perceived target
    #: (selection/dose_surface.py: the rim the mask algebra's erosion cuts off is real surface
    #: and is dosed, the lamp overhanging the edge); 'eroded': the eroded target cloud the
    #: cleaning points are chosen from (before 2026-12-24: the rim was never asked for)
    surface: Literal["segmented", "eroded"] = "segmented"


class PlanningConfig(Frozen):
    robot: Literal["ur10e", "ur10"] = "ur10e"
    T_flange_lamp: Matrix4 = _translation(0.0, 0.0, 0.12)
    T_flange_camera: Matrix4 = _translation(0.0, -0.085, 0.03)
    lamp_diameter_m: float = Field(0.125, gt=0.0, le=0.5)
    lamp_length_m: float = Field(0.08, gt=0.0, le=0.5)
    standoff_m: float = Field(0.038, ge=0.025, le=0.05)
    ordering: Literal["tsp", "zigzag"] = "tsp"
    max_lamp_speed_m_s: float = Field(0.10, gt=0.0, le=1.0)
    velocity_scale: float = Field(0.9, gt=0.0, le=1.0)
    acceleration_scale: float = Field(1.0, gt=0.0, le=1.0)
    max_jerk_rad_s3: float = Field(20.0, gt=0.0, le=1000.0)
    stroke_max_gap_m: float | None = Field(None, gt=0.0, le=1.0)  # None: 1.6 x the points' spacing
    stroke_max_joint_step_rad: float = Field(0.6, gt=0.0, le=6.3)
    retreat_m: float = Field(0.08, ge=0.0, le=0.5)
    #: strokes whose ends are this close (lamp positions, m) are joined by one straight move
    #: at the standoff, the lamp off, where the checker allows it and the footprint stays
    #: out of the buffer; 0: always retreat along the normal, travel, approach
    join_low_m: float = Field(0.12, ge=0.0, le=0.5)
    home_q: tuple[float, float, float, float, float, float] = (
        3.1416,
        -1.3,
        1.6,
        -1.87,
        -1.5708,
        0.0,
    )
    collision_resolution_m: float = Field(0.01, gt=0.0, le=0.2)
    check_step_rad: float = Field(0.01, gt=0.0, le=0.2)
    ompl_time_s: float = Field(1.0, gt=0.0, le=60.0)
    dose: DoseConfig = DoseConfig()
    sample_hz: float = Field(500.0, gt=0.0, le=2000.0)
    lamp_on_tolerance_m: float = Field(0.005, gt=0.0, le=0.05)
    lamp_on_angle_deg: float = Field(5.0, gt=0.0, le=45.0)
    obstacles: tuple[BoxObstacle, ...] = ()
    seed: int = 0

    @field_validator("T_flange_lamp", "T_flange_camera", mode="before")
    @classmethod
    def _rows(cls, v: Any) -> Any:
        """4 rows of 4, or the same 16 numbers flat, row-major (as calibration tools write)."""
        if not isinstance(v, (list, tuple)):
            return v
        if len(v) == 16 and not any(isinstance(x, (list, tuple)) for x in v):
            return tuple(tuple(v[4 * i : 4 * i + 4]) for i in range(4))
        # the config loader validates parsed JSON in strict mode: rows as tuples, as it would
        return tuple(tuple(r) if isinstance(r, list) else r for r in v)

    @field_validator("T_flange_lamp", "T_flange_camera")
    @classmethod
    def _rigid(cls, v: Matrix4) -> Matrix4:
        t = np.asarray(v, np.float64)
        if (
            t.shape != (4, 4)
            or not np.allclose(t[3], [0, 0, 0, 1])
            or not np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6)
        ):
            raise ValueError("must be a 4x4 rigid transform")
        return v
