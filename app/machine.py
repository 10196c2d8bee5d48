"""The run as a state machine: IDLE -> CONNECT -> HOME -> CAPTURE -> PERCEIVE -> SELECT ->
PLAN -> EXECUTE -> VERIFY -> DONE, with FAULT and ABORTED reachable from every state.

Rules it keeps:

- every tick re-checks the guards before any step: emergency and protective stop, the door
  interlock input, and the driver's heartbeat (an answered state request between motions, a
  progress report at least every ``run.heartbeat_timeout_s`` during motion);
- long work (capture, perception, selection, planning) runs in a worker thread and is
  polled; motion is streamed by the driver process and polled: a tick never blocks;
- the lamp is switched off on every way out of EXECUTE (the stream's own watchdog already
  does; the machine does it again and reads the output back);
- retries: capture again while no target is found (``run.capture.max_attempts``); plan again
  with another seed and more time when planning fails (``run.max_replans``);
- every transition is logged (time, from, to, reason), published on Zenoh, and kept in the
  run folder with what the run has done so far, so a faulted run can be resumed from the
  last completed waypoint without repeating dose already delivered.
"""

from __future__ import annotations

import enum
import gc
import logging
import os
import threading
import time
import weakref
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig
from drivers.protocols import Arm
from drivers.arm import STATE_TIMEOUT_S, StateTimeout, StreamFault, StreamProgress, StreamResult
from app.plan_process import PlannerProcess, PlanRequest, run_request
from planning.capture import capture_configuration
from planning.planner import Plan, Trajectory, build_world, plan_transfer
from uvd import __version__
from uvd.frame import RgbdFrame

if TYPE_CHECKING:
    from app.perceive import PerceptionResult, ScoutClouds
    from selection.pipeline import Selection
from uvd.errors import PlanningError, UvdError

log = logging.getLogger(__name__)
_T = TypeVar("_T")


class State(enum.StrEnum):
    IDLE = "IDLE"
    CONNECT = "CONNECT"
    HOME = "HOME"
    CAPTURE = "CAPTURE"
    PERCEIVE = "PERCEIVE"
    SELECT = "SELECT"
    PLAN = "PLAN"
    EXECUTE = "EXECUTE"
    VERIFY = "VERIFY"
    DONE = "DONE"
    FAULT = "FAULT"
    ABORTED = "ABORTED"


FINAL = (State.DONE, State.FAULT, State.ABORTED)
MOTION = (State.HOME, State.EXECUTE)
#: A tick longer than this (ms) is recorded with where its time went (``slow_ticks``).
TICK_BUDGET_MS = 50.0
#: Between motions (nothing streaming, the lamp off) the driver is declared lost after this
#: long without an answer to a state request (s), or run.heartbeat_timeout_s if longer:
#: after every stream ur_rtde's disconnect of its control interface sleeps about 0.5 s
#: holding the driver's interpreter lock (measured: 11 to 12 state requests unanswered in a
#: row), which with 0.5 s was a false ``heartbeat`` fault in 1 of 5 mobile dry runs under
#: load. During a stream the driver's progress reports are the heartbeat, as before.
STATE_SILENCE_S = 1.5
#: The most slow-tick records kept (the longest).
SLOW_TICKS_KEPT = 10


def _thread_times() -> tuple[float, float]:
    """(on a CPU, runnable but waiting for one), seconds so far, of the calling thread
    (Linux's schedstat; zeros where it cannot be read). A slow tick's wall time less both
    is time the thread slept: blocked on the interpreter lock, a lock or I/O."""
    try:
        with open("/proc/thread-self/schedstat", "rb") as f:
            run_ns, wait_ns = f.read().split()[:2]
        return int(run_ns) * 1e-9, int(wait_ns) * 1e-9
    except (OSError, ValueError):
        return 0.0, 0.0


class _CollectorPauses:
    """The garbage collector's passes in this process (``gc.callbacks``, installed once):
    per generation the count and the longest (ms) since :meth:`restart`, and the total so
    far, which a tick reads before and after (a pass holds the interpreter lock, whichever
    thread it runs in: a tick waits it out)."""

    def __init__(self) -> None:
        self.passes = [0, 0, 0]
        self.max_ms = [0.0, 0.0, 0.0]
        self.total_ms = 0.0
        self._t0 = 0.0
        gc.callbacks.append(self._on)

    def _on(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        ms = (time.perf_counter() - self._t0) * 1e3
        g = min(2, max(0, int(info.get("generation", 0))))
        self.passes[g] += 1
        self.max_ms[g] = max(self.max_ms[g], ms)
        self.total_ms += ms

    def restart(self) -> None:
        """A new run's counts (one run per process in ``uvd run``; tests make many)."""
        self.passes, self.max_ms = [0, 0, 0], [0.0, 0.0, 0.0]

    def report(self) -> dict[str, Any]:
        # (not gc.get_freeze_count(): it walks the frozen objects, 29 ms for 200,000 in
        # every publish of the summary, measured in a soak's slow ticks)
        return {"passes": list(self.passes), "max_ms": [round(v, 2) for v in self.max_ms]}


_GC_PAUSES = _CollectorPauses()


class _OtherThreadWaits:
    """Per thread of this process but the caller: seconds runnable but waiting for a CPU so
    far (Linux schedstat, read with one pread per thread on kept descriptors: about 65 us
    for 32 threads; empty where it cannot be read)."""

    def __init__(self) -> None:
        self._fds: dict[str, int] = {}
        weakref.finalize(self, _close_all, self._fds)  # a machine dropped without close()

    def read(self) -> dict[str, float]:
        own = str(threading.get_native_id())
        try:
            tids = [t for t in os.listdir("/proc/self/task") if t != own]
        except OSError:
            return {}
        for gone in set(self._fds) - set(tids):
            os.close(self._fds.pop(gone))
        out: dict[str, float] = {}
        for tid in tids:
            fd = self._fds.get(tid)
            try:
                if fd is None:
                    fd = self._fds[tid] = os.open(f"/proc/self/task/{tid}/schedstat", os.O_RDONLY)
                out[tid] = int(os.pread(fd, 64, 0).split()[1]) * 1e-9
            except (OSError, ValueError, IndexError):  # the thread ended meanwhile
                if tid in self._fds:  # a new thread with its id opens its own
                    os.close(self._fds.pop(tid))
                continue
        return out

    def longest_since(self, before: dict[str, float]) -> float:
        """The longest wait for a CPU, seconds, of one other thread since ``before``."""
        now = self.read()
        return max((now[t] - before[t] for t in now.keys() & before.keys()), default=0.0)

    def close(self) -> None:
        _close_all(self._fds)


def _close_all(fds: dict[str, int]) -> None:
    for fd in fds.values():
        try:
            os.close(fd)
        except OSError:
            pass
    fds.clear()


#: The allowed transitions (from -> to); FAULT and ABORTED are reachable from every state
#: that is not final. Any other transition raises :class:`IllegalTransition`.
TRANSITIONS: dict[State, frozenset[State]] = {
    State.IDLE: frozenset({State.CONNECT}),
    # a resume plans at once, or captures again (HOME first) when the scene may have changed
    State.CONNECT: frozenset({State.HOME, State.PLAN}),
    State.HOME: frozenset({State.CAPTURE}),
    State.CAPTURE: frozenset({State.PERCEIVE}),
    State.PERCEIVE: frozenset({State.SELECT, State.CAPTURE}),  # no target: capture again
    State.SELECT: frozenset({State.PLAN, State.CAPTURE}),
    State.PLAN: frozenset({State.EXECUTE}),
    State.EXECUTE: frozenset({State.VERIFY}),
    State.VERIFY: frozenset({State.DONE}),
    State.DONE: frozenset(),
    State.FAULT: frozenset(),
    State.ABORTED: frozenset(),
}


class IllegalTransition(RuntimeError):
    """A transition the table does not allow: a bug in the machine, never a run's outcome."""


@dataclass(frozen=True)
class Fault:
    kind: str
    state: str
    detail: str
    time: float
    t_reached_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "state": self.state,
            "detail": self.detail,
            "time": self.time,
            "t_reached_s": self.t_reached_s,
        }


@dataclass
class Transition:
    time: float
    src: str
    dst: str
    reason: str


@dataclass
class Work:
    """What the run has produced and done; the run folder keeps it (``progress.json``)."""

    frame: RgbdFrame | None = None
    perception: PerceptionResult | None = None
    selection: Selection | None = None
    points: NDArray[np.float64] | None = None  # the run's cleaning points (base frame)
    normals: NDArray[np.float64] | None = None
    cloud: NDArray[np.float64] | None = None  # collision scene from perception
    keep_out: NDArray[np.float64] | None = None  # non-target points: the lamp is off near them
    target_cloud: NDArray[np.float64] | None = None  # the full target cloud: the dose map's surface
    done: set[int] = field(default_factory=set)  # indices into points
    unreachable: dict[int, str] = field(default_factory=dict)
    plan: Plan | None = None
    plan_points: NDArray[np.int64] | None = None  # plan's point i = points[plan_points[i]]
    t_reached: float = 0.0
    q: tuple[float, ...] | None = None
    tcp: tuple[float, ...] | None = None
    lamp: bool = False
    capture_q: NDArray[np.float64] | None = None
    capture_attempts: int = 0
    plan_attempts: int = 0
    #: the run's lamp-on time so far (s), every attempt's streams: a resume goes on counting
    lamp_on_s: float = 0.0
    stream: dict[str, Any] | None = None  # late cycles etc. of the last finished stream
    view_index: int = 1  # the view being captured (multi-view: capture/, capture-2/, ...)
    views: dict[str, Any] | None = None  # multi-view: app.multiview.Views.summary()


def _given(value: _T | None, what: str) -> _T:
    """A stage's input, which the state before it set (a machine bug otherwise)."""
    if value is None:
        raise UvdError(f"internal: no {what} for this stage")
    return value


class StatusSink(Protocol):
    """Where the machine publishes (``app.status.StatusBus``; a list in tests)."""

    def status(self, msg: dict[str, Any]) -> None: ...

    def event(self, msg: dict[str, Any]) -> None: ...

    def set_summary(self, summary: dict[str, Any]) -> None: ...


class Hooks:
    """What the machine calls outside itself (overridden by the run command)."""

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        """A frame; ``T_base_camera`` is the wrist camera's pose (None: a fixed camera)."""
        raise NotImplementedError

    def perceive(self, frame: RgbdFrame) -> PerceptionResult:
        raise NotImplementedError

    def pipelined(self) -> bool:
        """Multi-view: whether further views are scouted (:meth:`scout`) and perceived in
        the perception process during the moves (:meth:`perceive_later`)."""
        return False

    def scout(self, frame: RgbdFrame) -> ScoutClouds | None:
        """Multi-view: the frame's target from depth alone, to choose the next view while
        the frame's full perception (:meth:`perceive_later`) runs; None: no scout here, the
        view is perceived in full before the next is chosen."""
        return None

    def perceive_later(self, frame: RgbdFrame) -> Callable[[], PerceptionResult]:
        """The frame's perception started now; the function returned waits for it."""
        return lambda: self.perceive(frame)

    def capture_wait_ms(self) -> float:
        """Of the last capture's time, what it waited for something else (a dry run's
        camera renders in the perception process, behind a view's perception)."""
        return 0.0

    def select(self, perception: PerceptionResult) -> Selection:
        raise NotImplementedError

    def saved(self, what: str, work: Work, extra: dict[str, Any] | None = None) -> None:
        """A stage finished or progress was made: write it to the run folder."""

    def save_plan(self, p: Plan, points: NDArray[np.float64]) -> None:
        """In the planning worker: write the plan's files to the run folder."""

    def inject(self, kind: str) -> None:
        """Dry runs: trigger a fault in the simulator."""

    def lamp_output_off(self) -> bool | None:
        """Read the lamp output back (None: cannot be read)."""
        return None

    def expected_serial(self) -> str | None:
        """The controller serial number the run must find (None: any)."""
        return None


class Machine:
    def __init__(
        self,
        cfg: UvdConfig,
        arm: Arm,
        hooks: Hooks,
        bus: StatusSink,
        run_id: str,
        mode: str,
        log_line: Callable[[str], None],
        resume: Work | None = None,
        inject: tuple[str, float] | None = None,
        run_dir: str = "",
        recapture: str | None = None,
    ):
        self.cfg, self.arm, self.hooks, self.bus = cfg, arm, hooks, bus
        self.run_dir = run_dir
        self.run_id, self.mode, self.log_line = run_id, mode, log_line
        self.state = State.IDLE
        self.entered = time.monotonic()
        self.transitions: list[Transition] = []
        self.faults: list[Fault] = []
        self.stages_s: dict[str, float] = {}
        self.work = resume or Work()
        self.resuming = resume is not None
        #: a resume after a fault that may have changed the scene: why it captures again
        self.recapture = recapture if resume is not None else None
        self._kept: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.inject, self.injected = inject, False
        self.abort_reason: str | None = None
        from app.preflight import arm_model

        # the planner's model with robot.kinematics (a calibrated arm's DH), the one the
        # preflight compares with the controller and the driver's lamp gate uses
        self.arm_model = arm_model(cfg)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="uvd-work")
        #: the planner's own process (run.planner_process), started and warmed in PERCEIVE
        #: (in SELECT with multi-view: beside the first view's perception it held the
        #: second view's capture up)
        self._planner = (
            PlannerProcess(cfg.planning, self.arm_model, warm=False)
            if cfg.run.planner_process
            else None
        )
        self._job: Future[Any] | None = None
        self._motion: str | None = None  # what the running stream is: 'home' | 'clean'
        self._motion_traj: Trajectory | None = None
        self._seq = 0
        self._last_status = 0.0
        self._next_status: float | None = None
        self._last_progress_save = 0.0
        self.started = time.time()
        self.ended: float | None = None
        self._connected = False
        #: whether the controller was ever reached (preflight read): from then on uvd could
        #: have commanded an output, and a lamp that cannot be read back fails the run
        self.ever_connected = False
        self._motion_done = False
        self._home_replanned = False
        self._state_ok = time.monotonic()  # when the current streak of misses began
        self._state_misses = 0
        self._stale = False
        self._arming_since: float | None = None
        self._warning_on = False
        self.tick_ms_max = 0.0  # the longest tick (ms) and the state it ended in
        self.tick_ms_max_state = ""
        self.ticks = 0
        #: per state: the longest tick (ms), and how many ticks passed TICK_BUDGET_MS
        self.tick_ms_by_state: dict[str, float] = {}
        #: per state: the longest tick less the time its thread was runnable but waiting for
        #: a CPU (what the tick itself spent: running, or blocked on a wait, a lock, I/O);
        #: the machine's load decides the rest, not uvd's code
        self.tick_own_ms_by_state: dict[str, float] = {}
        self.ticks_over_budget: dict[str, int] = {}
        #: the longest ticks over TICK_BUDGET_MS: state, ms, and the ms of each part
        self.slow_ticks: list[dict[str, Any]] = []
        self._other_waits = _OtherThreadWaits()
        self._gc = _GC_PAUSES
        self._gc.restart()
        self._marks: list[tuple[str, float]] = []
        self.preflight: dict[str, Any] | None = None  # the readings and the failed items
        #: multi-view (run.capture.multi_view, a wrist camera): the capture's views
        self._views: Any = None
        self.lamp_readback: list[dict[str, Any]] = []  # every read-back over RTDE

    # ----------------------------------------------------------------- outside
    @property
    def finished(self) -> bool:
        return self.state in FINAL

    def request_abort(self, reason: str) -> None:
        """From a signal handler or an operator: the next tick stops the run (ABORTED)."""
        self.abort_reason = reason

    def points_total(self) -> int:
        w = self.work
        if w.points is None:
            return 0
        return len(w.points) - len(w.unreachable)

    def progress(self) -> float:
        total = self.points_total()
        if total == 0:
            return 1.0 if self.state == State.DONE else 0.0
        done: float = len(self.work.done)
        if self.state == State.EXECUTE and self._motion == "clean" and self.work.plan is not None:
            p = self.work.plan
            todo = len(p.waypoints)
            frac = min(1.0, self.work.t_reached / max(p.trajectory.duration_s, 1e-9))
            done = total - todo + frac * todo if todo else done
        return float(min(1.0, max(0.0, done / total)))

    def status_message(self) -> dict[str, Any]:
        w = self.work
        self._seq += 1
        return {
            "schema": "uvd.status/1",
            "site": self.cfg.run.site,
            "robot": self.cfg.run.robot_name,
            "state": str(self.state),
            "run_id": self.run_id,
            "mode": self.mode,
            "progress": round(self.progress(), 4),
            "points_done": len(w.done),
            "points_total": self.points_total(),
            "lamp": bool(w.lamp),
            "q": [round(v, 6) for v in w.q] if w.q is not None else None,
            "tcp_pose": [round(v, 6) for v in w.tcp] if w.tcp is not None else None,
            "faults": [f.as_dict() for f in self.faults],
            "time": time.time(),
            "version": __version__,
            "seq": self._seq,
        }

    def summary(self) -> dict[str, Any]:
        from app.config import config_hash

        return {
            "schema": "uvd.run/1",
            "run_id": self.run_id,
            "state": str(self.state),
            "mode": self.mode,
            "prompt": self.cfg.run.prompt,
            "config_hash": config_hash(self.cfg),
            "started": self.started,
            "ended": self.ended,
            "points_planned": self.points_total(),
            "points_done": len(self.work.done),
            "faults": [f.as_dict() for f in self.faults],
            "stages_s": {k: round(v, 3) for k, v in self.stages_s.items()},
            "tick_ms_max": round(self.tick_ms_max, 2),
            "tick_ms_max_state": self.tick_ms_max_state,
            "ticks": self.tick_report(),
            "run_dir": self.run_dir,
        }

    # ----------------------------------------------------------------- the tick
    def tick(self) -> None:
        """One step: guards, then the current state's step. Never blocks for long (its
        longest is kept: ``tick_ms_max``)."""
        if self.finished:
            return
        c0 = _thread_times()
        o0 = self._other_waits.read()
        g0 = self._gc.total_ms
        t0 = time.perf_counter()
        state0 = str(self.state)
        self._marks = [("start", t0)]
        try:
            self._tick()
        finally:
            t1 = time.perf_counter()
            self._account(state0, t0, t1, c0, o0, self._gc.total_ms - g0)

    def _mark(self, what: str) -> None:
        """Where a tick's time goes: a named point, kept only for a slow tick."""
        self._marks.append((what, time.perf_counter()))

    def _account(
        self,
        state0: str,
        t0: float,
        t1: float,
        c0: tuple[float, float],
        o0: dict[str, float],
        gc_ms: float = 0.0,
    ) -> None:
        ms = (t1 - t0) * 1e3
        self.ticks += 1
        if ms > self.tick_ms_max:
            self.tick_ms_max, self.tick_ms_max_state = ms, str(self.state)
        if ms > self.tick_ms_by_state.get(state0, 0.0):
            self.tick_ms_by_state[state0] = ms
        c1 = _thread_times()
        cpu, runnable = (c1[0] - c0[0]) * 1e3, (c1[1] - c0[1]) * 1e3
        asleep = max(0.0, ms - cpu - runnable)
        # asleep, the tick may have waited for the interpreter lock held by a worker that was
        # itself waiting for a CPU (the machine's load, not the tick's work): the longest such
        # wait of one other thread is not the tick's own either
        others = min(asleep, self._other_waits.longest_since(o0) * 1e3)
        own = max(0.0, ms - runnable - others)
        if own > self.tick_own_ms_by_state.get(state0, 0.0):
            self.tick_own_ms_by_state[state0] = own
        if ms <= TICK_BUDGET_MS:
            return
        self.ticks_over_budget[state0] = self.ticks_over_budget.get(state0, 0) + 1
        marks = [*self._marks, ("end", t1)]
        parts: dict[str, float] = {}
        for (_, a), (what, b) in zip(marks, marks[1:], strict=False):
            parts[what] = round(parts.get(what, 0.0) + (b - a) * 1e3, 1)
        rec = {
            "state": state0,
            "ms": round(ms, 1),
            "parts_ms": parts,
            # where the thread was meanwhile: running, waiting for a CPU (the machine's
            # load), or asleep (the interpreter lock held by a worker, a lock, I/O)
            "cpu_ms": round(cpu, 1),
            "runnable_ms": round(runnable, 1),
            "asleep_ms": round(asleep, 1),
            "other_runnable_ms": round(others, 1),  # of asleep: another thread's CPU wait
            # the garbage collector's passes during the tick, in any thread (a pass holds
            # the interpreter lock: the tick waited for it unless it was itself asleep)
            "gc_ms": round(gc_ms, 1),
            "time": time.time(),
        }
        self.slow_ticks.append(rec)
        self.slow_ticks.sort(key=lambda r: -float(r["ms"]))
        del self.slow_ticks[SLOW_TICKS_KEPT:]

    def tick_report(self) -> dict[str, Any]:
        """The run's tick statistics for run.json: the longest tick per state, the ticks
        over :data:`TICK_BUDGET_MS` per state, and the longest of those with their parts
        (``parts_ms``: the ms from the previous mark to each named one; ``end``: the rest)
        and the thread's time in them (``cpu_ms``, ``runnable_ms``, ``asleep_ms``, and of that
        ``other_runnable_ms``: the longest wait for a CPU of another thread meanwhile);
        ``max_own_ms_by_state``: per state the longest tick less its time runnable but
        waiting for a CPU and, of its time asleep, the longest CPU wait of another thread (a
        worker holding the interpreter lock while the machine's load kept it off a CPU):
        what a tick's own work and waits took."""
        return {
            "count": self.ticks,
            "budget_ms": TICK_BUDGET_MS,
            "max_ms": round(self.tick_ms_max, 1),
            "max_ms_by_state": {k: round(v, 1) for k, v in self.tick_ms_by_state.items()},
            "max_own_ms_by_state": {k: round(v, 1) for k, v in self.tick_own_ms_by_state.items()},
            "over_budget": dict(self.ticks_over_budget),
            "slowest": list(self.slow_ticks),
            "gc": self._gc.report(),
        }

    def _tick(self) -> None:
        try:
            if self.abort_reason is not None:
                return self._abort(self.abort_reason)
            self._stale = False
            fault = self._guards()
            self._mark("guards")
            if fault is not None:
                return self._fault(*fault)
            if self._stale:  # no fresh state this tick: no step on an old one
                return
            getattr(self, f"_step_{self.state.lower()}")()
            self._mark("step")
        except StreamFault as e:
            if e.stats:  # the faulted stream's own timing, not the last finished one's
                self._keep_stream_stats(e.stats, e.kind)
            if e.kind == "start-pose" and self._motion == "home" and not self._home_replanned:
                # the arm is not where the home move was planned from: plan again from the
                # measured q (nothing moved)
                self._home_replanned = True
                self._motion, self._job = None, None
                self.log_line(f"home move: {e.detail}; planning it again from the arm's pose")
                return
            self._take_progress(
                e.t_reached, None, False
            )  # the waypoints passed before it count as done
            self._fault(e.kind, e.detail or str(e), e.t_reached)
        except UvdError as e:
            self._fault(
                getattr(e, "kind", type(e).__name__.replace("Error", "").lower() or "error"), str(e)
            )
        except IllegalTransition:
            raise  # a bug: not to be taken as a run's FAULT
        except Exception as e:  # broad on purpose: anything unexpected stops safely, reported
            log.exception("unexpected error in %s", self.state)
            self._fault("error", f"{type(e).__name__}: {e}")
        self._publish_periodic()
        self._mark("publish")

    def _guards(self) -> tuple[str, str] | tuple[str, str, float] | None:
        if not self._connected:
            return None
        if self.arm.streaming:
            r = self.arm.poll_execute(0.0)
            if isinstance(r, StreamProgress):
                self._take_progress(r.t_reached, r.q, r.lamp_on)
                if r.age_s > self.cfg.run.heartbeat_timeout_s:
                    self.arm.abandon_stream()
                    self._connected = False
                    return (
                        "heartbeat",
                        f"no report from the driver for {r.age_s * 1000:.0f} ms",
                        self.work.t_reached,
                    )
            else:
                self._stream_done(r)
            return None
        try:
            st = self.arm.state(STATE_TIMEOUT_S)  # bounded: a tick never waits longer
        except StateTimeout as e:
            # late this tick: its reply is dropped, the next tick asks again; a heartbeat
            # fault takes five unanswered requests in a row over heartbeat_timeout_s (a tick
            # starved by a worker holding the interpreter is not the driver's silence)
            self._state_misses += 1
            if self._state_misses == 1:
                self._state_ok = time.monotonic()
            if self._state_misses >= 5 and time.monotonic() - self._state_ok > max(
                self.cfg.run.heartbeat_timeout_s, STATE_SILENCE_S
            ):
                self._connected = False
                return ("heartbeat", f"driver heartbeat lost: {e}")
            self._stale = True
            return None
        except UvdError as e:
            self._connected = False
            return ("disconnect", f"driver heartbeat lost: {e}")
        self._state_misses = 0
        self.work.q, self.work.tcp = st.q, st.tcp_pose
        self.work.lamp = bool(st.digital_out >> self.cfg.robot.lamp_output & 1)
        if not st.connected:
            return ("disconnect", "the controller connection is down")
        if st.emergency_stop:
            return ("estop", "emergency stop")
        if st.protective_stop:
            return ("protective-stop", "protective stop")
        il = self.cfg.robot.interlock_input
        if il is not None and not (st.digital_in >> il & 1):
            return ("interlock", f"door interlock (digital input {il}) is open")
        for n in self.cfg.robot.presence_inputs:
            if not st.digital_in >> n & 1:
                return ("presence", f"presence input {n} low: someone is near")
        return None

    # ----------------------------------------------------------------- transitions
    def _go(self, dst: State, reason: str) -> None:
        now = time.monotonic()
        src = self.state
        allowed = TRANSITIONS[src] | (
            {State.FAULT, State.ABORTED} if src not in FINAL else frozenset()
        )
        if dst not in allowed:
            raise IllegalTransition(f"{src} -> {dst} is not an allowed transition ({reason})")
        self.stages_s[str(src)] = self.stages_s.get(str(src), 0.0) + (now - self.entered)
        self._mark("before transition")
        if src == State.EXECUTE or (
            (src in MOTION or src == State.CAPTURE) and self._motion is not None
        ):  # (CAPTURE: multi-view's moves between views)
            self._lamp_off_after_motion()
            self._mark("lamp off and read back")
        self.state, self.entered = dst, now
        # what the stage made (a perception result, a plan: 10^4 to 10^5 objects) stays for
        # the run: out of the collector's full passes, which would walk it again in whichever
        # later tick allocates at the wrong moment (O(1): the generations' lists are spliced;
        # only reference cycles that die later are kept to the end of the process)
        gc.freeze()
        tr = Transition(time.time(), str(src), str(dst), reason)
        self.transitions.append(tr)
        self.log_line(f"{src} -> {dst}: {reason}")
        self.bus.event(
            {
                "schema": "uvd.event/1",
                "site": self.cfg.run.site,
                "robot": self.cfg.run.robot_name,
                "run_id": self.run_id,
                "kind": "transition",
                "from": str(src),
                "to": str(dst),
                "detail": reason,
                "time": tr.time,
            }
        )
        self._mark("transition event")
        if dst in FINAL:
            self.read_lamp_back(f"{dst} (from {src})")  # every way out reads the lamp back
            self.ended = time.time()
            self._pool.shutdown(wait=False, cancel_futures=True)
            if self._planner is not None:
                self._planner.close()
        self._publish()
        self._mark("transition publish")
        self.hooks.saved("transition", self.work)
        self._mark("transition saved")

    def _fault(self, kind: str, detail: str, t_reached: float | None = None) -> None:
        if t_reached is None and self.state == State.EXECUTE:
            t_reached = self.work.t_reached
        f = Fault(kind, str(self.state), detail, time.time(), t_reached)
        self.faults.append(f)
        self.bus.event(
            {
                "schema": "uvd.event/1",
                "site": self.cfg.run.site,
                "robot": self.cfg.run.robot_name,
                "run_id": self.run_id,
                "kind": "fault",
                "fault": kind,
                "detail": detail,
                "time": f.time,
            }
        )
        self._stop_motion()
        self._go(State.FAULT, f"{kind}: {detail}")

    def _abort(self, reason: str) -> None:
        self._stop_motion()
        self._go(State.ABORTED, reason)

    def _stop_motion(self) -> None:
        """Whatever is streaming stops now: servoStop and lamp off in the driver."""
        if self._connected and self.arm.streaming:
            self.arm.request_stop()
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline and self.arm.streaming:
                try:
                    r = self.arm.poll_execute(0.05)
                    if isinstance(r, StreamProgress):
                        self._take_progress(r.t_reached, r.q, r.lamp_on)
                except StreamFault as e:
                    self._take_progress(e.t_reached, None, False)
                    if e.stats:
                        self._keep_stream_stats(e.stats, e.kind)
                    break
            if (
                self.arm.streaming
            ):  # no answer: kill the driver; the script's watchdog stops the arm
                self.arm.abandon_stream()
                self._connected = False

    def _lamp_off_after_motion(self) -> None:
        """Every way out of a motion state: lamp off, and read back where it can be."""
        self.work.lamp = False
        tr = self._motion_traj
        if self._motion == "clean" and tr is not None:
            upto = tr.t <= self.work.t_reached + 1e-9
            self.work.lamp_on_s += float(np.count_nonzero(tr.lamp[upto])) * 0.002
        if self._warning_on and self._connected and not self.arm.streaming:
            try:
                self.arm.set_output(self.cfg.robot.warning_output or 0, False)
                self._warning_on = False
            except UvdError as e:
                self.log_line(f"warning output could not be switched off ({e})")
        if self._connected and not self.arm.streaming:
            try:
                self.arm.lamp(False)
            except UvdError as e:
                self.log_line(
                    f"lamp off could not be sent ({e}); "
                    "the controller drops outputs when its program stops"
                )
        off = self.read_lamp_back(str(self.state))
        if off is False:
            self.log_line("WARNING: the lamp output reads ON after the motion ended")
        elif off is True:
            self.log_line("lamp output read back over RTDE: off")
        else:
            self.log_line("WARNING: the lamp output could not be read back")
        self._motion = None

    def lamp_off_over_a_new_link(self) -> bool | None:
        """The run is over and its lamp output could not be read back (the driver process
        died: ur_rtde can crash on a dropped link, seen as exit -11 in the disconnect dry
        runs): a new driver connects, switches the lamp off and reads it back (True: off;
        None: the controller could not be reached within ``robot.connect_timeout_s``). Nothing
        moves: the control script is uploaded, no motion is commanded, and the driver is
        disconnected again. Without this the lamp was left to the controller's RTDE watchdog
        (the program stops 1 / ``robot.watchdog_hz`` after the last input, and the I/O setup
        uvd requires drops the outputs), unconfirmed."""
        if not self.ever_connected or self.arm.streaming:
            return None
        try:
            self.arm.disconnect()  # the dead driver reaped
            self.arm.connect(self.cfg.robot.connect_timeout_s)
        except UvdError as e:
            self.log_line(f"lamp off over a new link: the controller was not reached ({e})")
            self.lamp_readback.append({"time": time.time(), "where": "new link", "off": None})
            return None
        off: bool | None = None
        try:
            self.arm.lamp(False)
            bits = self.arm.state(1.0).digital_out
            off = not (bits >> self.cfg.robot.lamp_output & 1)
        except UvdError as e:
            self.log_line(f"lamp off over a new link failed ({e})")
        finally:
            self.arm.disconnect()
        self.lamp_readback.append({"time": time.time(), "where": "new link", "off": off})
        self.log_line(
            "lamp output switched off over a new link and read back: "
            + {True: "off", False: "ON", None: "not read"}[off]
        )
        return off

    def read_lamp_back(self, where: str) -> bool | None:
        """The lamp output read back over RTDE (True: off; None: it could not be read);
        every read-back is kept for run.json."""
        off: bool | None = None
        if self._connected and not self.arm.streaming:
            try:
                bits = self.arm.state(1.0).digital_out
                off = not (bits >> self.cfg.robot.lamp_output & 1)
            except UvdError:
                off = None
        self.lamp_readback.append({"time": time.time(), "where": where, "off": off})
        return off

    # ----------------------------------------------------------------- status
    def _publish(self) -> None:
        self._last_status = time.monotonic()
        self.bus.status(self.status_message())
        self.bus.set_summary(self.summary())

    def _publish_periodic(self) -> None:
        """On a fixed cadence (not 'a period after the last one', which tick jitter stretches)."""
        if self.finished:
            return
        period = 1.0 / (
            self.cfg.status.rate_hz if self.state in MOTION else self.cfg.status.idle_rate_hz
        )
        now = time.monotonic()
        due = self._next_status if self._next_status is not None else self._last_status + period
        if now >= due - 1e-3:
            self._publish()
            due = due + period if now - due < period else now + period
        self._next_status = min(due, now + period)

    def _take_progress(self, t: float, q: tuple[float, ...] | None, lamp: bool) -> None:
        w = self.work
        w.t_reached = max(w.t_reached, t) if self._motion == "clean" else t
        if q is not None:
            w.q = tuple(q)
            fl = self.arm_model.pose(np.asarray(q), "flange")
            from scipy.spatial.transform import Rotation

            w.tcp = (*fl[:3, 3], *Rotation.from_matrix(fl[:3, :3]).as_rotvec())
        w.lamp = lamp
        if self._motion == "clean" and w.plan is not None and w.plan_points is not None:
            newly = np.flatnonzero(w.plan.waypoint_done_t <= w.t_reached + 1e-9)
            for k in newly:
                w.done.add(int(w.plan_points[w.plan.waypoints[k].index]))
            if time.monotonic() - self._last_progress_save > 1.0:
                self._last_progress_save = time.monotonic()
                self._mark("before progress saved")
                self.hooks.saved("progress", w)
                self._mark("progress saved")
        if (
            self.inject
            and not self.injected
            and self._motion == "clean"
            and w.plan is not None
            and w.t_reached >= self.inject[1] * w.plan.trajectory.duration_s
        ):
            self.injected = True
            self.log_line(
                f"injecting {self.inject[0]} at {100 * self.inject[1]:.0f}% of the trajectory "
                f"(t = {w.t_reached:.2f} s)"
            )
            self.hooks.inject(self.inject[0])

    # ----------------------------------------------------------------- workers
    def _submit(self, fn: Callable[[], Any]) -> None:
        self._job = self._pool.submit(fn)

    def _job_result(self, fn: Callable[[], Any]) -> tuple[bool, Any]:
        """A state's background work: started on the first call, (done, value) after."""
        if self._job is None:
            self._submit(fn)
            return False, None
        return self._result()

    def _result(self) -> tuple[bool, Any]:
        """(done, value); a worker's exception is raised here, in the tick."""
        if self._job is None or not self._job.done():
            return False, None
        job, self._job = self._job, None
        try:
            return True, job.result()
        finally:
            # a raised result's traceback holds this frame, which would hold the future and
            # so the exception: a reference cycle that a transition's gc.freeze() would keep
            del job

    def _start_motion(self, what: str, traj: Trajectory) -> None:
        from app.preflight import stream_checks

        self._motion, self._motion_traj = what, traj
        targets = None
        p = self.work.plan
        if what == "clean" and p is not None and p.waypoints:
            targets = (
                np.array([w.target.point for w in p.waypoints]),
                np.array([w.target.normal for w in p.waypoints]),
            )
        checks = stream_checks(self.cfg, self.mode == "dry", targets)
        self._mark("stream checks")
        if what == "clean":
            budget = self._lamp_budget()
            if budget <= 0:
                raise StreamFault("lamp-time", 0.0, "run.max_lamp_on_s is used up")
            from dataclasses import replace

            checks = replace(checks, lamp_budget_s=budget)
        self.arm.start_execute(traj.t, traj.q, traj.lamp, checks=checks)
        self._mark("start stream")

    def _stream_done(self, r: StreamResult) -> None:
        self._take_progress(r.t_reached, None, False)
        self._keep_stream_stats(r.__dict__)
        self._motion_done = True

    def _keep_stream_stats(self, st: dict[str, Any], fault: str | None = None) -> None:
        """The stream's timing for run.json (``work.stream``: the last stream, finished or
        faulted, and which motion it was)."""
        keep = {
            "motion": self._motion,
            "cycles": st.get("cycles"),
            "late_cycles": st.get("late_cycles"),
            "period_ms_p50": st.get("period_ms_p50"),
            "period_ms_p99": st.get("period_ms_p99"),
            "period_ms_max": st.get("period_ms_max"),
            "send_gap_ms_max": round(float(st.get("send_gap_ms_max") or 0.0), 2),
            "send_gap_at_s": round(float(st.get("send_gap_at_s") or 0.0), 3),
            "setup_ms": round(float(st.get("setup_ms") or 0.0), 1),
            "checks_us_p50": round(float(st.get("checks_us_p50") or 0.0), 1),
            "checks_us_max": round(float(st.get("checks_us_max") or 0.0), 1),
            "lamp_on_s": round(float(st.get("lamp_on_s") or 0.0), 3),
            "gated_cycles": st.get("gated_cycles"),
        }
        if fault is not None:
            keep["fault"] = fault
        self.work.stream = keep

    # ----------------------------------------------------------------- states
    def _step_idle(self) -> None:
        self._publish()  # the fleet sees the run from its first state
        self._go(
            State.CONNECT, f"{self.mode} run {self.run_id}" + (" (resume)" if self.resuming else "")
        )

    def _step_connect(self) -> None:
        from app.preflight import preflight_problems, stream_checks

        expected_serial = self.hooks.expected_serial()

        def job() -> Any:
            self.arm.connect(self.cfg.robot.connect_timeout_s)
            pf = self.arm.preflight(stream_checks(self.cfg, self.mode == "dry", None))
            # the checks too (the kinematics item's compiled FK loads in seconds at its
            # first call: in the worker, not in a tick)
            return pf, preflight_problems(self.cfg, pf, expected_serial)

        done, res = self._job_result(job)
        if not done:
            return
        self._connected = self.ever_connected = True
        pf, problems = res
        self.preflight = {
            "readings": {k: v for k, v in pf.__dict__.items()},
            "problems": problems,
            "sched_fifo": getattr(self.arm, "sched_fifo", None),
        }
        if self.preflight["sched_fifo"] is False:  # once per run
            self.log_line(
                "WARNING: the driver runs without SCHED_FIFO (needs rtprio or CAP_SYS_NICE): "
                "its 500 Hz loop can be delayed by the rest of the machine"
            )
        if len(problems) == 1:  # one line: the fault's own
            return self._fault("preflight", problems[0])
        if problems:  # one line each, then the fault that counts them
            for line in problems:
                self.log_line(f"preflight: {line}")
            return self._fault("preflight", f"{len(problems)} items failed: " + "; ".join(problems))
        self.log_line(
            "preflight: robot mode, safety, remote control, slider, TCP, payload, "
            "kinematics and serial as required"
        )
        if self.resuming and self.recapture:
            # the door was opened (or the arm stopped hard, or the link was down): the scene
            # may have changed. Points done stay done (their dose was delivered); the new
            # plan covers the fresh cleaning points not within voxel_target_m of a done one
            w = self.work
            if w.points is not None and w.normals is not None:
                idx = sorted(w.done)
                self._kept = (w.points[idx], w.normals[idx])
            w.done, w.unreachable = set(), {}
            w.capture_attempts = 0
            return self._go(
                State.HOME,
                f"resume after {self.recapture}: the scene may have changed, capture again",
            )
        if self.resuming:
            left = self.points_total() - len(self.work.done)
            self._go(
                State.PLAN,
                f"resume: {left} of {self.points_total()} points left; "
                "the arm plans from where it is",
            )
        else:
            self._go(State.HOME, "connected")

    def _step_home(self) -> None:
        if self._motion is None and self._job is None:
            q_now = np.asarray(self.work.q, np.float64)

            def prepare() -> Trajectory:
                pc = self.cfg.planning
                world = build_world(self.arm_model, pc, None)
                c = self.cfg.run.capture
                if self.cfg.camera.mount == "wrist":
                    self.work.capture_q = capture_configuration(
                        self.arm_model, world, c.look_from_m, c.look_at_m, np.asarray(pc.home_q)
                    )
                else:
                    self.work.capture_q = np.asarray(pc.home_q, np.float64)
                return plan_transfer(q_now, self.work.capture_q, pc, None, self.arm_model)

            self._submit(prepare)
            return
        if self._motion is None:
            done, traj = self._result()
            if done:
                self._motion_done = False
                self._start_motion("home", traj)
            return
        if self._motion_done:
            self._go(State.CAPTURE, "at the capture pose")

    def _step_capture(self) -> None:
        mv = self._views
        extra = mv is not None and mv.goal is not None  # a further view: move there first
        if extra and not self._at_view():
            return
        if self._job is None:
            if not extra:
                self.work.capture_attempts += 1
                if self._multi_view():
                    from app.multiview import Views

                    self._views = mv = Views(
                        self.cfg, self.arm_model, pipelined=self.hooks.pipelined()
                    )
            pose = (
                self.arm_model.pose(np.asarray(self.work.q), "camera")
                if self.cfg.camera.mount == "wrist"
                else None
            )
            if mv is not None:
                self.work.view_index = mv.start(pose).index

            def job() -> Any:
                t0 = time.perf_counter()
                try:
                    frame = self.hooks.capture(pose)
                except UvdError as e:
                    if not extra:
                        raise
                    return e  # a further view's capture failed: left out, the run goes on
                if mv is not None:
                    mv.records[-1].capture_ms = (time.perf_counter() - t0) * 1e3
                    mv.records[-1].capture_wait_ms = self.hooks.capture_wait_ms()
                # saved in the worker (a frame folder takes up to a second to write under
                # load; the tick only reads work.frame once the job is done)
                self.work.frame = frame
                self.hooks.saved("capture", self.work)
                return frame

            self._submit(job)
            return
        done, frame = self._result()
        if done:
            if isinstance(frame, UvdError):
                mv.leave_out(f"capture failed: {frame}")
                self.work.frame = None
                return self._go(
                    State.PERCEIVE, f"view {self.work.view_index} left out: capture failed"
                )
            self.work.frame = frame
            self._go(
                State.PERCEIVE,
                f"frame {frame.width}x{frame.height} (attempt {self.work.capture_attempts}"
                + (f", view {self.work.view_index} of at most {mv.max_views})" if mv else ")"),
            )

    def _multi_view(self) -> bool:
        c = self.cfg.run.capture
        return c.multi_view and c.max_views > 1 and self.cfg.camera.mount == "wrist"

    def _at_view(self) -> bool:
        """Multi-view: the move to the next view, planned in the worker (a checked lamp-off
        transfer, as the move to the capture pose) and streamed; True once the arm is there.
        A move that cannot be planned leaves the view out."""
        mv = self._views
        if mv.arrived:
            return True
        if self._motion is None:
            if self._job is None:
                q_now, goal = np.asarray(self.work.q, np.float64), mv.goal.q
                cloud = mv.scene_cloud
                self._submit(
                    lambda: plan_transfer(q_now, goal, self.cfg.planning, cloud, self.arm_model)
                )
                return False
            try:
                done, traj = self._result()
            except PlanningError as e:
                mv.start(None)
                mv.leave_out(f"no move to the view: {e}")
                self.work.frame = None
                self._go(State.PERCEIVE, f"view {len(mv.records)} left out: {e}")
                return False
            if done:
                self._motion_done = False
                self._start_motion("view", traj)
            return False
        if self._motion == "view" and self._motion_done:
            self._lamp_off_after_motion()  # never on in a transfer; read back as after HOME
            mv.arrived = True  # captured from the next tick, with the arm's state read fresh
        return False

    def _step_perceive(self) -> None:
        if self._views is not None:
            return self._perceive_views()
        if self._planner is not None:
            self._planner.warm()  # no stream runs in PERCEIVE: the child's start costs no jitter
        done, res = self._job_result(lambda: self.hooks.perceive(_given(self.work.frame, "frame")))
        if not done:
            return
        self.work.perception = res
        if len(res.target_cloud) == 0:
            return self._retry_capture(f"no target found for '{self.cfg.run.prompt}'")
        self._go(
            State.SELECT,
            f"{len(res.target_cloud)} target and {len(res.nontarget_cloud)} non-target points",
        )

    def _perceive_views(self) -> None:
        """Multi-view: this view's perception into the map and the next view planned (or
        the views fused) in the worker; a further view that fails or shows no target is
        left out, named, and the run goes on with the views it has.

        Pipelined (the hooks scout, ``run.capture.pipelined``): the first view is perceived
        in full; for each further view the next is chosen from its depth-only scout, and its
        full perception runs in the perception process during the move to the next view. The
        last view by count has no next view to choose: it is not scouted, its perception
        starts at once, and the views before it are fused into the map meanwhile."""
        mv, w = self._views, self.work
        frame, first = w.frame, not mv.planned
        last = not first and len(mv.records) >= mv.max_views and mv.pipelined

        def job() -> tuple[str, Any]:
            res = None
            if frame is not None:
                t0 = time.perf_counter()
                later = None
                sc = None
                try:
                    if last:
                        wait = self.hooks.perceive_later(frame)
                        mv.collect()  # beside this view's perception, in the other process
                        res = wait()
                    else:
                        # the first view in full: its target seeds the views' plan (a scout's
                        # border differs, the next views' choice with it: docs/multiview.md)
                        sc = None if first else self.hooks.scout(frame)
                        if sc is None:
                            res = self.hooks.perceive(frame)
                        elif len(sc.target_cloud):  # no target in the scout: none to perceive
                            later = self.hooks.perceive_later(frame)
                except UvdError as e:
                    if first:
                        raise
                    mv.leave_out(f"perception failed: {e}")
                else:
                    if sc is not None:
                        mv.scouted(sc, frame, later)
                    elif res is not None:
                        ms = res.total_ms if last else (time.perf_counter() - t0) * 1e3
                        if not mv.add(res, ms) and first:
                            return "retry", res
            nxt = mv.plan_next(np.asarray(w.q, np.float64))
            w.views = mv.summary()
            if nxt is None:
                mv.collect()  # the pipelined views' perceptions (the first view is used)
                fused = mv.fused_result(self.cfg.run.prompt)
                mv.records[-1].exposed_ms = (time.monotonic() - self.entered) * 1e3
                w.views = mv.summary()
                self.hooks.saved("views", w)
                return "fused", fused
            mv.records[-1].exposed_ms = (time.monotonic() - self.entered) * 1e3
            self.hooks.saved("views", w)
            return "next", res

        done, out = self._job_result(job)
        if not done:
            return
        what, res = out
        for r in mv.records:  # a pipelined view's perception may leave it out views later
            if not r.used and r.reason and not r.told:
                r.told = True
                self.log_line(f"view {r.index} left out: {r.reason}")
        if what == "retry":
            w.perception = res
            self._views = None
            return self._retry_capture(f"no target found for '{self.cfg.run.prompt}'")
        if what == "next":
            g = mv.goal
            return self._go(
                State.CAPTURE,
                f"view {len(mv.records) + 1}: camera at {np.round(g.eye, 2).tolist()} looking "
                f"at {np.round(g.target, 2).tolist()}, {g.gain_m2:.3f} m^2 unseen in view",
            )
        w.perception = res
        fz = mv.fused.counts() if mv.fused is not None else {}
        self._go(
            State.SELECT,
            f"{len(mv.used)} of {len(mv.records)} views fused: {len(res.target_cloud)} target and "
            f"{len(res.nontarget_cloud)} non-target voxels ({fz.get('dropped', 0)} seen through), "
            f"about {mv.unseen_m2 or 0.0:.3f} m^2 of the reachable target left unseen",
        )

    def _retry_capture(self, why: str) -> None:
        if self.work.capture_attempts < self.cfg.run.capture.max_attempts:
            self._go(State.CAPTURE, f"{why}: capture again")
        else:
            self._fault("no-target", f"{why} in {self.work.capture_attempts} captures")

    def _step_select(self) -> None:
        if self._planner is not None:
            # multi-view warms the planner here, not in the first PERCEIVE: there its start
            # and warm-up ran beside the first view's perception during the move to the
            # second, which the second view's capture then waited for
            self._planner.warm()
        done, sel = self._job_result(
            lambda: self.hooks.select(_given(self.work.perception, "perception"))
        )
        if not done:
            return
        w = self.work
        w.selection = sel
        if len(sel.points) < self.cfg.run.min_cleaning_points:
            return self._retry_capture(
                f"{len(sel.points)} cleaning points (run.min_cleaning_points "
                f"{self.cfg.run.min_cleaning_points})"
            )
        w.points, w.normals = np.asarray(sel.points), np.asarray(sel.normals)
        if self._kept is not None:  # a re-capture on resume: the done points first, kept done
            from scipy.spatial import cKDTree

            kp, kn = self._kept
            fresh = np.ones(len(w.points), bool)
            if len(kp):
                d, _ = cKDTree(kp).query(w.points)
                fresh = d > self.cfg.selection.voxel_target_m
            w.points = np.vstack([kp, w.points[fresh]])
            w.normals = np.vstack([kn, w.normals[fresh]])
            w.done = set(range(len(kp)))
            self.log_line(
                f"re-capture: {len(kp)} points done before, {int(fresh.sum())} fresh of "
                f"{len(fresh)} new"
            )
        per = w.perception
        if per is None:
            raise PlanningError("a selection came back without its perception")
        w.cloud = np.vstack([per.target_cloud.points, per.nontarget_cloud.points])
        w.keep_out = np.asarray(sel.nontarget_down)
        # the dose's surface: the target and the rim its erosion cut off (app.select_stage)
        dp = getattr(sel, "dose_points", None)
        w.target_cloud = np.asarray(per.target_cloud.points if dp is None else dp)
        self.hooks.saved("selection", w)
        self._mark("save selection")
        self._go(State.PLAN, f"{len(sel.points)} cleaning points")

    def _step_plan(self) -> None:
        w = self.work
        if self._job is None:
            points, normals = w.points, w.normals
            if points is None or normals is None:
                raise PlanningError("nothing to plan: the run has no cleaning points yet")
            w.plan_attempts += 1
            todo = np.array(
                [i for i in range(len(points)) if i not in w.done and i not in w.unreachable],
                np.int64,
            )
            pc = self.cfg.planning
            if w.plan_attempts > 1:  # a retry: another seed, more time for OMPL
                k = w.plan_attempts - 1
                pc = pc.model_copy(
                    update={"seed": pc.seed + k, "ompl_time_s": pc.ompl_time_s * 2**k}
                )
            start = np.asarray(w.q, np.float64)
            w.plan_points = todo

            req = PlanRequest(
                points[todo],
                normals[todo],
                points,
                normals,
                pc,
                self.arm_model,
                start,
                w.cloud,
                w.keep_out,
                self.cfg.selection.buffer,
                w.target_cloud,
            )
            planner = self._planner

            def job() -> Plan:
                # in the planner's process when there is one: this thread only waits
                p = planner.result(planner.submit(req)) if planner else run_request(req)
                p.arm = self.arm_model
                self.hooks.save_plan(p, points[todo])
                return p

            self._submit(job)
            return
        try:
            done, p = self._result()
        except UvdError as e:
            if w.plan_attempts <= self.cfg.run.max_replans:
                self.log_line(
                    f"planning failed ({e}); planning again (attempt {w.plan_attempts + 1})"
                )
                return
            raise
        if not done:
            return
        plan_points = w.plan_points
        if plan_points is None:
            raise PlanningError("a plan came back without the points it was made for")
        for i, why in p.unreachable:
            w.unreachable[int(plan_points[i])] = why
        w.plan = p
        w.t_reached = 0.0
        self.hooks.saved("plan", w, {"attempt": w.plan_attempts})
        self._mark("save plan")
        if not p.waypoints:
            if not self.resuming and not w.unreachable:
                return self._fault("planning", "nothing to plan")
            if self.points_total() == 0:
                return self._fault(
                    "unreachable", f"all {len(w.unreachable)} cleaning points are unreachable"
                )
        self._go(
            State.EXECUTE,
            f"{len(p.waypoints)} waypoints in {len(p.strokes)} strokes, {len(p.unreachable)} "
            f"unreachable; {p.trajectory.duration_s:.1f} s",
        )

    def _step_execute(self) -> None:
        w = self.work
        if self._motion is None:
            if w.plan is None:
                raise PlanningError("nothing to execute: the run has no plan")
            if not self._armed():
                return
            self._motion_done = False
            self._start_motion("clean", w.plan.trajectory)
            return
        if self._motion_done:
            missed = self.points_total() - len(w.done)
            self._go(
                State.VERIFY,
                f"trajectory done ({w.t_reached:.1f} s); {len(w.done)} points done"
                + (f", {missed} not" if missed else ""),
            )

    def _armed(self) -> bool:
        """The arming delay before the lamp's stream (``run.arming_delay_s``): the warning
        output (``robot.warning_output``) on, the lamp off, the guards (door, presence)
        checked every tick; True once it has passed. The warning stays on while the lamp's
        stream runs and goes off with it."""
        delay = self.cfg.run.arming_delay_s
        if self._arming_since is None:
            self._arming_since = time.monotonic()
            wo = self.cfg.robot.warning_output
            if wo is not None:
                self.arm.set_output(wo, True)
                self._mark("warning output")
                self._warning_on = True
            if delay > 0:
                self.log_line(
                    f"arming: {delay:g} s with the warning"
                    + (f" output {wo} on" if wo is not None else " (no warning output set)")
                    + ", the lamp off"
                )
        return time.monotonic() - self._arming_since >= delay

    def _lamp_budget(self) -> float:
        """Lamp-on time left in this run (s): ``run.max_lamp_on_s`` less what its streams so
        far had on, this attempt's and those before a resume (the schedule up to the time each
        reached)."""
        return self.cfg.run.max_lamp_on_s - self.work.lamp_on_s

    def _step_verify(self) -> None:
        w = self.work
        problems = []
        if w.lamp:
            problems.append("the lamp output is still on")
        off = self.hooks.lamp_output_off()
        if off is False:
            problems.append("the lamp output reads on")
        home = np.asarray(self.cfg.planning.home_q)
        err = None if w.q is None else float(np.abs(np.asarray(w.q) - home).max())
        if err is not None and err > 0.02:
            problems.append(f"the arm is not home (max joint error {err:.3f} rad)")
        missed = self.points_total() - len(w.done)
        if missed:
            problems.append(f"{missed} reachable points were not done")
        if problems:
            return self._fault("verify", "; ".join(problems))
        self.hooks.saved("verified", w)
        self._go(
            State.DONE,
            f"{len(w.done)} of {len(w.done) + len(w.unreachable)} cleaning points done"
            + (
                f", {len(w.unreachable)} unreachable (listed in the report)"
                if w.unreachable
                else ""
            ),
        )

    def close(self) -> None:
        self._other_waits.close()
        self._pool.shutdown(wait=False, cancel_futures=True)
        if self._planner is not None:
            self._planner.close()
