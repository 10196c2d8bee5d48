"""The arm over ur_rtde: state, moveJ for home moves, and 500 Hz trajectory streaming.

The same class drives a real UR10e and the controller simulator (``uvd sim-robot``): only
the address changes. Streaming runs in a dedicated process that owns its own RTDE
interfaces (``servoJ`` every 2 ms on absolute deadlines), so nothing else in uvd can delay
a cycle. The lamp is a standard digital output switched from the trajectory's lamp
schedule in the same cycle. A watchdog in that loop stops on: protective or emergency stop,
a lost connection, an opened interlock (a digital input), or a stream underrun (a cycle that
could not be served in time): servoStop, lamp off, and a :class:`StreamFault` to the caller
with the trajectory time reached, so a run can resume from there.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.rt import realtime_priority, wait_until
from uvd.errors import DriverError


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
#: Minimum command rate the control script accepts before it stops the program.
WATCHDOG_HZ = 25.0


class StreamFault(DriverError):
    """Streaming stopped on a fault; ``t_reached`` is the trajectory time last commanded."""

    def __init__(self, kind: str, t_reached: float, detail: str = ""):
        super().__init__(
            f"streaming stopped: {kind} at t = {t_reached:.3f} s{': ' + detail if detail else ''}"
        )
        self.kind, self.t_reached, self.detail = kind, t_reached, detail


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
) -> None:
    """The streaming loop, in the driver process, with its receive and IO interfaces (an
    input field belongs to one RTDE connection: a second IO interface would be refused)."""
    import rtde_control

    k_reached = 0
    lamp_on = False
    recent_gap = [-1.0]  # when controller state last came back after a stale gap
    for th in _PENDING_DISCONNECT:
        th.join(5.0)
    try:
        ctrl = rtde_control.RTDEControlInterface(
            host, -1.0, rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, 50002, RT_PRIORITY
        )
    except RuntimeError as e:
        out.send(("fault", "connect", 0.0, str(e)))
        return

    def lamp_off() -> None:
        try:
            io.setStandardDigitalOut(lamp_output, False)
        except Exception:  # noqa: BLE001 - the link may be gone: the controller's safety I/O acts
            pass

    def fault(kind: str, detail: str = "") -> None:
        # tell the caller at once: lamp off, servo stop and naming the cause can each wait on
        # a dead link, and the caller must not mistake that wait for a hung driver
        t_fault = time.monotonic()
        out.send(("stopping", kind, float(t[k_reached]), detail))
        lamp_off()
        try:
            ctrl.servoStop(10.0)
        except Exception:  # noqa: BLE001 - the link may be gone: the script's watchdog stops
            pass
        if kind == "disconnect":
            # ur_rtde reconnects within milliseconds, and a reconnected link's inputs satisfy
            # the script's watchdog: the program would run on with the output as it was.
            # Stop the script (the controller then drops its outputs) and switch the lamp off
            # again, now that the links may be back
            try:
                ctrl.stopScript()
            except Exception:  # noqa: BLE001 - still down: the watchdog stops the program
                pass
            lamp_off()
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
        out.send(("fault", kind, float(t[k_reached]), detail))

    import gc

    periods = []
    late = 0
    gc.collect()
    gc.disable()  # no collector pause inside the 2 ms loop
    try:
        lamp_off()
        # the control script stops the program (and the controller drops the lamp output) if
        # this loop stops feeding it for 1/25 s: a hung process or a lost link cannot leave
        # the lamp on
        ctrl.setWatchdog(watchdog_hz)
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
        for k in range(n_traj + int(SETTLE_S / PERIOD_S)):
            if k >= n_traj:
                # past the last sample: hold it until the arm is there (a controller that lagged
                # behind, e.g. a stalled simulator, would otherwise stop short of the end)
                if np.abs(np.asarray(recv.getActualQ()) - q[-1]).max() <= SETTLE_TOL_RAD:
                    break
            kq = min(k, n_traj - 1)
            now = time.monotonic()
            if last is None:
                cycle_end = now
            cycle_end += PERIOD_S
            if last is not None:
                periods.append(now - last)
                if now - last > 0.004:
                    late += 1
            last = now
            if not (ctrl.isConnected() and recv.isConnected()):
                return fault("disconnect", "RTDE connection lost")
            ts = recv.getTimestamp()
            if ts != stamp:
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
            if interlock_input is not None and not recv.getDigitalInState(interlock_input):
                return fault("interlock", f"interlock input {interlock_input} opened")
            if not ctrl.isProgramRunning():
                return fault("program-stopped", "the control script is not running")
            if stop is not None and stop.is_set():
                return fault("stopped", "stop requested by uvd")
            ok = ctrl.servoJ(q[kq].tolist(), 0.0, 0.0, 0.002, lookahead, gain)
            if not ok:
                return fault("servo-refused", "servoJ was refused")
            want = bool(lamp[kq]) and k < n_traj  # the lamp is off while settling
            if want != lamp_on:
                io.setStandardDigitalOut(lamp_output, want)
                lamp_on = want
            k_reached = kq
            if k % PROGRESS_EVERY == 0:
                # the caller keeps t_reached even if this process dies; q for status and resume
                out.send(("progress", float(t[kq]), tuple(recv.getActualQ()), lamp_on))
            wait_until(cycle_end)
        lamp_off()
        ctrl.servoStop(10.0)
        p = np.asarray(periods) * 1e3 if periods else np.zeros(1)
        out.send(
            (
                "done",
                float(t[k_reached]),
                len(t),
                late,
                float(np.median(p)),
                float(np.percentile(p, 99)),
                float(p.max()),
            )
        )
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
) -> None:
    """The driver process: it alone holds ur_rtde interfaces (a dropped link can abort a
    process from ur_rtde's receive thread; it must not be uvd's)."""
    import rtde_control
    import rtde_io
    import rtde_receive

    rt = realtime_priority(RT_PRIORITY)  # nothing else in uvd may delay a cycle
    try:
        recv = rtde_receive.RTDEReceiveInterface(
            host, -1.0, [], False, False, RT_PRIORITY if rt else 0
        )
        io = rtde_io.RTDEIOInterface(host)
    except RuntimeError as e:
        conn.send(("error", f"{host}: cannot connect to the controller ({e})"))
        return
    conn.send(("ok", None))
    ctrl = None
    while True:
        try:
            req = conn.recv()
        except EOFError:
            break
        op = req[0]
        try:
            if op == "state":
                conn.send(
                    (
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
                io.setStandardDigitalOut(lamp_output, bool(req[1]))
                conn.send(("ok", None))
            elif op == "move_j":
                io.setStandardDigitalOut(lamp_output, False)
                if ctrl is None or not ctrl.isConnected():
                    ctrl = rtde_control.RTDEControlInterface(host)
                ok = ctrl.moveJ([float(v) for v in req[1]], req[2], req[3])
                conn.send(
                    ("ok", None)
                    if ok
                    else (
                        "error",
                        "moveJ refused or interrupted (protective stop, program stopped?)",
                    )
                )
            elif op == "execute":
                if ctrl is not None:
                    ctrl.disconnect()
                    ctrl = None
                _stream_worker(
                    host,
                    recv,
                    io,
                    req[1],
                    req[2],
                    req[3],
                    lamp_output,
                    interlock_input,
                    lookahead,
                    gain,
                    conn,
                    stop,
                    stale_s,
                    watchdog_hz,
                )
            elif op == "quit":
                break
        except RuntimeError as e:
            conn.send(("error", str(e).splitlines()[0] if str(e) else "ur_rtde error"))
    for x in (ctrl, recv, io):
        try:
            if x is not None:
                x.disconnect()
        except Exception:  # noqa: BLE001 - a disconnect of a dead link may raise anything: done
            pass


class UrRtdeArm:
    """A UR arm (real or simulated) through ur_rtde 1.6.5, from a dedicated driver process."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        lamp_output: int = 0,
        interlock_input: int | None = None,
        lookahead_s: float = 0.1,
        gain: float = 300.0,
        stale_s: float = STALE_S,
        watchdog_hz: float = WATCHDOG_HZ,
    ):
        if not 0 <= lamp_output <= 7:
            raise DriverError(f"lamp_output {lamp_output}: a standard digital output is 0 to 7")
        if not 0.03 <= lookahead_s <= 0.2:
            raise DriverError(f"lookahead_s {lookahead_s}: servoJ allows 0.03 to 0.2 s")
        self.host, self.lamp_output, self.interlock_input = host, lamp_output, interlock_input
        self.lookahead, self.gain = lookahead_s, gain
        self.stale_s, self.watchdog_hz = stale_s, watchdog_hz
        self._proc: Any = None
        self._conn: Any = None
        self._stream: dict[str, Any] | None = None
        self._stop: Any = None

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
            ),
            daemon=True,
        )
        self._proc.start()
        self._conn = parent
        status, detail = self._reply(timeout_s, "connect")
        if status != "ok":
            self.disconnect()
            raise DriverError(detail)

    def _reply(self, timeout_s: float, what: str) -> tuple[Any, ...]:
        if self._conn is None:
            raise DriverError("not connected")
        try:
            if not self._conn.poll(timeout_s):
                raise DriverError(f"{self.host}: no answer to {what} within {timeout_s:.0f} s")
            return tuple(self._conn.recv())
        except (EOFError, OSError, BrokenPipeError):
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None

    def _call(self, req: tuple[Any, ...], timeout_s: float = 10.0) -> Any:
        if self._conn is None:
            raise DriverError("not connected")
        if self._stream is not None:
            raise DriverError(f"{req[0]}: not while a trajectory is streaming (use poll_execute)")
        try:
            self._conn.send(req)
        except (OSError, BrokenPipeError):
            raise DriverError(f"{self.host}: the driver process died (connection lost)") from None
        status, detail = self._reply(timeout_s, req[0])[:2]
        if status != "ok":
            raise DriverError(f"{self.host}: {detail}")
        return detail

    def disconnect(self) -> None:
        if self._conn is not None:
            try:
                self._conn.send(("quit",))
            except (OSError, BrokenPipeError):
                pass
        if self._proc is not None:
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.kill()
        self._proc = self._conn = None
        self._stream = None

    def state(self) -> ArmState:
        v = self._call(("state",))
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

    def lamp(self, on: bool) -> None:
        self._call(("lamp", bool(on)))

    def move_j(self, q: NDArray[np.float64], speed: float = 0.5, acceleration: float = 1.0) -> None:
        self._call(("move_j", [float(v) for v in q], speed, acceleration), timeout_s=120.0)

    def execute(
        self,
        t: NDArray[np.float64],
        q: NDArray[np.float64],
        lamp: NDArray[np.bool_],
        timeout_s: float | None = None,
    ) -> StreamResult:
        """Stream a sampled trajectory (2 ms apart) from the driver process; blocks until done."""
        self.start_execute(t, q, lamp, timeout_s)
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
    ) -> None:
        """Start streaming; follow it with :meth:`poll_execute` (the caller never blocks)."""
        if len(t) < 2 or not np.allclose(np.diff(t), 0.002, atol=1e-6):
            raise DriverError("the trajectory must be sampled every 2 ms (500 Hz)")
        if self._conn is None:
            raise DriverError("not connected")
        if self._stream is not None:
            raise DriverError("a trajectory is already streaming")
        if self._stop is not None:
            self._stop.clear()
        self._conn.send(("execute", np.asarray(t), np.asarray(q), np.asarray(lamp, bool)))
        deadline = time.monotonic() + (
            timeout_s if timeout_s is not None else float(t[-1] - t[0]) + 30.0
        )
        self._stream = {
            "deadline": deadline,
            "t": float(t[0]),
            "q": tuple(float(v) for v in q[0]),
            "lamp": False,
            "seen": time.monotonic(),
            "started": False,
        }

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
                raise StreamFault(
                    "disconnect", st["t"], f"{self.host}: the driver process died"
                ) from None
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
            if msg[0] == "stopping":
                st.update(
                    stopping=(msg[1], float(msg[2]), msg[3]),
                    t=float(msg[2]),
                    seen=time.monotonic(),
                    started=True,
                )
                continue
            self._stream = None
            if msg[0] == "fault":
                raise StreamFault(msg[1], msg[2], msg[3])
            if msg[0] == "error":
                raise StreamFault("error", st["t"], msg[1])
            _, t_reached, cycles, late, p50, p99, pmax = msg
            return StreamResult(t_reached, cycles, late, p50, p99, pmax)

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

    @property
    def streaming(self) -> bool:
        return self._stream is not None
