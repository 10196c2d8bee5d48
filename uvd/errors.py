"""One error hierarchy for the whole product.

Third-party failures are turned into these at the boundary. The CLI prints ``str(error)``
as one line and exits with :attr:`UvdError.exit_code`; it never shows a traceback for them.
"""

from __future__ import annotations


class UvdError(Exception):
    """Base of every error uvd raises on purpose."""

    exit_code: int = 1


class ConfigError(UvdError):
    """A configuration file or value is missing, malformed or out of range (exit 2)."""

    exit_code = 2


class FrameError(UvdError):
    """An RGB-D frame could not be loaded or is unusable (exit 2: it is the user's input)."""

    exit_code = 2


class ModelFileError(ConfigError):
    """A model file named in the config is missing or does not match its checksum."""


class PerceptionError(UvdError):
    """Detection, segmentation or cloud extraction failed."""


class SelectionError(UvdError):
    """Cleaning-point selection got inputs it cannot work with."""


class PlanningError(UvdError):
    """Planning failed: IK, path or time parameterisation."""


class DriverError(UvdError):
    """A hardware or simulator driver failed."""
