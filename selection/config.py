"""Typed, frozen parameters of cleaning-point selection, the paper's values as defaults."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from uvd.frozen import Frozen


class SelectionConfig(Frozen):
    """Algorithm 1: reach filter, SOR on the target, voxel grids, buffer; plus normals."""

    max_reach_m: float = Field(1.3, gt=0.0, le=10.0)  # UR10e: 1300 mm
    reach_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sor_method: Literal["image", "exact"] = "image"
    sor_nb_neighbors: int = Field(300, ge=1, le=5000)
    sor_std_ratio: float = Field(2.0, gt=0.0, le=10.0)
    sor_window_px: int = Field(9, ge=1, le=50)
    sor_refine_band: float = Field(0.03, ge=0.0, le=1.0)
    sor_calib_samples: int = Field(400, ge=0, le=100_000)
    voxel_target_m: float = Field(0.07, gt=0.0, le=1.0)
    voxel_nontarget_m: float = Field(0.01, gt=0.0, le=1.0)
    buffer_m: float | None = Field(None, gt=0.0, le=1.0)
    #: what the buffer is taken from: 'objects' (what stands on or over the target: the
    #: fine-feature and non-target detections and anything above the target's plane; the
    #: surface's own edges, sides and the background are context) or 'nontarget-mask' (every
    #: point of the non-target mask: the paper's algebra)
    buffer_from: Literal["objects", "nontarget-mask"] = "objects"
    #: with ``buffer_from: objects``, a non-target point this far above the target's plane
    #: (and over the target) is an object though no detection covers it (m)
    object_min_height_m: float = Field(0.01, gt=0.0, le=0.5)
    #: a rail-like target (the prompt names a rail: perception/vocabulary.py): the cleaning
    #: points along its top bar's top, normals up, instead of Algorithm 1's voxels
    #: (selection/rail.py); False: Algorithm 1 for every target
    rail_tops: bool = True
    normal_radius_m: float = Field(0.035, gt=0.0, le=0.5)
    normal_max_window_px: int = Field(40, ge=2, le=200)
    seed: int = 0

    @model_validator(mode="after")
    def _voxels(self) -> SelectionConfig:
        if self.voxel_nontarget_m > self.voxel_target_m:
            raise ValueError("voxel_nontarget_m must not exceed voxel_target_m")
        return self

    @property
    def buffer(self) -> float:
        """The buffer distance: ``buffer_m``, or v_t as in the paper."""
        return self.voxel_target_m if self.buffer_m is None else self.buffer_m
