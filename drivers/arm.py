"""The arm over ur_rtde: state, preflight, and 500 Hz trajectory streaming.

The same class drives a real UR10e and the controller simulator (``uvd sim-robot``): only
the address changes. Streaming runs in a dedicated process that owns its own RTDE
interfaces (``servoJ`` every 2 ms on absolute deadlines), so nothing else in uvd can delay
a cycle. The lamp is a standard digital output switched from the trajectory's lamp
schedule in the same cycle. A watchdog in that loop stops on: protective or emergency stop,
a lost connection, an opened interlock (a digital input), or a stream underrun (a cycle that
could not be served in time): servoStop, lamp off, and a :class:`StreamFault` to the caller
with the trajectory time reached, so a run can resume from there.

Every cycle the loop also checks what it is told by the controller against what it
commands (see :class:`StreamChecks`):

- the lamp gate: the lamp goes on only when the schedule says on and the lamp pose computed
  from the *measured* q passes the planner's lamp-on rule (:mod:`uvd.lamp_rule`);
- tracking: the measured q must lie within ``track_tol_rad`` (every joint) of the commanded
  path over the last ``track_window_s`` (the servo lag: servoJ follows its target through a
  first-order lag of tau = lookahead / 3 * 300 / gain, 33 ms at 0.1 s and 300, so the arm is
  on the path about tau behind; the window is 3 tau plus the stale-state allowance, so a
  controller that pauses up to ``stale_s`` is not a tracking fault); past it: FAULT
  ``tracking``;
- speed scaling: the controller's slider times its runtime scaling below 0.999: FAULT
  ``speed-scaling`` (the trajectory's timing, and with it the dose, would not hold);
- lamp read-back: the digital output bit must equal the command (or the one before it for
  ``LAMP_SETTLE_S`` of controller time from the first package after a change: the write's
  latency, whatever the machine stalled between the last package and the write); past that, two
  packages of mismatch (one, for an output high while commanded low): FAULT ``lamp-mismatch``;
- before the first command: every joint within ``start_tol_rad`` (5 mrad) of the first
  sample, or FAULT ``start-pose`` with nothing moved.

The fault path switches the lamp off first, then tells the caller, then stops servo and
script, each step in its own ``try``.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing as mp
import os
import shutil
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.rt import normal_priority, realtime_priority, wait_until
from uvd.errors import DriverError
from uvd.procs import pid_alive
from uvd.lamp_rule import LampGate, gate_allows


#: Cycles between progress reports to the caller (50 ms: status at 20 Hz during motion).
PROGRESS_EVERY = 25
#: SCHED_FIFO priority of the driver process (when the OS allows it).
RT_PRIORITY = 80
#: The controller's state may be this old (s) before the stream stops: a frozen RTDE output.
STALE_S = 0.05
#: The servo period: the e-series controller's 500 Hz.
PERIOD_S = 0.002
#: Time the driver may take to start a stream (control script upload) before its first report.
STARTUP_S = 5.0
#: Socket errors ur_rtde raises (boost.asio texts) when a call meets a link that just dropped.
_LINK_ERRORS = (
    "already open",
    "broken pipe",
    "connection",
    "end of file",
    "reset by peer",
    "timed out",
)
#: After the last sample the driver holds it until the arm is within SETTLE_TOL_RAD of it on
#: every joint, at most this long (s): servoJ's tracking lags, and a controller may stall.
SETTLE_S = 1.0
SETTLE_TOL_RAD = 0.005
#: How long a stopped program's cause may take to show on the receive link before it is
#: reported as program-stopped (the lamp is already off).
NAMING_S = 1.5
#: Time the driver may take, once it reported a fault, to stop servo and lamp and name the cause.
STOPPING_S = 3.0
#: Fault names the driver may still refine while stopping (a stopped program or a refused
#: servoJ may show as an e-stop or a protective stop on the receive link; a stale state or a
#: lost link may be the other): a driver that dies before it finished is a ``disconnect``.
PROVISIONAL_KINDS = frozenset({"program-stopped", "servo-refused", "stale-state", "disconnect"})
#: Minimum command rate the control script accepts before it stops the program.
WATCHDOG_HZ = 25.0
#: The arm must be this close (rad, every joint) to a stream's first sample before it starts.
START_TOL_RAD = 0.005
#: Speed scaling (slider x runtime) below this stops a stream.
MIN_SPEED_SCALING = 0.999
#: Cycles of lamp read-back mismatch (after the settle allowance) that stop a stream.
LAMP_MISMATCH_CYCLES = 2
#: Controller time (s) after a lamp write during which the read-back may still show the
#: previous level: the write reaches the controller's next cycle, the output shows in the
#: package after it, and the stamp uvd keeps for the write is up to a cycle old. (CI once read
#: the old level 3 cycles after a lamp-off: the simulator, running late, ran cycles back to
#: back without reading its input; it now reads before every cycle, as a controller does.)
LAMP_SETTLE_S = 2.5 * PERIOD_S
#: How far ahead of the sample last sent the measured q may be on the commanded path (s of
#: trajectory). When the driver's process stalls (not scheduled: a loaded machine), the
#: controller's servo coasts to the last target and overshoots it along the path; measured on
#: the simulator (its earlier, weaker servo): an 80 ms stall in a 1.2 rad curved move put the
#: arm 14.5 mrad past the last sample, a false ``tracking`` fault (and 1 of 11 mobile dry
#: runs under load ended so).
#: A push moves the arm off the path, which this does not hide.
TRACK_AHEAD_S = 0.05
#: After a send gap (this process not scheduled for more than 2.5 cycles), each joint's
#: tracking bound is widened for a while by the distance that joint's commanded samples moved
#: during the gap. The controller held the last target meanwhile: the servo
#: stopped at it and overshot it, then caught up when the targets came again, each joint at
#: its own pace, so for a while the arm is off the path in a way uvd itself caused (a
#: calibration dry run in CI: joint 6 19.9 mrad off after a stall of about 90 ms in a
#: 1 rad/s move, a false ``tracking`` fault). The allowance lasts the tracking window plus
#: STALL_RECOVERY times the gap. Modelled offline on the simulator's servo (docs/design.md,
#: Tracking): 396 stalls of 20 to 190 ms at random times in a calibration's 11 moves planned
#: at 0.8 and 0.9 of the joint speed limits all end within it (43 were tracking faults
#: without it). A push outside a gap is held to the plain bound, and the lamp gate works on
#: the measured pose throughout.
STALL_RECOVERY = 5.0
#: The streaming loop is watched by a thread of the driver process: when the loop has not
#: finished a cycle for this long (s) of the watcher's wake-ups (every WATCH_PERIOD_S; what
#: counts: :func:`stuck_time`), it is stuck in an RTDE call. A ur_rtde call
#: blocks that long only when it reconnects a dropped link: the control and IO interfaces do
#: so inline, in the caller's thread, with the interpreter lock released (CI: a dropped link
#: kept the driver silent past the run's 0.5 s heartbeat, a ``heartbeat`` fault where the
#: cause was ``disconnect``). The watcher tells the caller, which stops the driver process at
#: once (its sockets close, the control script's watchdog stops the program and the
#: controller drops the lamp) and names the fault ``disconnect``. A loop stuck in Python code
#: holds the lock: the heartbeat catches it.
STUCK_S = 0.25
WATCH_PERIOD_S = 0.02
#: Bound of a state request between motions (s): a tick never waits longer for it.
STATE_TIMEOUT_S = 0.02
#: A state request's answer may instead be a late answer to an earlier state request sent at
#: most this long ago (s): on a loaded machine a driver that answers in 30 ms still gives
#: every 20 ms tick a reading at most a tick or two old, where waiting for each request's own
#: answer would make every tick wait past its bound and take none.
STATE_MAX_AGE_S = 0.25


class StateTimeout(DriverError):
    """The driver did not answer a state request within its bound (it may be busy)."""


@dataclass(frozen=True)
class StreamChecks:
    """What the stream loop checks every cycle besides the safety state (module docstring).

    ``gate``: the lamp-on rule's data (None: the schedule alone, e.g. a benchmark sweep);
    ``track_tol_rad``: the tracking bound (rad); ``track_window_s``: how far back along the
    commanded path the measured q may be (s); ``tcp``: the TCP offset uvd sets on the
    controller before streaming ([x, y, z, rx, ry, rz], m and rad; None: leave it);
    ``payload_kg``, ``payload_cog_m``: the payload set with it."""

    gate: LampGate | None = None
    track_tol_rad: float = 0.01
    track_window_s: float = 0.3
    tcp: tuple[float, ...] | None = None
    payload_kg: float | None = None
    payload_cog_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_tol_rad: float = START_TOL_RAD
    #: lamp-on time this stream may use (s; the run's ``run.max_lamp_on_s`` less what it
    #: used); past it: lamp off, FAULT ``lamp-time``. None: no limit
    lamp_budget_s: float | None = None


def servo_lag_s(lookahead_s: float, gain: float) -> float:
    """The modelled servoJ lag (time constant, s): lookahead / 3 * 300 / gain."""
    return max(lookahead_s, 0.03) / 3.0 * 300.0 / max(gain, 100.0)


class StreamFault(DriverError):
    """Streaming stopped on a fault; ``t_reached`` is the trajectory time last commanded;
    ``stats``: the stream's timing up to the fault (:class:`StreamResult`'s fields; None
    when it never started cycling)."""

    def __init__(
        self, kind: str, t_reached: float, detail: str = "", stats: dict[str, Any] | None = None
    ):
        super().__init__(
            f"streaming stopped: {kind} at t = {t_reached:.3f} s{': ' + detail if detail else ''}"
        )
        self.kind, self.t_reached, self.detail = kind, t_reached, detail
        self.stats = stats


@dataclass(frozen=True)
class ArmState:
    q: tuple[float, ...]
    tcp_pose: tuple[float, ...]
    robot_mode: int
    safety_mode: int
    protective_stop: bool
    emergency_stop: bool
    digital_in: int
    digital_out: int
    connected: bool


@dataclass(frozen=True)
class StreamProgress:
    """The latest report of a running stream: trajectory time commanded, measured q, lamp."""

    t_reached: float
    q: tuple[float, ...]
    lamp_on: bool
    age_s: float  # since this report arrived (the driver's heartbeat)


@dataclass(frozen=True)
class StreamResult:
    t_reached: float
    cycles: int
    late_cycles: int
    period_ms_p50: float
    period_ms_p99: float
    period_ms_max: float
    checks_us_p50: float = 0.0  # the per-cycle checks (FK, gate, tracking, read-back), us
    checks_us_max: float = 0.0
    lamp_on_s: float = 0.0  # cycles the lamp was commanded on, times 2 ms
    gated_cycles: int = 0  # schedule on, measured pose off the target: lamp kept off
    #: the longest interval between two commands reaching the controller's link (ms; the
    #: first is measured from the watchdog's arming): what the RTDE watchdog sees
    send_gap_ms_max: float = 0.0
    send_gap_at_s: float = 0.0  # the trajectory time it ended at (s)
    setup_ms: float = 0.0  # the control script's upload to the first servoJ (ms)


@dataclass(frozen=True)
class Preflight:
    """What the controller says before anything moves (:meth:`UrRtdeArm.preflight`)."""

    robot_mode: int
    safety_mode: int
    remote_control: bool | None  # None: the dashboard did not answer
    serial: str | None
    speed_slider: float  # target_speed_fraction
    speed_scaling: float
    q: tuple[float, ...]
    tcp_pose: tuple[float, ...]  # with uvd's TCP set, UR base frame
    tcp_offset: tuple[float, ...] | None  # read back after uvd set it
    payload_kg: float
    payload_cog_m: tuple[float, ...]
    detail: dict[str, str] = field(default_factory=dict)  # what could not be read, why


def _run_wait_s(tid: int | None = None) -> float:
    """Seconds a thread (``tid``, a native id; None: the calling one) has been runnable but
    waiting for a CPU (Linux schedstat; 0 where it cannot be read)."""
    path = "/proc/thread-self/schedstat" if tid is None else f"/proc/self/task/{tid}/schedstat"
    try:
        with open(path, "rb") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, ValueError, IndexError):
        return 0.0


def stuck_time(dt_s: float, own_wait_s: float, loop_wait_s: float = 0.0) -> float:
    """What a watcher's wake-up ``dt_s`` after the last one adds to a loop's stuck time,
    given that the watcher waited ``own_wait_s`` of it for a CPU and the loop's thread
    ``loop_wait_s``. Nothing when the loop waited for a CPU for half of it or more (a loaded
    machine: not a call that blocks), or when the watcher was late (over 3 periods) other than
    for want of a CPU (the process was stopped, or the watcher waited for the interpreter
    lock, which the loop held: not blocked in a call); else all of it."""
    if loop_wait_s >= 0.5 * dt_s:
        return 0.0
    if dt_s < 3 * WATCH_PERIOD_S or own_wait_s >= 0.5 * (dt_s - WATCH_PERIOD_S):
        return dt_s
    return 0.0


class LoopWatch:
    """A thread beside the streaming loop: reports ``("stuck", t_reached, s)`` once when the
    loop's :attr:`beat` has not changed for STUCK_S (:func:`stuck_time`). ``start`` is called
    from the loop's thread; ``stop`` before the loop sends its own last word, under ``lock``
    (the pipe's), so no report follows it."""

    def __init__(self, send: Any, t_reached: Any, lock: Any) -> None:
        self.beat = -1
        self._send, self._t_reached, self._lock = send, t_reached, lock
        self._done = threading.Event()
        self._loop_tid: int | None = None

    def start(self) -> None:
        self._loop_tid = threading.get_native_id()
        threading.Thread(target=self._run, name="uvd-loop-watch", daemon=True).start()

    def stop(self) -> None:
        self._done.set()

    def _run(self) -> None:
        tid = self._loop_tid
        seen, stuck, woke = self.beat, 0.0, time.monotonic()
        own0, loop0 = _run_wait_s(), _run_wait_s(tid)
        while not self._done.wait(WATCH_PERIOD_S):
            now = time.monotonic()
            dt, woke = now - woke, now
            own, loop = _run_wait_s(), _run_wait_s(tid)
            d_own, d_loop, own0, loop0 = own - own0, loop - loop0, own, loop
            if self.beat != seen:
                seen, stuck = self.beat, 0.0
                continue
            stuck += stuck_time(dt, d_own, d_loop)
            if stuck >= STUCK_S - 1e-9:
                with self._lock:
                    if self._done.is_set():  # the loop spoke meanwhile
                        return
                    try:
                        self._send(("stuck", self._t_reached(), stuck))
                    except Exception:  # noqa: BLE001 - the caller is gone: nothing to tell
                        pass
                return


def _stream_worker(
    host: str,
    recv: Any,
    io: Any,
    t: NDArray[np.float64],
    q: NDArray[np.float64],
    lamp: NDArray[np.bool_],
    lamp_output: int,
    interlock_input: int | None,
    lookahead: float,
    gain: float,
    out: Any,
    stop: Any = None,
    stale_s: float = STALE_S,
    watchdog_hz: float = WATCHDOG_HZ,
    checks: StreamChecks | None = None,
    presence_inputs: tuple[int, ...] = (),
    tag: Any = None,
) -> None:
    """The streaming loop, in the driver process, with its receive and IO interfaces (an
    input field belongs to one RTDE connection: a second IO interface would be refused)."""
    import rtde_control

    chk = checks or StreamChecks()
    k_reached = 0
    lamp_on = False
    recent_gap = [-1.0]  # when controller state last came back after a stale gap
    ctrl: Any = None
    send_lock = threading.RLock()  # the loop and its watcher share the pipe

    def send(msg: tuple[Any, ...]) -> None:
        with send_lock:
            out.send((tag, *msg))

    watch = LoopWatch(send, lambda: float(t[k_reached]), send_lock)

    for th in _PENDING_DISCONNECT:
        th.join(5.0)

    def lamp_off() -> None:
        try:
            io.setStandardDigitalOut(lamp_output, False)
        except Exception:  # noqa: BLE001 - the link may be gone: the controller's safety I/O acts
            pass

    def fault(kind: str, detail: str = "") -> None:
        # lamp off first (nothing before it can fail and skip it), then tell the caller at
        # once (servo stop and naming the cause can each wait on a dead link, and the caller
        # must not mistake that wait for a hung driver), then stop servo and script
        t_fault = time.monotonic()
        lamp_off()
        try:
            with send_lock:  # no stuck report after this one: STOPPING_S bounds what follows
                watch.stop()
                send(("stopping", kind, float(t[k_reached]), detail))
        except Exception:  # noqa: BLE001 - the caller's pipe may be gone: stop the arm anyway
            pass
        if kind in ("lamp-mismatch", "disconnect"):
            # the output does not follow uvd's writes (or a reconnected link's inputs satisfy
            # the script's watchdog): stop the script, so the controller drops its outputs
            # (the I/O setting uvd requires: outputs low when no program runs)
            try:
                if ctrl is not None:
                    ctrl.stopScript()
            except Exception:  # noqa: BLE001 - still down: the watchdog stops the program
                pass
        try:
            if ctrl is not None:
                ctrl.servoStop(10.0)
        except Exception:  # noqa: BLE001 - the link may be gone: the script's watchdog stops
            pass
        if kind == "disconnect":
            lamp_off()  # again, now that the links may be back
        if kind in ("program-stopped", "disconnect", "servo-refused"):
            # the interfaces see the controller on separate links (the control interface may
            # see a safety stop first, and refuse servoJ): give the safety state a moment to
            # arrive on the receive link, then name the cause (lamp and servo are already
            # stopped and the caller was told; only the name waits: up to NAMING_S, as the
            # simulator's state can pause 100 ms and more under load)
            deadline = time.monotonic() + NAMING_S
            while time.monotonic() < deadline:
                try:
                    if recv.isEmergencyStopped():
                        kind, detail = "estop", "emergency stop"
                        break
                    if recv.isProtectiveStopped():
                        kind, detail = "protective-stop", "protective stop"
                        break
                except Exception:  # noqa: BLE001 - the link may come back within the wait
                    pass
                time.sleep(0.005)
            else:
                if (
                    kind == "program-stopped"
                    and recent_gap[0] > 0
                    and t_fault - recent_gap[0] < 1.1
                ):
                    kind, detail = (
                        "stale-state",
                        "controller state stalled; the script's watchdog stopped the program",
                    )
        try:
            send(("fault", kind, float(t[k_reached]), detail, stats()))
        except Exception:  # noqa: BLE001 - the caller is gone; the lamp is off
            pass

    # before anything moves: the arm where the trajectory starts (a plan sampled before the
    # arm moved, or a push since, would make the first servoJ a jump)
    try:
        q_now = np.asarray(recv.getActualQ(), np.float64)
    except Exception as e:  # noqa: BLE001 - any failure to read: nothing moved, say why
        lamp_off()
        send(("fault", "disconnect", 0.0, f"cannot read the arm's joint angles ({e})"))
        return
    off = float(np.abs(q_now - q[0]).max()) if len(q_now) == 6 else np.inf
    if off > chk.start_tol_rad:
        lamp_off()
        j = int(np.argmax(np.abs(q_now - q[0]))) if len(q_now) == 6 else 0
        send(
            (
                "fault",
                "start-pose",
                float(t[0]),
                f"joint {j + 1} is {1000 * off:.1f} mrad from the trajectory's first sample "
                f"(allowed {1000 * chk.start_tol_rad:.0f}); nothing moved",
            )
        )
        return
    import gc

    # everything that takes time before the control script starts, not while it runs idle
    # (measured on a loaded 2-core VM: the gate kernel's first call 1.1 to 1.9 s, a full
    # collection 0.2 s; the preflight loads the kernel, see warm_gate)
    gate = chk.gate
    cos_angle = 1.0
    if gate is not None:  # the kernel for these arrays' types, before the loop, not in a cycle
        cos_angle = float(np.cos(np.radians(gate.angle_deg)))
        gate_allows(gate, np.ascontiguousarray(q[0]), cos_angle)
    gc.collect()
    t_setup = time.monotonic()
    try:
        ctrl = rtde_control.RTDEControlInterface(
            host, -1.0, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, 50002, RT_PRIORITY
        )
    except RuntimeError as e:
        send(("fault", "connect", 0.0, str(e)))
        return
    window = max(1, int(round(chk.track_window_s / PERIOD_S)))
    ahead = int(round(TRACK_AHEAD_S / PERIOD_S))
    lamp_bit = 1 << lamp_output
    presence_mask = sum(1 << n for n in presence_inputs)
    periods: list[float] = []
    checks_s: list[float] = []
    late = 0
    gated = 0
    lamp_cycles = 0
    sgap = [0.0, 0.0, 0.0]  # last command sent (monotonic), longest gap (s), its t (s)
    setup = [0.0]  # control script upload to the first servoJ (s)

    def stats() -> dict[str, Any] | None:
        if not periods:
            return None
        p = np.asarray(periods) * 1e3
        cu = np.asarray(checks_s) * 1e6 if checks_s else np.zeros(1)
        return {
            "t_reached": float(t[k_reached]),
            "cycles": len(periods) + 1,
            "late_cycles": late,
            "period_ms_p50": float(np.median(p)),
            "period_ms_p99": float(np.percentile(p, 99)),
            "period_ms_max": float(p.max()),
            "checks_us_p50": float(np.median(cu)),
            "checks_us_max": float(cu.max()),
            "lamp_on_s": lamp_cycles * PERIOD_S,
            "gated_cycles": gated,
            "send_gap_ms_max": sgap[1] * 1e3,
            "send_gap_at_s": sgap[2],
            "setup_ms": setup[0] * 1e3,
        }

    mismatch = 0
    stall_allow = np.zeros(6)  # per joint: the tracking allowance after a send gap (rad)
    stall_until, stall_gap = -1.0, 0.0
    lamp_prev = False  # the command before the last change (read-back latency)
    lamp_changed_ts = -1.0  # controller time of the first package after the last change
    lamp_change_pending = False  # a change sent, no package after it yet
    gc.disable()  # no collector pause inside the 2 ms loop
    try:
        lamp_off()
        if chk.tcp is not None:
            ctrl.setTcp(list(chk.tcp))
        if chk.payload_kg is not None:
            ctrl.setPayload(chk.payload_kg, list(chk.payload_cog_m))
        # the control script stops the program (and the controller drops the lamp output) if
        # this loop stops feeding it for 1/25 s: a hung process or a lost link cannot leave
        # the lamp on
        ctrl.setWatchdog(watchdog_hz)
        sgap[0] = time.monotonic()
        last = None
        stamp, stamp_seen = -1.0, time.monotonic()
        recent_gap[0] = -1.0
        n_traj = len(t)
        # start the cycle just after a controller cycle: a fresh state package means one has
        # just run, so each command arrives early in the next cycle and a late wake-up of up
        # to most of a period still reaches that cycle (a phase near the controller's cycle
        # boundary would turn small jitter into skipped and doubled commands)
        ts0, deadline = recv.getTimestamp(), time.monotonic() + 4 * PERIOD_S
        while recv.getTimestamp() == ts0 and time.monotonic() < deadline:
            time.sleep(0.0001)
        watch.start()
        for k in range(n_traj + int(SETTLE_S / PERIOD_S)):
            watch.beat = k
            qa = np.asarray(recv.getActualQ(), np.float64)
            if k >= n_traj:
                # past the last sample: hold it until the arm is there (a controller that lagged
                # behind, e.g. a stalled simulator, would otherwise stop short of the end)
                if np.abs(qa - q[-1]).max() <= SETTLE_TOL_RAD:
                    break
            kq = min(k, n_traj - 1)
            now = time.monotonic()
            if last is None:
                cycle_end = now
            cycle_end += PERIOD_S
            if cycle_end < now:
                # this process was not scheduled for more than a cycle (a loaded machine):
                # the cycles it missed are skipped, in phase, not caught up. Sending their
                # targets back to back would reach the controller in one cycle as one jump of
                # that many samples (a protective stop); the arm instead waits out the stall
                # where it is, and the trajectory goes on from the sample it reached.
                cycle_end += PERIOD_S * float(np.ceil((now - cycle_end) / PERIOD_S))
            if last is not None:
                periods.append(now - last)
                if now - last > 0.004:
                    late += 1
                if now - last > 2.5 * PERIOD_S and k > 0:
                    # a send gap: the controller held the last sample sent meanwhile
                    # (STALL_RECOVERY); each joint's bound widens by how far its own samples
                    # moved in that time
                    held = now - last - PERIOD_S
                    h = min(k - 1, n_traj - 1)
                    m = int(np.ceil(held / PERIOD_S))
                    moved = np.abs(q[min(h + m, n_traj - 1)] - q[h])
                    if now >= stall_until:
                        stall_allow[:], stall_gap = 0.0, 0.0
                    np.maximum(stall_allow, moved, out=stall_allow)
                    stall_until = max(stall_until, now + chk.track_window_s + STALL_RECOVERY * held)
                    stall_gap = max(stall_gap, held)
            last = now
            if not (ctrl.isConnected() and recv.isConnected()):
                return fault("disconnect", "RTDE connection lost")
            ts = recv.getTimestamp()
            fresh = ts != stamp
            if fresh:
                gap = now - stamp_seen
                if gap > stale_s:
                    # state resumed after a gap: the watchdog may have stopped the program in it
                    recent_gap[0] = now
                stamp, stamp_seen = ts, now
            elif now - stamp_seen > stale_s:
                return fault(
                    "stale-state", f"no controller state for {1000 * (now - stamp_seen):.0f} ms"
                )
            if recv.isEmergencyStopped():
                return fault("estop", "emergency stop")
            if recv.isProtectiveStopped():
                return fault("protective-stop", "protective stop")
            din = recv.getActualDigitalInputBits()
            if interlock_input is not None and not (din >> interlock_input & 1):
                return fault("interlock", f"interlock input {interlock_input} opened")
            if presence_mask and (din & presence_mask) != presence_mask:
                low = [n for n in presence_inputs if not din >> n & 1]
                return fault("presence", f"presence input {low[0]} low: someone is near")
            if not ctrl.isProgramRunning():
                return fault("program-stopped", "the control script is not running")
            if stop is not None and stop.is_set():
                return fault("stopped", "stop requested by uvd")
            c0 = time.perf_counter()
            scaling = recv.getSpeedScaling() * recv.getTargetSpeedFraction()
            if scaling < MIN_SPEED_SCALING:
                return fault(
                    "speed-scaling",
                    f"speed scaling {scaling:.2f} (the pendant slider or the controller slowed "
                    "the arm): the trajectory's timing and dose would not hold",
                )
            # tracking: the measured q on the commanded path within the lag window, or a
            # little ahead of the sample sent (TRACK_AHEAD_S: when this process stalled, the
            # servo coasting to the last target overshoots it along the path)
            lo = max(0, kq - window)
            recovering = now < stall_until
            if recovering:  # each joint beyond its own allowance
                dev = (np.abs(q[lo : kq + 1 + ahead] - qa) - stall_allow).max(axis=1)
            else:
                dev = np.abs(q[lo : kq + 1 + ahead] - qa).max(axis=1)
            err = float(dev.min())
            if err > chk.track_tol_rad:
                dj = np.abs(q[lo + int(np.argmin(dev))] - qa) - (stall_allow if recovering else 0)
                j = int(np.argmax(dj))
                err = float(np.abs(q[lo + int(np.argmin(dev))] - qa)[j])
                extra = (
                    f", {1000 * stall_allow[j]:.0f} more for it after a "
                    f"{1000 * stall_gap:.0f} ms send gap"
                    if recovering
                    else ""
                )
                return fault(
                    "tracking",
                    f"joint {j + 1} is {1000 * err:.1f} mrad off the commanded path "
                    f"(allowed {1000 * chk.track_tol_rad:.0f} mrad within "
                    f"{chk.track_window_s:.2f} s of lag{extra})",
                )
            # lamp read-back, on each fresh state package: the bit must be the command, or
            # the one before it while the change is within LAMP_SETTLE_S of latency (controller
            # time, so a paused controller is not a mismatch); two packages in a row wrong:
            # fault
            if fresh:
                if lamp_change_pending:
                    # the latency allowance starts at the first package after the write, not
                    # at the one before it: a machine that stalled between the two (a soak at
                    # load 6: the controller's first cycle after a 23 ms stall reported the
                    # old bit, 25 ms of controller time after the last package seen, before
                    # the write reached it) is not a mismatch
                    lamp_changed_ts, lamp_change_pending = ts, False
                bit = bool(recv.getActualDigitalOutputBits() & lamp_bit)
                settling = ts <= lamp_changed_ts + LAMP_SETTLE_S
                if bit != lamp_on and not (settling and bit == lamp_prev):
                    mismatch += 1
                    # the lamp on while uvd commands it off is the dangerous direction: past
                    # the latency allowance one package suffices (off while on: two)
                    if mismatch >= LAMP_MISMATCH_CYCLES or (bit and not lamp_on):
                        return fault(
                            "lamp-mismatch",
                            f"digital output {lamp_output} reads {'high' if bit else 'low'} "
                            f"while uvd commands it {'on' if lamp_on else 'off'}",
                        )
                else:
                    mismatch = 0
            want = bool(lamp[kq]) and k < n_traj  # the lamp is off while settling
            if want and gate is not None:
                if not gate_allows(gate, qa, cos_angle):
                    want = False
                    gated += 1
            checks_s.append(time.perf_counter() - c0)
            ok = ctrl.servoJ(q[kq].tolist(), 0.0, 0.0, 0.002, lookahead, gain)
            if not ok:
                return fault("servo-refused", "servoJ was refused")
            sent = time.monotonic()
            if k == 0:
                setup[0] = sent - t_setup
            if sent - sgap[0] > sgap[1]:
                sgap[1], sgap[2] = sent - sgap[0], float(t[kq])
            sgap[0] = sent
            if want != lamp_on:
                lamp_prev, lamp_change_pending = lamp_on, True
                if io.setStandardDigitalOut(lamp_output, want) is False and want:
                    return fault("lamp-mismatch", "the controller refused the lamp output write")
                lamp_on = want
            lamp_cycles += lamp_on
            if chk.lamp_budget_s is not None and lamp_cycles * PERIOD_S > chk.lamp_budget_s:
                return fault(
                    "lamp-time",
                    f"the lamp has been on {lamp_cycles * PERIOD_S:.1f} s, the run's limit "
                    "(run.max_lamp_on_s) is reached",
                )
            k_reached = kq
            if k % PROGRESS_EVERY == 0:
                # the caller keeps t_reached even if this process dies; q for status and resume
                send(("progress", float(t[kq]), tuple(qa.tolist()), lamp_on))
            wait_until(cycle_end)
        lamp_off()
        ctrl.servoStop(10.0)
        res = stats() or {"t_reached": float(t[k_reached]), "cycles": 0, "late_cycles": 0}
        res.setdefault("period_ms_p50", 0.0)
        res.setdefault("period_ms_p99", 0.0)
        res.setdefault("period_ms_max", 0.0)
        res["cycles"] = len(t)
        with send_lock:  # the watcher stays on through servoStop, and says nothing after this
            watch.stop()
            send(("done", res))
    except Exception as e:  # noqa: BLE001 - anything unexpected: lamp off, stop, report
        what = str(e).splitlines()[0] if str(e) else type(e).__name__
        # a call on a link that just dropped raises from ur_rtde's reconnect ("open: Already
        # open")
        try:
            linked = ctrl.isConnected() and recv.isConnected() and io is not None
        except Exception:  # noqa: BLE001 - any failure to ask means the link is down
            linked = False
        if not linked or any(m in what.lower() for m in _LINK_ERRORS):
            fault("disconnect", f"RTDE connection lost ({what})")
        else:
            fault("error", what)
    finally:
        watch.stop()
        gc.enable()
        # ur_rtde's disconnect waits about 0.5 s for the script to stop: in the background,
        # so the driver answers the caller's next request (state, lamp) at once
        th = threading.Thread(target=_quiet_disconnect, args=(ctrl,), daemon=True)
        th.start()
        _PENDING_DISCONNECT[:] = [th]


#: the last stream's control interface, still disconnecting (the next stream waits for it:
#: its stopScript would stop the new script)
_PENDING_DISCONNECT: list[threading.Thread] = []


def _quiet_disconnect(x: Any) -> None:
    try:
        x.disconnect()
    except Exception:  # noqa: BLE001 - a disconnect of a dead link may raise anything: done
        pass


def _preflight(host: str, recv: Any, checks: StreamChecks) -> dict[str, Any]:
    """The controller's readings before anything moves (:class:`Preflight`'s fields): the
    dashboard (remote control, serial number), the receive link (modes, slider, scaling,
    payload), and a control interface that sets uvd's TCP and payload and reads them back.
    Nothing moves: the control script is uploaded, set up, and stopped again."""
    import dashboard_client
    import rtde_control

    detail: dict[str, str] = {}
    remote: bool | None = None
    serial: str | None = None
    try:
        db = dashboard_client.DashboardClient(host)
        db.connect(2000)
        try:
            remote = bool(db.isInRemoteControl())
            serial = str(db.getSerialNumber()).strip()
        finally:
            db.disconnect()
    except Exception as e:  # noqa: BLE001 - the dashboard's absence is an item of the preflight
        detail["dashboard"] = str(e).splitlines()[0] if str(e) else type(e).__name__
    tcp_offset = None
    if recv.getRobotMode() == 7 and recv.getSafetyMode() == 1:
        ctrl: Any = None
        try:
            ctrl = rtde_control.RTDEControlInterface(
                host, -1.0, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT
            )
            if checks.tcp is not None:
                ctrl.setTcp(list(checks.tcp))
            if checks.payload_kg is not None:
                ctrl.setPayload(checks.payload_kg, list(checks.payload_cog_m))
            tcp_offset = tuple(ctrl.getTCPOffset())
            time.sleep(0.05)  # the receive link's next packages carry the new TCP pose
        except Exception as e:  # noqa: BLE001 - reported as the preflight's TCP item
            detail["tcp"] = str(e).splitlines()[0] if str(e) else type(e).__name__
        finally:
            if ctrl is not None:
                _quiet_disconnect(ctrl)
    return {
        "robot_mode": int(recv.getRobotMode()),
        "safety_mode": int(recv.getSafetyMode()),
        "remote_control": remote,
        "serial": serial,
        "speed_slider": float(recv.getTargetSpeedFraction()),
        "speed_scaling": float(recv.getSpeedScaling()),
        "q": tuple(recv.getActualQ()),
        "tcp_pose": tuple(recv.getActualTCPPose()),
        "tcp_offset": tcp_offset,
        "payload_kg": float(recv.getPayload()),
        "payload_cog_m": tuple(recv.getPayloadCog()),
        "detail": detail,
    }


def warm_gate() -> float:
    """Load (or compile) the lamp gate's kernel for the types a stream's gate has; returns
    the seconds it took. The driver does it with the preflight, at normal priority: a
    stream's first call would otherwise take 1 to 2 s (numba's cache load, measured on a
    loaded 2-core VM) in the stream's set-up."""
    t0 = time.monotonic()
    z = np.zeros(6)
    pts = np.zeros((1, 3))
    nrm = np.array([[0.0, 0.0, 1.0]])
    gate_allows(LampGate(z, z, z, z, np.eye(4), pts, nrm, 0.1, 0.005, 5.0, 0.1), z, 1.0)
    return time.monotonic() - t0


SPOOL_PREFIX = "uvd-traj-"


def _spool_dir(base: str | None) -> str:
    """A private folder (mode 0700) for trajectories handed to the driver process, named for
    this process; folders that processes now gone left (killed before they could remove
    them) are removed first."""
    root = base or tempfile.gettempdir()
    with contextlib.suppress(OSError):
        for name in os.listdir(root):
            if not name.startswith(SPOOL_PREFIX):
                continue
            pid = name[len(SPOOL_PREFIX) :].partition("-")[0]
            if pid.isdigit() and not pid_alive(int(pid)):
                shutil.rmtree(os.path.join(root, name), ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{SPOOL_PREFIX}{os.getpid()}-", dir=root)


def _spool_bases() -> list[str | None]:
    """Where trajectories are written: in memory (``/dev/shm``) where the system has it,
    else the temporary folder."""
    shm = "/dev/shm"
    return [shm, None] if os.path.isdir(shm) and os.access(shm, os.W_OK) else [None]


def _put_trajectory(
    folder: str, t: NDArray[np.float64], q: NDArray[np.float64], lamp: NDArray[np.bool_]
) -> str:
    """Write a trajectory for the driver process: one ``.npy`` of rows ``t, q1..q6, lamp``.

    A tick hands a stream over this way, not through the pipe: a 60 s trajectory is 1.7 MB,
    and a pipe write that size waits for the driver process to read every 64 kB of it (under
    load, a write that waited 145 ms against 17 ms through a file, measured side by side; a
    426 ms EXECUTE tick in a soak). The file is written whole before its path is sent."""
    rows = np.empty((len(t), 8))
    rows[:, 0], rows[:, 1:7], rows[:, 7] = t, q, lamp
    fd, path = tempfile.mkstemp(suffix=".npy", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, rows, allow_pickle=False)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(path)
        raise
    return path


def _take_trajectory(
    path: str,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Read (and remove) a trajectory :func:`_put_trajectory` wrote."""
    try:
        rows = np.load(path, allow_pickle=False)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
    return rows[:, 0].copy(), rows[:, 1:7].copy(), rows[:, 7] > 0.5


def _driver_main(
    host: str,
    lamp_output: int,
    interlock_input: int | None,
    lookahead: float,
    gain: float,
    conn: Any,
    stop: Any = None,
    stale_s: float = STALE_S,
    watchdog_hz: float = WATCHDOG_HZ,
    presence_inputs: tuple[int, ...] = (),
) -> None:
    """The driver process: it alone holds ur_rtde interfaces (a dropped link can abort a
    process from ur_rtde's receive thread; it must not be uvd's). Every request is
    ``(id, op, ...)`` and every reply ``(id, status, ...)``: the caller drops a late reply
    to a request it gave up on instead of taking it as the answer to the next one."""
    import rtde_io
    import rtde_receive

    rt = realtime_priority(RT_PRIORITY)  # nothing else in uvd may delay a cycle
    try:
        recv = rtde_receive.RTDEReceiveInterface(
            host, -1.0, [], False, False, RT_PRIORITY if rt else 0
        )
        io = rtde_io.RTDEIOInterface(host)
    except RuntimeError as e:
        conn.send((0, "error", f"{host}: cannot connect to the controller ({e})"))
        return
    conn.send((0, "ok", {"sched_fifo": rt}))
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            break
        rid, op = req[0], req[1]
        try:
            if op == "state":
                conn.send(
                    (
                        rid,
                        "ok",
                        (
                            tuple(recv.getActualQ()),
                            tuple(recv.getActualTCPPose()),
                            recv.getRobotMode(),
                            recv.getSafetyMode(),
                            recv.isProtectiveStopped(),
                            recv.isEmergencyStopped(),
                            recv.getActualDigitalInputBits(),
                            recv.getActualDigitalOutputBits(),
                            recv.isConnected(),
                        ),
                    )
                )
            elif op == "lamp":
                ok = io.setStandardDigitalOut(lamp_output, bool(req[2]))
                conn.send((rid, "ok" if ok is not False else "error", "output write refused"))
            elif op == "output":
                ok = io.setStandardDigitalOut(int(req[2]), bool(req[3]))
                conn.send((rid, "ok" if ok is not False else "error", "output write refused"))
            elif op == "preflight":
                with normal_priority():
                    warm_gate()  # before any stream, off SCHED_FIFO
                conn.send((rid, "ok", _preflight(host, recv, req[2])))
            elif op == "execute":
                try:
                    t, q, lamp = _take_trajectory(req[2])
                except (OSError, ValueError) as e:  # no stream: nothing was commanded
                    conn.send((rid, "error", f"the trajectory handed to the driver: {e}"))
                    continue
                _stream_worker(
                    host,
                    recv,
                    io,
                    t,
                    q,
                    lamp,
                    lamp_output,
                    interlock_input,
                    lookahead,
                    gain,
                    conn,
                    stop,
                    stale_s,
                    watchdog_hz,
                    req[3],
                    presence_inputs,
                    rid,
                )
            elif op == "quit":
                break
        except RuntimeError as e:
            conn.send((rid, "error", str(e).splitlines()[0] if str(e) else "ur_rtde error"))
    for th in _PENDING_DISCONNECT:
        th.join(3.0)
    for x in (recv, io):
        try:
            x.disconnect()
        except Exception:  # noqa: BLE001 - a disconnect of a dead link may raise anything: done
            pass


class UrRtdeArm:
    """A UR arm (real or simulated) through ur_rtde 1.6.5, from a dedicated driver process.

    It implements :class:`drivers.protocols.Arm`."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        lamp_output: int = 0,
        interlock_input: int | None = None,
        lookahead_s: float = 0.1,
        gain: float = 300.0,
        stale_s: float = STALE_S,
        watchdog_hz: float = WATCHDOG_HZ,
        presence_inputs: tuple[int, ...] = (),
    ):
        if not 0 <= lamp_output <= 7:
            raise DriverError(f"lamp_output {lamp_output}: a standard digital output is 0 to 7")
        if not 0.03 <= lookahead_s <= 0.2:
            raise DriverError(f"lookahead_s {lookahead_s}: servoJ allows 0.03 to 0.2 s")
        self.host, self.lamp_output, self.interlock_input = host, lamp_output, interlock_input
        self.lookahead, self.gain = lookahead_s, gain
        self.stale_s, self.watchdog_hz = stale_s, watchdog_hz
        self.presence_inputs = tuple(presence_inputs)
        self._proc: Any = None
        self._conn: Any = None
        self._stream: dict[str, Any] | None = None
        self._stop: Any = None
        self._ids = itertools.count(1)
        #: state requests not yet answered: id -> when sent (monotonic)
        self._state_sent: dict[int, float] = {}
        #: whether the driver process got SCHED_FIFO (None: not connected yet)
        self.sched_fifo: bool | None = None
        #: where trajectories are handed to the driver (made at the first stream; removed,
        #: with what a dead driver left unread, when the driver ends)
        self._spool: str | None = None
        self._spool_gone: weakref.finalize[Any, Any] | None = None

    def connect(self, timeout_s: float = 20.0) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self._stop = ctx.Event()
        self._proc = ctx.Process(
            target=_driver_main,
            args=(
                self.host,
                self.lamp_output,
                self.interlock_input,
                self.lookahead,
                self.gain,
                child,
                self._stop,
                self.stale_s,
                self.watchdog_hz,
                self.presence_inputs,
            ),
            daemon=True,
        )
        self._proc.start()
        self._conn = parent
        status, detail = self._reply(0, timeout_s, "connect")
        if status != "ok":
            self.disconnect()
            raise DriverError(detail)
        self.sched_fifo = bool(detail.get("sched_fifo")) if isinstance(detail, dict) else None

    def _reply(
        self, rid: int, timeout_s: float, what: str, accept: dict[int, float] | None = None
    ) -> tuple[Any, ...]:
        """The reply to request ``rid``, or to one of the earlier requests in ``accept`` (which
        it and every older id leave); replies to other earlier requests (given up on) are
        dropped."""
        if self._conn is None:
            raise DriverError("not connected")
        deadline = time.monotonic() + timeout_s
        try:
            while True:
                # a caller starved of the interpreter past the deadline still takes a reply
                # that is already there (poll(0)): only the driver's silence times out
                left = max(0.0, deadline - time.monotonic())
                if not self._conn.poll(left):
                    raise StateTimeout(
                        f"{self.host}: no answer to {what} within {1000 * timeout_s:.0f} ms"
                    )
                msg = tuple(self._conn.recv())
                if accept is not None and msg[0] in accept:
                    for r in [r for r in accept if r <= msg[0]]:
                        del accept[r]
                    return msg[1:]
                if msg[0] == rid:
                    return msg[1:]
        except (EOFError, OSError, BrokenPipeError):
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None

    def _call(self, req: tuple[Any, ...], timeout_s: float = 10.0) -> Any:
        if self._conn is None:
            raise DriverError("not connected")
        if self._stream is not None:
            raise DriverError(f"{req[0]}: not while a trajectory is streaming (use poll_execute)")
        rid = next(self._ids)
        try:
            self._conn.send((rid, *req))
        except (OSError, BrokenPipeError):
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None
        status, detail = self._reply(rid, timeout_s, req[0])[:2]
        if status != "ok":
            raise DriverError(f"{self.host}: {detail}")
        return detail

    def disconnect(self) -> None:
        """Stop a running stream first (servoStop, lamp off in the driver), then end the
        driver process."""
        if self._stream is not None and self._conn is not None:
            self.request_stop()
            deadline = time.monotonic() + 0.5
            while self._stream is not None and time.monotonic() < deadline:
                try:
                    self.poll_execute(0.05)
                except DriverError:
                    break
            if self._stream is not None:  # no answer: kill it; the script's watchdog stops
                self.abandon_stream()
        self._stream = None
        if self._conn is not None:
            try:
                self._conn.send((next(self._ids), "quit"))
            except (OSError, BrokenPipeError):
                pass
        if self._proc is not None:
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(1.0)
        self._proc = self._conn = None
        self._drop_spool()

    def _write_trajectory(
        self, t: NDArray[np.float64], q: NDArray[np.float64], lamp: NDArray[np.bool_]
    ) -> str:
        """The trajectory's file for the driver (:func:`_put_trajectory`): in this arm's
        folder, or a new one in ``/dev/shm`` or else the temporary folder when that is full
        or refused; :class:`DriverError` when none takes it (nothing was streamed)."""
        why = ""
        if self._spool is not None:
            try:
                return _put_trajectory(self._spool, t, q, lamp)
            except OSError as e:
                why = f"{self._spool}: {e.strerror or e}"
                self._drop_spool()
        for base in _spool_bases():
            try:
                self._spool = _spool_dir(base)
                # removed with the arm, or at exit, even when nobody disconnects it
                self._spool_gone = weakref.finalize(self, shutil.rmtree, self._spool, True)
                return _put_trajectory(self._spool, t, q, lamp)
            except OSError as e:
                why = f"{base or tempfile.gettempdir()}: {e.strerror or e}"
                self._drop_spool()
        raise DriverError(f"the trajectory could not be written for the driver ({why})")

    def _drop_spool(self) -> None:
        if self._spool_gone is not None:
            self._spool_gone()
        self._spool = self._spool_gone = None

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def state(self, timeout_s: float = 1.0) -> ArmState:
        """The controller's state; :class:`StateTimeout` when the driver does not answer
        within ``timeout_s`` (a tick never waits longer). The answer is this request's, or a
        late answer to a state request sent within :data:`STATE_MAX_AGE_S`, whichever comes
        first; answers to older requests are dropped."""
        if self._conn is None:
            raise DriverError("not connected")
        if self._stream is not None:
            raise DriverError("state: not while a trajectory is streaming (use poll_execute)")
        rid = next(self._ids)
        now = time.monotonic()
        self._state_sent = {r: t for r, t in self._state_sent.items() if now - t <= STATE_MAX_AGE_S}
        try:
            self._conn.send((rid, "state"))
        except (OSError, BrokenPipeError):
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None
        self._state_sent[rid] = now
        status, v = self._reply(rid, timeout_s, "state", accept=self._state_sent)[:2]
        if status != "ok":
            raise DriverError(f"{self.host}: {v}")
        return ArmState(
            q=v[0],
            tcp_pose=v[1],
            robot_mode=v[2],
            safety_mode=v[3],
            protective_stop=v[4],
            emergency_stop=v[5],
            digital_in=v[6],
            digital_out=v[7],
            connected=v[8],
        )

    def lamp(self, on: bool, timeout_s: float = 1.0) -> None:
        self._call(("lamp", bool(on)), timeout_s)

    def set_output(self, n: int, on: bool, timeout_s: float = 1.0) -> None:
        """A standard digital output other than the lamp's (a warning beacon)."""
        if n == self.lamp_output:
            raise DriverError(f"output {n} is the lamp's: use lamp()")
        self._call(("output", int(n), bool(on)), timeout_s)

    def read_outputs(self, timeout_s: float = 1.0) -> int:
        """The controller's standard digital output bits, read back over RTDE."""
        return int(self.state(timeout_s).digital_out)

    def preflight(self, checks: StreamChecks, timeout_s: float = 40.0) -> Preflight:
        """The controller's readings before any motion (sets uvd's TCP and payload); the
        driver also loads the lamp gate's kernel first (seconds on a loaded machine)."""
        v = self._call(("preflight", checks), timeout_s)
        return Preflight(**v)

    def execute(
        self,
        t: NDArray[np.float64],
        q: NDArray[np.float64],
        lamp: NDArray[np.bool_],
        timeout_s: float | None = None,
        checks: StreamChecks | None = None,
    ) -> StreamResult:
        """Stream a sampled trajectory (2 ms apart) from the driver process; blocks until done."""
        self.start_execute(t, q, lamp, timeout_s, checks)
        while True:
            r = self.poll_execute(0.2)
            if isinstance(r, StreamResult):
                return r

    def start_execute(
        self,
        t: NDArray[np.float64],
        q: NDArray[np.float64],
        lamp: NDArray[np.bool_],
        timeout_s: float | None = None,
        checks: StreamChecks | None = None,
    ) -> None:
        """Start streaming; follow it with :meth:`poll_execute` (the caller never blocks).
        ``checks``: the lamp gate and tracking bounds (default: no gate, 10 mrad)."""
        if len(t) < 2 or not np.allclose(np.diff(t), 0.002, atol=1e-6):
            raise DriverError("the trajectory must be sampled every 2 ms (500 Hz)")
        if self._conn is None:
            raise DriverError("not connected")
        if self._stream is not None:
            raise DriverError("a trajectory is already streaming")
        if self._stop is not None:
            self._stop.clear()
        t, q, lamp = np.asarray(t), np.asarray(q), np.asarray(lamp, bool)
        if q.shape != (len(t), 6) or lamp.shape != (len(t),):
            raise DriverError(
                f"a trajectory of {len(t)} samples needs q of ({len(t)}, 6) and lamp of "
                f"({len(t)},), not {q.shape} and {lamp.shape}"
            )
        rid = next(self._ids)
        path = self._write_trajectory(t, q, lamp)
        try:
            self._conn.send((rid, "execute", path, checks or StreamChecks()))
        except (OSError, BrokenPipeError):
            with contextlib.suppress(OSError):
                os.unlink(path)
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None
        deadline = time.monotonic() + (
            timeout_s if timeout_s is not None else float(t[-1] - t[0]) + 30.0
        )
        self._stream = {
            "id": rid,
            "deadline": deadline,
            "t": float(t[0]),
            "q": tuple(float(v) for v in q[0]),
            "lamp": False,
            "seen": time.monotonic(),
            "started": False,
        }

    def _exit_status(self) -> str:
        """' (exit -11)' for a driver process that has ended, '' while it still runs; the
        report of a crash names the signal (ur_rtde's reconnect can crash it, docs/design.md)."""
        proc = self._proc
        if proc is None:
            return ""
        proc.join(0.05)  # a tick's poll reports it: the pipe broke, the exit is near
        return "" if proc.exitcode is None else f" (exit {proc.exitcode})"

    def poll_execute(self, wait_s: float = 0.0) -> StreamProgress | StreamResult:
        """Progress of the running stream, or its result when it ended; a fault raises
        :class:`StreamFault` (lamp off, servo stopped) with the trajectory time reached."""
        st = self._stream
        if st is None or self._conn is None:
            raise DriverError("no trajectory is streaming")
        end = time.monotonic() + wait_s
        while True:
            try:
                ready = self._conn.poll(max(0.0, end - time.monotonic()))
                msg = tuple(self._conn.recv()) if ready else None
            except (EOFError, OSError, BrokenPipeError):
                self._stream = None
                if "stopping" in st and st["stopping"][0] not in PROVISIONAL_KINDS:
                    # it named the fault, then died stopping (ur_rtde, see docs/design.md: a
                    # dropped link's reconnect can crash the process); a name it would still
                    # have refined (a stopped program may be an e-stop) is a lost link
                    kind, t_fault, detail = st["stopping"]
                    raise StreamFault(
                        kind, t_fault, f"{detail} (the driver process ended while stopping)"
                    ) from None
                if "stopping" in st:
                    kind, t_fault, detail = st["stopping"]
                    raise StreamFault(
                        "disconnect",
                        t_fault,
                        f"{self.host}: the driver process died while stopping on {kind} ({detail})",
                    ) from None
                raise StreamFault(
                    "disconnect",
                    st["t"],
                    f"{self.host}: the driver process died{self._exit_status()}",
                ) from None
            if msg is not None and msg[0] != st["id"]:
                continue  # a late reply to a request given up on
            if msg is not None:
                msg = msg[1:]
            if msg is None:
                if time.monotonic() > st["deadline"]:
                    self._stream = None
                    raise StreamFault(
                        "disconnect", st["t"], f"{self.host}: the stream ran past its deadline"
                    )
                age = time.monotonic() - st["seen"]
                if "stopping" in st:  # the driver is stopping on a fault it already named
                    if age < STOPPING_S:
                        return StreamProgress(st["t"], st["q"], st["lamp"], 0.0)
                    kind, t_fault, detail = st["stopping"]
                    self.abandon_stream()
                    raise StreamFault(
                        kind, t_fault, f"{detail} (the driver did not finish stopping)"
                    )
                if not st["started"]:  # the driver is still setting up the control script
                    age = 0.0 if age < STARTUP_S else age
                return StreamProgress(st["t"], st["q"], st["lamp"], age)
            if msg[0] == "progress":
                st.update(
                    t=float(msg[1]),
                    q=tuple(msg[2]),
                    lamp=bool(msg[3]),
                    seen=time.monotonic(),
                    started=True,
                )
                if not self._conn.poll(0):
                    return StreamProgress(st["t"], st["q"], st["lamp"], 0.0)
                continue
            if msg[0] == "stuck" and "stopping" in st:
                continue  # stopping already: STOPPING_S bounds it
            if msg[0] == "stuck":  # an RTDE call that does not return: ur_rtde reconnecting
                self.abandon_stream()  # its sockets close: the script's watchdog acts
                raise StreamFault(
                    "disconnect",
                    float(msg[1]),
                    f"{self.host}: an RTDE call did not return for {1000 * msg[2]:.0f} ms "
                    "(ur_rtde reconnects a lost link inline); the driver was stopped",
                )
            if msg[0] == "stopping":
                st.update(
                    stopping=(msg[1], float(msg[2]), msg[3]),
                    t=float(msg[2]),
                    lamp=False,
                    seen=time.monotonic(),
                    started=True,
                )
                continue
            self._stream = None
            if msg[0] == "fault":
                raise StreamFault(msg[1], msg[2], msg[3], msg[4] if len(msg) > 4 else None)
            if msg[0] == "error":
                raise StreamFault("error", st["t"], msg[1])
            return StreamResult(**msg[1])

    def request_stop(self) -> None:
        """Ask the running stream to stop at its next cycle (servoStop, lamp off); its
        :meth:`poll_execute` then raises :class:`StreamFault` of kind ``stopped``."""
        if self._stop is not None:
            self._stop.set()

    def abandon_stream(self) -> None:
        """The caller gave up on a stream (no heartbeat): kill the driver process. The
        control script's watchdog then stops the program and the controller drops the lamp."""
        self._stream = None
        if self._proc is not None and self._proc.is_alive():
            self._proc.kill()
            self._proc.join(2.0)
        self._proc = self._conn = None
        self._drop_spool()

    @property
    def streaming(self) -> bool:
        return self._stream is not None
