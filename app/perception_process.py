"""Perception and cleaning-point selection in a process of their own, beside the state machine.

Why: the machine ticks in one thread and ran perception and selection in a worker thread of
the same process, and both share Python's interpreter lock. The detectors, the segmenter's
pre- and post-processing, the mask algebra, the clouds and the selection's kernels hold that
lock in long library calls; on a loaded machine the worker is preempted while it holds the
lock and the tick waits out the worker's own wait for a CPU (mobile soak at load 4 to 20, issue
16: PERCEIVE ticks up to 939 ms of own time, CAPTURE's median 93 ms). In a child process
perception has an interpreter of its own; the worker thread only waits on a future.

The child is spawned before the first tick and loads the models at once (in the child), while
CONNECT and HOME run. The result comes back pickled (a 640x480 frame's result is about 12 MB:
13 ms to pickle, 9 ms to unpickle, measured). A child that dies is a
:class:`uvd.PerceptionError` and the next job starts a new one. ``run.perception_process:
false`` keeps both in the worker thread.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from app.plan_process import ChildProcess
from uvd.errors import PerceptionError

if TYPE_CHECKING:
    from app.config import UvdConfig
    from app.perceive import PerceptionResult, PerceptionStack, ScoutClouds, StackInfo
    from selection.pipeline import Selection
    from uvd.frame import RgbdFrame


# the child's own state: its configuration, the models and a dry run's camera, built once
_CFG: Any = None
_STACK: Any = None
_CAMERA: Any = None


#: The child's niceness: its models load beside the HOME stream, and the driver's loop (and
#: the simulator, in a dry run) comes first on a machine without SCHED_FIFO.
NICE = 10


def _init(cfg: UvdConfig) -> None:
    global _CFG
    _CFG = cfg
    try:
        os.nice(NICE)
    except OSError:  # not allowed here: the child runs at the parent's priority
        pass


_LOAD_MS: float | None = None  # the models' load time, until a perception reported it


def _stack() -> tuple[PerceptionStack, float]:
    """The child's models, and the ms their load took if no perception reported it yet."""
    global _STACK, _LOAD_MS
    if _STACK is None:
        from app.perceive import build_stack

        t0 = time.perf_counter()
        _STACK = build_stack(_CFG)
        _LOAD_MS = (time.perf_counter() - t0) * 1e3
    return _STACK, _LOAD_MS or 0.0


def _load(camera: bool) -> float:
    if camera:
        _sim_camera()
    return _stack()[1]


def _sim_camera() -> Any:
    global _CAMERA
    if _CAMERA is None:
        from app.sim_source import SimCameraSource

        _CAMERA = SimCameraSource(_CFG)
    return _CAMERA


def _perceive(frame: RgbdFrame, prompt: str) -> tuple[PerceptionResult, StackInfo, float]:
    from app.perceive import perceive

    global _LOAD_MS
    stack, load_ms = _stack()
    _LOAD_MS = None  # reported once
    return perceive(frame, prompt, stack, _CFG), stack.info(), load_ms


def _scout(frame: RgbdFrame, prompt: str) -> ScoutClouds:
    from app.perceive import scout

    return scout(frame, prompt, _stack()[0], _CFG)


def _capture(T_base_camera: NDArray[np.float64] | None) -> tuple[RgbdFrame, float]:
    """A dry run's simulated frame (its ray casting holds the interpreter lock 100 ms and
    more), and the ms the capture took."""
    cam = _sim_camera()
    t0 = time.perf_counter()
    frame = cam.capture(T_base_camera)
    return frame, (time.perf_counter() - t0) * 1e3


def _select(result: PerceptionResult) -> tuple[Selection, float]:
    from app.select_stage import select

    return select(result, _CFG)


class PerceptionProcess(ChildProcess):
    """``perceive(frame)`` and ``select(result)``, computed in a child process; each blocks
    the calling (worker) thread only, which waits on the child without the interpreter lock."""

    def __init__(self, cfg: UvdConfig, load: bool = True, sim_camera: bool = False) -> None:
        """``load``: start the child now and load the models (and with ``sim_camera`` build
        the dry run's simulated camera) in it, in the background."""
        self._cfg = cfg
        self.last_capture_ms: float | None = None
        super().__init__(_init, (cfg,))
        if load:
            self._submit_in_background(_load, sim_camera)

    def perceive(self, frame: RgbdFrame) -> tuple[PerceptionResult, StackInfo, float]:
        """The frame's perception, the models' description, and the ms the models took to
        load (with the first perception only; 0 after)."""
        return self.perceive_later(frame)()

    def perceive_later(
        self, frame: RgbdFrame
    ) -> Callable[[], tuple[PerceptionResult, StackInfo, float]]:
        """The frame's perception started in the child now (queued behind what it runs);
        the function returned waits for it, as :meth:`perceive` returns."""
        fut = self._submit(_perceive, frame, self._cfg.run.prompt)

        def wait() -> tuple[PerceptionResult, StackInfo, float]:
            out: tuple[PerceptionResult, StackInfo, float] = self._wait(
                fut, PerceptionError, "perception"
            )
            return out

        return wait

    def scout(self, frame: RgbdFrame) -> ScoutClouds:
        """The frame's target from depth alone (:func:`app.perceive.scout`)."""
        out: ScoutClouds = self._wait(
            self._submit(_scout, frame, self._cfg.run.prompt), PerceptionError, "perception"
        )
        return out

    def capture_simulated(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        """A dry run's simulated frame, rendered in the child (the time of the rendering
        itself in :attr:`last_capture_ms`: the job may have waited behind another)."""
        out: tuple[RgbdFrame, float] = self._wait(
            self._submit(_capture, T_base_camera), PerceptionError, "perception"
        )
        self.last_capture_ms = out[1]
        return out[0]

    def select(self, result: PerceptionResult) -> tuple[Selection, float]:
        out: tuple[Selection, float] = self._wait(
            self._submit(_select, result), PerceptionError, "perception"
        )
        return out


class ChildSimCamera:
    """A dry run's simulated camera (:class:`app.sim_source.SimCameraSource`) rendering in
    the perception process: the Camera protocol of ``drivers.protocols``."""

    def __init__(self, proc: PerceptionProcess, cfg: UvdConfig) -> None:
        self._proc, self._cfg = proc, cfg
        self._scene: list[Any] | None = None

    @property
    def scene(self) -> list[Any]:
        """The scene's objects (base frame), as the child's camera has them: the true
        geometry a dry run's coverage uses (built here, without the ray-casting scene)."""
        if self._scene is None:
            from app.coverage import simulated_scene

            self._scene = simulated_scene(self._cfg)
        return self._scene

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        return self._proc.capture_simulated(T_base_camera)

    def close(self) -> None:
        """Nothing: the process is closed by its owner."""
