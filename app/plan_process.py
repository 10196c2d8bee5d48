"""The planner in a process of its own, beside the state machine.

Why: the machine ticks at ``run.tick_hz`` in one thread and ran the planner in another, and
both share Python's interpreter lock. The planner's work is largely Python held under that
lock (TOPPRA's step per grid point, the dose loop, OMPL's callbacks), so a PLAN tick waited
up to 4.3 s (measured, issue 16): status, heartbeats and a stop request waited with it. In a
child process the planner has an interpreter of its own and the tick only polls a future.

The child is started in PERCEIVE, when no stream runs (``spawn``: no copy of the parent's
threads or locks), and warmed with a two-point plan, so the compiled kernels are loaded
before the first real plan. It ignores SIGINT (the parent stops the run and then this
process) and gets SIGTERM when the parent dies (``prctl(PR_SET_PDEATHSIG)``). A child that
dies mid-plan is a :class:`uvd.PlanningError` (the machine plans again or faults) and the
next plan starts a new child.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import weakref
from concurrent.futures import CancelledError, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planning.config import PlanningConfig
from planning.planner import Plan
from planning.robot import ArmModel
from uvd.errors import PlanningError

#: s that closing a child waits at most for its pool's manager thread to end (it ends once
#: the child has, which was just told to: milliseconds). Python 3.11's exit hook for process
#: pools wakes every manager thread still running through a pipe that the thread may be
#: closing at that moment: an exit right after a close (a start-up fault) then printed
#: "Exception ignored ... Bad file descriptor". An ended thread's pipe is marked closed and
#: is skipped.
CLOSE_JOIN_S = 2.0


@dataclass(frozen=True)
class PlanRequest:
    """One PLAN state's work: the machine's ``plan(...)`` call and the dose surface's
    sampling, with everything it needs (numpy arrays in the base frame, metres)."""

    points: NDArray[np.float64]  # (N, 3) the cleaning points to plan
    normals: NDArray[np.float64]  # (N, 3)
    all_points: NDArray[np.float64]  # (M, 3) every cleaning point (the dose surface's)
    all_normals: NDArray[np.float64]
    cfg: PlanningConfig
    arm: ArmModel
    start_q: NDArray[np.float64]
    cloud: NDArray[np.float64] | None
    keep_out: NDArray[np.float64] | None
    keep_out_m: float
    target_cloud: NDArray[np.float64] | None


def surface_samples(
    cloud: NDArray[np.float64],
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    spacing_m: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The dose map's target samples: the real target points nearest the centroids of a
    ``spacing_m`` grid, each with the normal of its nearest cleaning point."""
    from scipy.spatial import cKDTree

    from selection.voxels import voxel_nearest_to_centroid

    c = np.asarray(cloud, np.float64)
    c = c[np.isfinite(c).all(axis=1)]
    s = c[voxel_nearest_to_centroid(c, spacing_m)]
    _, j = cKDTree(points).query(s)
    return s, np.asarray(normals)[j]


def run_request(r: PlanRequest) -> Plan:
    """The plan of ``r``, in this process (the child's job; the machine's own in a thread)."""
    from planning.planner import plan

    surface = None
    if r.target_cloud is not None and len(r.target_cloud) and r.cfg.dose.enabled:
        surface = surface_samples(
            r.target_cloud, r.all_points, r.all_normals, r.cfg.dose.sample_spacing_m
        )
    return plan(
        r.points,
        r.normals,
        r.cfg,
        cloud=r.cloud,
        arm=r.arm,
        start_q=r.start_q,
        keep_out=r.keep_out,
        keep_out_m=r.keep_out_m,
        surface=surface,
        nontarget_samples=r.keep_out,
    )


def _child_init(
    parent_pid: int, own_pid: Any, init: Any = None, initargs: tuple[Any, ...] = ()
) -> None:
    from app.lifecycle import PARENT_ENV, die_with_parent

    own_pid.value = os.getpid()  # the parent's pid() and close() (a shared int)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ[PARENT_ENV] = str(parent_pid)
    die_with_parent()
    if init is not None:
        init(*initargs)


def _warm(cfg: PlanningConfig, arm: ArmModel) -> bool:
    """A two-point plan: loads the compiled kernels, Pinocchio, TOPPRA and OMPL once."""
    from planning.planner import plan

    q = np.asarray(cfg.home_q, np.float64)
    p = arm.pose(q, "lamp")
    down = np.array([0.0, 0.0, 1.0])
    pts = np.array([p[:3, 3] - 0.3 * down, p[:3, 3] - 0.3 * down + [0.0, 0.07, 0.0]])
    try:
        plan(pts, np.tile(down, (2, 1)), cfg.model_copy(update={"ompl_time_s": 0.2}), arm=arm)
    except Exception:  # noqa: BLE001 - a warm-up only: the real plan reports its own errors
        return False
    return True


class ChildProcess:
    """One child process (``spawn``) that runs submitted module-level functions in turn; a
    child that died is replaced at the next submit. The base of :class:`PlannerProcess` and
    :class:`app.perception_process.PerceptionProcess`."""

    def __init__(self, initializer: Any = None, initargs: tuple[Any, ...] = ()) -> None:
        self._init, self._initargs = initializer, initargs
        self._pool: ProcessPoolExecutor | None = None
        #: each job's pool: a job of a child that died, waited for after the next submit
        #: started a new child (a pipelined view's perception), must not drop the new one
        self._pool_of: weakref.WeakKeyDictionary[Future[Any], ProcessPoolExecutor] = (
            weakref.WeakKeyDictionary()
        )
        self._closed = False
        self._start()

    def _start(self) -> None:
        # the pool starts its child at the first submit; the child writes its pid into a
        # shared int (the pool's own record is private)
        ctx = mp.get_context("spawn")
        self._child_pid = ctx.Value("q", 0, lock=False)
        self._pool = ProcessPoolExecutor(
            1,
            mp_context=ctx,
            initializer=_child_init,
            initargs=(os.getpid(), self._child_pid, self._init, self._initargs),
        )

    def _submit(self, fn: Any, *args: Any) -> Future[Any]:
        if self._closed:  # a job of a worker still running when the run closed it
            raise RuntimeError("the child process was closed")
        if self._pool is None:
            self._start()
        assert self._pool is not None
        try:
            fut = self._pool.submit(fn, *args)
        except BrokenProcessPool:  # the child died since the last job: a new one
            self._start()
            assert self._pool is not None
            fut = self._pool.submit(fn, *args)
        self._pool_of[fut] = self._pool
        return fut

    def _submit_in_background(self, fn: Any, *args: Any) -> None:
        """Submit without waiting here: the child's start (an interpreter spawned, tens of
        ms) is in a thread of its own."""
        pool = self._pool
        if pool is None:
            return

        def start() -> None:
            try:
                pool.submit(fn, *args)
            except (BrokenProcessPool, RuntimeError):  # broken or shut down meanwhile
                pass

        threading.Thread(target=start, name="uvd-child-start", daemon=True).start()

    def _wait(self, fut: Future[Any], error: Any, what: str) -> Any:
        """The job's result; ``error(message)`` raised when the child died on it (the next
        submit restarts it) or was closed."""
        try:
            return fut.result()
        except BrokenProcessPool as e:
            if self._pool_of.get(fut, self._pool) is self._pool:  # not a newer child's
                self._pool = None
            raise error(f"the {what} process died ({e})") from None
        except CancelledError:
            raise error(f"the {what} process was closed") from None

    def pid(self) -> int | None:
        """The child's pid (None before it started)."""
        if self._pool is None:
            return None
        return int(self._child_pid.value) or None

    def close(self) -> None:
        """Stop the child now (a running job is abandoned); no job starts one again."""
        self._closed = True
        pool, self._pool = self._pool, None
        if pool is None:
            return
        pid = int(self._child_pid.value)
        if pid:
            try:
                os.kill(pid, signal.SIGTERM)
            except OSError:  # it ended meanwhile
                pass
        else:
            # spawned but its initializer has not run yet (an interpreter still importing):
            # only the pool's own record has it, and a work item already queued would
            # otherwise run to its end in it (the pool cannot cancel that one)
            for p in list((getattr(pool, "_processes", None) or {}).values()):
                try:
                    p.terminate()
                except (OSError, AttributeError):
                    pass
        manager = getattr(pool, "_executor_manager_thread", None)  # shutdown() drops it
        pool.shutdown(wait=False, cancel_futures=True)
        if isinstance(manager, threading.Thread) and manager is not threading.current_thread():
            manager.join(CLOSE_JOIN_S)


class PlannerProcess(ChildProcess):
    """``submit(request)`` -> a Future of the :class:`Plan`, computed in a child process."""

    def __init__(self, cfg: PlanningConfig, arm: ArmModel, warm: bool = True) -> None:
        self._cfg, self._arm = cfg, arm
        self._warmed = False
        super().__init__()
        if warm:
            self.warm()

    def warm(self) -> None:
        """Start the child and warm it (once). Returns at once; the warm-up is in the child."""
        if self._warmed or self._pool is None:
            return
        self._warmed = True
        self._submit_in_background(_warm, self._cfg, self._arm)

    def submit(self, request: PlanRequest) -> Future[Plan]:
        return self._submit(run_request, request)

    def result(self, fut: Future[Plan]) -> Plan:
        """The plan, or PlanningError when the child died on it (the next submit restarts)."""
        plan: Plan = self._wait(fut, PlanningError, "planner")
        return plan
