"""The simulated camera of a dry run, as the config describes it (``drivers.cameras``' source
over the configured scene, rendered from the camera's true mount when ``sim`` says it is off
uvd's belief). Used by ``uvd run --dry-run``, in the perception process when there is one."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig
from drivers.cameras import SimulatedSource


class SimCameraSource(SimulatedSource):
    """The simulated camera (``drivers.cameras``) as the config describes it; the pose is
    given per capture (the wrist camera's, from the arm), else ``camera.T_base_camera``."""

    def __init__(self, cfg: UvdConfig):
        sc = cfg.sim.scene
        fixed = cfg.camera.transform()
        super().__init__(
            sc.table_center_m,
            sc.table_top_z_m,
            sc.table_size_m,
            sc.objects,
            cfg.camera.width,
            cfg.camera.height,
            cfg.sim.camera_noise,
            cfg.sim.seed,
            None if fixed is None else np.asarray(fixed, np.float64),
        )
        if sc.kind != "table":  # a fixed scene larger than one frame (issue 21)
            from app.coverage import simulated_scene

            self.cam = dataclasses.replace(self.cam, scene=simulated_scene(cfg))
        # the simulated camera's true mount (sim.T_flange_camera_true, issue 18): the scene
        # is rendered from where the camera really is; the frame keeps the pose uvd believes
        true = cfg.sim.T_flange_camera_true
        self._mount_error = (
            None
            if true is None or cfg.camera.mount != "wrist"
            else np.linalg.inv(np.asarray(cfg.planning.T_flange_camera, np.float64))
            @ np.asarray(true, np.float64)
        )

    @property
    def scene(self) -> list[Any]:
        """The scene's objects (base frame): the true geometry a dry run's coverage uses."""
        return list(self.cam.scene)

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> Any:
        if T_base_camera is None or self._mount_error is None:
            return super().capture(T_base_camera)
        believed = np.asarray(T_base_camera, np.float64)
        frame = super().capture(believed @ self._mount_error)
        return dataclasses.replace(frame, T_base_camera=believed)
