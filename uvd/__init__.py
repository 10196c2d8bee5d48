"""Shared kernel of uvd: the error hierarchy, the RGB-D frame type and the version.

Every other package (``perception``, ``selection``, ``planning``, ``drivers``, ``app``) may
import from here; this package imports none of them.
"""

from uvd.errors import (
    ConfigError,
    DriverError,
    FrameError,
    ModelFileError,
    PerceptionError,
    PlanningError,
    SelectionError,
    UvdError,
)
from uvd.frame import CameraIntrinsics, RgbdFrame

__version__ = "0.1.0"

__all__ = [
    "CameraIntrinsics",
    "ConfigError",
    "DriverError",
    "FrameError",
    "ModelFileError",
    "PerceptionError",
    "PlanningError",
    "RgbdFrame",
    "SelectionError",
    "UvdError",
    "__version__",
]
