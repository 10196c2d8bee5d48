"""The run's camera sources behind :class:`drivers.protocols.Camera`: the simulated camera
(dry runs), a live D435i (real runs) and a recorded frame (dry runs and tools). The pose is
passed to each capture (the wrist camera's, from the arm's joints), never set on the camera.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from uvd.frame import RgbdFrame


class SimulatedSource:
    """The simulated camera over a hospital-table scene; ``fixed_pose``: a fixed camera's
    pose (None: the pose comes with each capture)."""

    def __init__(
        self,
        table_center_m: tuple[float, float],
        table_top_z_m: float,
        table_size_m: tuple[float, float],
        objects: bool,
        width: int,
        height: int,
        noise: bool,
        seed: int,
        fixed_pose: NDArray[np.float64] | None = None,
    ):
        from drivers.sim_camera import SimulatedCamera, d435_intrinsics, hospital_table_scene

        self.fixed_pose = fixed_pose
        self.cam = SimulatedCamera(
            scene=hospital_table_scene(table_center_m, table_top_z_m, table_size_m, objects),
            intrinsics=d435_intrinsics(width, height),
            noise=noise,
            seed=seed,
        )

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        pose = T_base_camera if T_base_camera is not None else self.fixed_pose
        return self.cam.capture(None if pose is None else np.asarray(pose, np.float64))

    def close(self) -> None:
        pass


class RealSenseSource:
    """A live D435i (pyrealsense2); connects on construction."""

    def __init__(
        self,
        width: int,
        height: int,
        filters: tuple[str, ...],
        serial: str | None,
        fixed_pose: NDArray[np.float64] | None = None,
    ):
        from drivers.realsense import RealSenseCamera, RealSenseConfig

        self.fixed_pose = fixed_pose
        self.rs = RealSenseCamera(
            RealSenseConfig(width=width, height=height, filters=filters, serial=serial)
        )
        self.rs.connect()

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        return self.rs.capture(T_base_camera if T_base_camera is not None else self.fixed_pose)

    def close(self) -> None:
        self.rs.disconnect()


class FileSource:
    """A recorded frame (an organized .pcd or a frame folder), loaded at each capture."""

    def __init__(self, path: Path, fixed_pose: NDArray[np.float64] | None = None):
        self.path, self.fixed_pose = path, fixed_pose

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        from drivers.frame_files import load_frame

        pose = T_base_camera if T_base_camera is not None else self.fixed_pose
        return load_frame(self.path, T_base_camera=pose)

    def close(self) -> None:
        pass
