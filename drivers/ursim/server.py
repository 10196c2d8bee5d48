"""A UR e-series controller simulator that the real ur_rtde client drives.

It answers the dashboard (29999), RTDE (30004) and script (30003) ports at the protocol
level and emulates ur_rtde's control-script register protocol (it does not interpret
URScript): a script upload that starts with ``def rtde_control():`` starts the program; then
commands arrive in ``input_int_register_0`` with arguments in the input registers, and the
simulator answers in ``output_int_register_0`` (1 ready, 2 done) as the script does.
Motion follows the controller's own UR10e kinematics and joint limits
(``drivers/ursim/kinematics.py``: UR's published numbers, not uvd's planning model).

Run it as its own process (``uvd sim-robot``): in the same process ur_rtde's constructors,
which hold the GIL while blocking on socket reads, deadlock it. Several instances run side by
side on 127.0.0.1, 127.0.0.2, ...

Fault injection: a text port (default 30099) takes one command per line and answers ``ok``
(or one line starting ``error:`` for a command it does not take; nothing a client sends
stops the controller loop):
``protective_stop``, ``estop``, ``release`` (clears both), ``drop`` (closes every client
connection; ``drop MS``: and answers no new connection for MS milliseconds, 0 to 60000: it is
accepted, served when they are over, as a controller busy after a network fault),
``freeze MS`` (RTDE output stops for MS milliseconds, 0 to 60000), ``di N 0|1``
(a standard digital input 0-7, e.g. the door interlock), ``speed F`` (the pendant's speed
slider, 0 < F <= 1: servoJ and moves progress at F, reported in ``target_speed_fraction``),
``push J RAD`` (an external push: joint J's actual position, 0-based, offset by RAD, at most
0.5), ``stick N 0|1|off`` (standard digital output N stuck at that level whatever is
commanded, while a program runs: the controller's "low when no program runs" still acts),
``state`` (one JSON line: the controller's state,
the time on its clock of every change of the digital outputs, of every fault, of every
cycle that served a new servoJ command and of every servoJ command's arrival, the largest
servo tracking error, and RTDE output gaps over 20 ms; ``state brief`` leaves out the servoJ
times; ``state record`` is the brief state with ``output_changes``, ``[t, bits, q1..q6]`` for
every change of the digital outputs, and ``q_trace``, ``[t, q1..q6, lamp]`` every 10 ms of
every servoJ stream, lamp being output 0's level or the one ``lamp N`` names),
``reset_stats``, ``quit``.

A servoJ target more than ``SERVO_JUMP_RAD`` from the last one (or from the arm, for the
first) is a protective stop, as a real controller's. The dashboard reports the serial
number it was started with (a dry run gives each simulator a nonce and checks it) and
``is in remote control`` as started (``--no-remote-control``).

One real-time thread (SCHED_FIFO when allowed) runs the 500 Hz cycle and serves every RTDE
connection as an event loop; the dashboard, script and fault ports have threads of their own.
"""

from __future__ import annotations

import json
import logging
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.rt import realtime_priority
from drivers.ursim.rtde_types import FORMATS, input_type, output_type, unpack

log = logging.getLogger(__name__)

DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT, FAULT_PORT = 29999, 30003, 30004, 30099
CONTROLLER_VERSION = (5, 11, 0, 108249)
SERIAL = "20235500001"
PERIOD_S = 0.002
#: A servoJ target this far (rad, any joint) from the previous one is a protective stop (at
#: the fastest joint's 3.14 rad/s a 2 ms step is 6 mrad).
SERVO_JUMP_RAD = 0.05
#: The UR10e's joint speed limits (rad/s: 120, 120, 180, 180, 180, 180 deg/s). When the
#: simulator itself ran late (its process not scheduled: a loaded machine), the targets a
#: client sent meanwhile are read together and only the last one is applied: the step from
#: the last applied target then spans the stall, and may be as large as these speeds over
#: the stall's time (a real controller, which is never late, would have applied each in its
#: own cycle). Beyond that it is a jump the client made.
JOINT_SPEED_MAX = np.radians([120.0, 120.0, 180.0, 180.0, 180.0, 180.0])
#: q_trace: one row every this many cycles of a stream (10 ms: 100 Hz).
TRACE_EVERY = 5
#: The most rows of output_changes and q_trace kept (the oldest go).
RECORD_ROWS = 200_000

# robot / safety / runtime codes (UR's RTDE guide)
ROBOT_MODE_RUNNING, ROBOT_MODE_IDLE, ROBOT_MODE_POWER_OFF = 7, 5, 3
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
RUNTIME_STOPPED, RUNTIME_PLAYING = 1, 2

# control-script commands (ur_rtde 1.6) the simulator carries out
CMD_MOVEJ, CMD_MOVEL, CMD_SPEEDJ, CMD_SERVOJ, CMD_SPEED_STOP, CMD_SERVO_STOP = 1, 3, 9, 11, 15, 16
CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_STOPJ, CMD_SET_WATCHDOG, CMD_STOP_SCRIPT = 31, 33, 34, 35, 255
CMD_SET_PAYLOAD, CMD_SET_TCP, CMD_GET_TCP_OFFSET = 17, 29, 40
#: commands the script serves without a done handshake (ur_rtde 1.6's list)
REALTIME = {24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}


@dataclass
class State:
    """The controller's state; every field is guarded by ``Sim.lock``."""

    q: np.ndarray = field(
        default_factory=lambda: np.array([np.pi, -1.3, 1.6, -1.87, -np.pi / 2, 0.0])
    )
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    qdd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    target: np.ndarray = field(
        default_factory=lambda: np.array([np.pi, -1.3, 1.6, -1.87, -np.pi / 2, 0.0])
    )
    robot_mode: int = ROBOT_MODE_RUNNING
    safety_mode: int = SAFETY_NORMAL
    runtime_state: int = RUNTIME_STOPPED
    din: int = 0
    dout: int = 0
    in_int: list[int] = field(default_factory=lambda: [0] * 48)
    in_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    out_int: list[int] = field(default_factory=lambda: [0] * 48)
    out_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    mode: str = "idle"  # idle | movej | servoj | speedj | stop
    cmd_active: int = 0
    move_speed: float = 1.05
    move_acc: float = 1.4
    servo_time: float = 0.002
    servo_lookahead: float = 0.1
    servo_gain: float = 300.0
    speed_target: np.ndarray = field(default_factory=lambda: np.zeros(6))
    stop_dec: float = 2.0
    freeze_until: float = 0.0
    accept_hold_until: float = 0.0  # new connections wait unserved until then (drop MS)
    t0: float = field(default_factory=time.monotonic)
    dout_log: list[tuple[float, int]] = field(default_factory=list)
    fault_log: list[tuple[float, str]] = field(default_factory=list)
    watchdog_hz: float = 0.0
    executing: bool = False
    last_input: float = 0.0
    servo_log: list[float] = field(
        default_factory=list
    )  # sim time of every cycle that served a new servoJ command
    arrival_log: list[float] = field(
        default_factory=list
    )  # sim time each servoJ command was read off the socket
    servo_err_max: float = 0.0  # largest |target - q| while servoing, rad
    output_gaps: list[tuple[float, float]] = field(
        default_factory=list
    )  # (sim time, ms) of RTDE output gaps > 20 ms
    #: (sim time, ms) of every gap over 20 ms between a program's control inputs (what the
    #: RTDE watchdog measures), while it runs: the client's silence as this controller saw it
    input_gaps: list[tuple[float, float]] = field(default_factory=list)
    #: (sim time, ms) of every controller cycle that started over 10 ms late (this process
    #: did not run: its own stall, not the client's)
    cycle_stalls: list[tuple[float, float]] = field(default_factory=list)
    #: s this cycle started late (this process not run): the targets read in it may span
    #: that time (see JOINT_SPEED_MAX), also when the last one was applied after the stall
    #: (a stall inside the cycle before, once it had read its inputs)
    stall_s: float = 0.0
    #: (sim time, code) of every regular (handshake) command the script took
    command_log: list[tuple[float, int]] = field(default_factory=list)
    input_seen: float = 0.0  # sim time of the last control input (input_int_register_0)
    dout_cmd: int = 0  # the outputs as commanded (dout is what they are: stuck ones differ)
    stuck: dict[int, int] = field(default_factory=dict)  # output -> level it is stuck at
    slider: float = 1.0  # the pendant's speed slider (target_speed_fraction)
    tcp: list[float] = field(default_factory=lambda: [0.0] * 6)  # TCP offset, flange frame
    payload: float = 0.0
    payload_cog: list[float] = field(default_factory=lambda: [0.0] * 3)
    output_changes: list[list[float]] = field(default_factory=list)
    q_trace: list[list[float]] = field(default_factory=list)
    cycles: int = 0
    diverged: bool = False  # a stuck output differs from the command now


class _BadCommand(ValueError):
    """A fault-channel command with bad arguments: answered ``error: ...``, nothing changed."""


#: one output field's value: (is a vector, its getter), see ``_output_getter``
_Getter = tuple[bool, Callable[[], Any]]


class _RtdeClient:
    """One RTDE connection of the real-time loop: buffers, recipes, output schedule.
    Writes never block the loop: what the socket does not take waits in ``wbuf``; a client
    that stops reading for longer than its buffers hold is dropped, as a controller would."""

    MAX_PENDING = 4 << 20

    def __init__(self, sock: socket.socket):
        sock.setblocking(False)
        self.sock = sock
        self.rbuf, self.wbuf = bytearray(), bytearray()
        self.outputs: dict[int, tuple[list[_Getter], struct.Struct, float]] = {}
        self.inputs: dict[int, tuple[list[str], list[str]]] = {}
        self.started, self.closed = False, False
        self.next_send = 0.0
        self.last_sent: float | None = None

    def reply(self, kind: bytes, payload: bytes) -> None:
        self.write(struct.pack(">HB", 3 + len(payload), kind[0]) + payload)

    def write(self, data: bytes) -> None:
        if self.closed:
            return
        if self.wbuf:
            self.wbuf += data
        else:
            try:
                n = self.sock.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self.close()
                return
            if n < len(data):
                self.wbuf += data[n:]
        if len(self.wbuf) > self.MAX_PENDING:
            self.close()

    def flush(self) -> None:
        try:
            n = self.sock.send(self.wbuf)
        except BlockingIOError:
            return
        except OSError:
            self.close()
            return
        del self.wbuf[:n]

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.sock.close()
            except OSError:
                pass


class Sim:
    """The simulated controller: state, 500 Hz motion loop and the four servers."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        fault_port: int = FAULT_PORT,
        initial_q: list[float] | None = None,
        din: int = 0,
        serial: str = SERIAL,
        remote_control: bool = True,
        speed_slider: float = 1.0,
        kinematics: dict[str, list[float]] | None = None,
        lamp_output: int = 0,
    ):
        from drivers.ursim.kinematics import MAX_ACC, MAX_VEL, Dh, flange_in_dh_base

        self.host, self.fault_port = host, fault_port
        self.serial, self.remote_control = serial, remote_control
        self.lamp_output = lamp_output
        self.dh = Dh.with_deltas(kinematics)
        self.lock = threading.RLock()
        self.s = State()
        if initial_q is not None:  # a controller keeps its pose across restarts of uvd
            self.s.q = np.asarray(initial_q, np.float64).copy()
            self.s.target = self.s.q.copy()
        self.s.din = din
        self.s.slider = speed_slider
        self.vmax = np.asarray(MAX_VEL)
        self.amax = np.asarray(MAX_ACC)
        dh = self.dh

        def fk(q: np.ndarray) -> np.ndarray:
            return flange_in_dh_base(q, dh)

        self._fk = fk
        self.stopping = threading.Event()
        self.clients: list[socket.socket] = []
        self.input_owner: dict[str, int] = {}
        self._tcp_cache: tuple[object, list[float]] = (
            None,
            [],
        )  # input field -> id of the connection that set it up
        self.threads: list[threading.Thread] = []
        self._new_rtde: list[
            socket.socket
        ] = []  # accepted RTDE connections, for the real-time loop

    # ------------------------------------------------------------------ clock and state
    def now(self) -> float:
        return time.monotonic() - self.s.t0

    def _set_dout(self, bits: int) -> None:
        """The outputs as commanded; stuck outputs keep their level while a program runs."""
        s = self.s
        s.dout_cmd = bits
        eff = bits
        if s.runtime_state == RUNTIME_PLAYING:
            for n, level in s.stuck.items():
                eff = (eff | (1 << n)) if level else (eff & ~(1 << n))
        if eff != bits and not s.diverged:  # the moment a stuck output differs from the command
            s.fault_log.append((self.now(), f"outputs {eff} differ from the command {bits}"))
        s.diverged = eff != bits
        if eff != s.dout:
            s.dout = eff
            t = self.now()
            s.dout_log.append((t, eff))
            s.output_changes.append([t, float(eff), *s.q.tolist()])
            if len(s.output_changes) > RECORD_ROWS:
                del s.output_changes[: RECORD_ROWS // 10]

    def _program_stop(self, why: str) -> None:
        """The program stops. The controller's I/O setup uvd requires (and the simulator
        models): the standard digital outputs go low when the program is not running, so the
        lamp is off whatever the client does."""
        s = self.s
        if s.runtime_state == RUNTIME_PLAYING:
            s.fault_log.append((self.now(), why))
        s.mode = "stop"
        s.runtime_state = RUNTIME_STOPPED
        s.out_int[0] = 0
        s.watchdog_hz = 0.0
        self._set_dout(0)

    def _safety_stop(self, mode: int) -> None:
        self.s.safety_mode = mode
        self.s.fault_log.append(
            (self.now(), "protective stop" if mode == SAFETY_PROTECTIVE_STOP else "emergency stop")
        )
        self._program_stop("safety stop")

    def tcp_pose(self, q: np.ndarray, tcp: list[float] | None = None) -> list[float]:
        """UR's base frame is the DH base turned by pi about z; pose as [x, y, z, rx, ry, rz]
        of the flange, or of the TCP offset ``tcp`` (flange frame) when given."""
        t = np.diag([-1.0, -1.0, 1.0, 1.0]) @ self._fk(q)
        if tcp is not None and any(tcp):
            t = t @ self._pose_matrix(list(tcp))
        r = t[:3, :3]
        ang = float(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        if ang < 1e-9:
            rv = np.zeros(3)
        elif np.pi - ang < 1e-6:
            k = int(np.argmax(np.diag(r)))
            axis = r[:, k] + np.eye(3)[k]
            rv = axis / np.linalg.norm(axis) * ang
        else:
            rv = (
                np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
                * ang
                / (2 * np.sin(ang))
            )
        return [*t[:3, 3].tolist(), *rv.tolist()]

    # ------------------------------------------------------------------ motion
    def _step(self, dt: float) -> None:
        s = self.s
        q_prev, qd_prev = s.q.copy(), s.qd.copy()
        if s.mode == "movej":
            err = s.target - s.q
            # trapezoidal joint move, all joints synchronised to the slowest
            dist = np.abs(err)
            if dist.max() < 1e-6 and np.abs(s.qd).max() < 1e-4:
                s.q, s.qd = s.target.copy(), np.zeros(6)
                s.mode = "idle"
                self._command_done()
            else:
                v = min(s.move_speed, float(np.min(self.vmax))) * s.slider
                a = s.move_acc
                # speed allowed by the remaining distance (brake in time)
                vnorm = float(np.linalg.norm(err))
                direction = err / max(vnorm, 1e-12)
                speed = float(np.linalg.norm(s.qd))
                allowed = min(v, np.sqrt(2 * a * vnorm))
                speed = (
                    min(allowed, speed + a * dt)
                    if speed < allowed
                    else max(allowed, speed - a * dt)
                )
                step = min(speed * dt, vnorm)
                s.q = s.q + direction * step
                s.qd = direction * (step / dt)
        elif s.mode == "movel":
            self._step_movel(dt)
        elif s.mode == "servoj":
            # servoJ tracks its target through a first-order lag set by lookahead and gain:
            # tau = lookahead / 3 * 300 / gain, about the 34 ms reported for 0.1 s and 300
            # the pendant's slider scales the servo's progress (a real controller's
            # trajectory time runs at the slider's fraction)
            tau = max(s.servo_lookahead, 0.03) / 3.0 * 300.0 / max(s.servo_gain, 100.0)
            lam = min(1.0, dt * s.slider / tau)
            want = s.q + lam * (s.target - s.q)
            vmax = self.vmax * s.slider
            qd = np.clip((want - s.q) / dt, -vmax, vmax)
            qd = np.clip(qd, s.qd - self.amax * dt, s.qd + self.amax * dt)
            s.q = s.q + qd * dt
            s.qd = qd
            s.servo_err_max = max(s.servo_err_max, float(np.abs(s.target - s.q).max()))
        elif s.mode == "speedj":
            qd = np.clip(s.speed_target, -self.vmax, self.vmax)
            qd = np.clip(qd, s.qd - s.move_acc * dt, s.qd + s.move_acc * dt)
            s.qd = qd
            s.q = s.q + qd * dt
        elif s.mode == "stop":
            dec = s.stop_dec * dt
            mag = np.abs(s.qd)
            s.qd = np.sign(s.qd) * np.maximum(mag - dec, 0.0)
            s.q = s.q + s.qd * dt
            if np.abs(s.qd).max() < 1e-9:
                s.mode = "idle"
                self._command_done()
        else:
            s.qd = np.zeros(6)
        s.q = np.clip(s.q, -2 * np.pi, 2 * np.pi)
        s.qdd = (s.qd - qd_prev) / dt
        del q_prev

    def _start_movel(self, pose: np.ndarray, speed: float, acc: float) -> None:
        """moveL: the TCP (the flange; ur_rtde sets no TCP offset) on a straight line, its
        orientation slerped, at a trapezoidal speed along the path; IK every cycle."""
        from drivers.ursim.kinematics import T_BASE_DH, rotation_exp, rotation_log, solve_flange

        b = T_BASE_DH
        start = np.linalg.inv(b) @ self._pose_matrix(self.tcp_pose(self.s.q))
        goal = np.linalg.inv(b) @ self._pose_matrix(list(pose))
        rel = rotation_log(start[:3, :3].T @ goal[:3, :3])  # one axis-angle, slerped
        self._lin = {
            "start": start,
            "goal": goal,
            "len": float(np.linalg.norm(goal[:3, 3] - start[:3, 3])),
            "s": 0.0,
            "v": 0.0,
            "speed": speed,
            "acc": acc,
            "ik": solve_flange,
            "rel": rel,
            "exp": rotation_exp,
        }
        self.s.mode = "movel"

    @staticmethod
    def _pose_matrix(p: list[float]) -> np.ndarray:
        rv = np.asarray(p[3:6], np.float64)
        ang = float(np.linalg.norm(rv))
        k = rv / ang if ang > 1e-12 else np.zeros(3)
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        t = np.eye(4)
        t[:3, :3] = np.eye(3) + np.sin(ang) * kx + (1 - np.cos(ang)) * kx @ kx
        t[:3, 3] = p[:3]
        return t

    def _step_movel(self, dt: float) -> None:
        lin, s = self._lin, self.s
        length = max(lin["len"], 1e-9)
        remaining = length * (1.0 - lin["s"])
        v = lin["v"]
        allowed = min(lin["speed"], float(np.sqrt(2 * lin["acc"] * remaining)))
        v = min(allowed, v + lin["acc"] * dt) if v < allowed else max(allowed, v - lin["acc"] * dt)
        lin["v"] = v
        lin["s"] = min(1.0, lin["s"] + max(v, 1e-4) * dt / length) if lin["len"] > 1e-9 else 1.0
        a, g = lin["start"], lin["goal"]
        rot = a[:3, :3] @ lin["exp"](lin["s"] * lin["rel"])
        t = np.eye(4)
        t[:3, :3] = rot
        t[:3, 3] = a[:3, 3] + lin["s"] * (g[:3, 3] - a[:3, 3])
        res = lin["ik"](t, s.q)
        if not res.ok:
            s.fault_log.append((self.now(), "moveL: no IK solution on the path"))
            s.mode = "stop"
            return
        s.qd = (res.q - s.q) / dt
        s.q = res.q
        if lin["s"] >= 1.0:
            s.mode = "idle"
            s.qd = np.zeros(6)
            self._command_done()

    def _command_done(self) -> None:
        s = self.s
        if s.cmd_active and s.cmd_active not in REALTIME and s.runtime_state == RUNTIME_PLAYING:
            s.out_int[0] = 2

    def _script(self) -> None:
        """The emulated control script: the register handshake of ur_rtde's rtde_control."""
        s = self.s
        if s.runtime_state != RUNTIME_PLAYING:
            return
        cmd = s.in_int[0]
        if cmd not in REALTIME:
            # regular commands, as the script's loop: each is processed once, until the
            # client writes 0 again; then the script signals ready
            if cmd == 0:
                s.executing = False
                if s.out_int[0] in (0, 2):
                    s.out_int[0] = 1
                if s.cmd_active not in REALTIME:
                    s.cmd_active = 0
                return
            if s.executing:
                return
            s.executing = True
            s.out_int[0] = 0  # busy until done
            s.command_log.append((round(self.now(), 4), cmd))
            del s.command_log[:-50]
        d = s.in_double
        if cmd == CMD_SERVOJ:
            new = np.array(d[0:6])
            ref = s.target if s.mode == "servoj" else s.q
            # the simulator's own lateness since the last applied target (see JOINT_SPEED_MAX)
            late = max(0.0, self.now() - s.servo_log[-1] - PERIOD_S) if s.servo_log else 0.0
            late = max(late, s.stall_s)
            allowed = SERVO_JUMP_RAD + JOINT_SPEED_MAX * (late if s.mode == "servoj" else 0.0)
            if not np.isfinite(new).all() or bool((np.abs(new - ref) > allowed).any()):
                # a real controller refuses a target it cannot reach in one cycle; the record
                # says by how much, and from what (the last target, or the arm when idle)
                j = int(np.argmax(np.abs(new - ref))) if np.isfinite(new).all() else -1
                s.fault_log.append(
                    (
                        self.now(),
                        f"servoJ target jump: joint {j + 1} by {float(new[j] - ref[j]):.4f} rad "
                        f"from the {'last target' if s.mode == 'servoj' else 'arm'}",
                    )
                )
                self._safety_stop(SAFETY_PROTECTIVE_STOP)
                return
            s.target = new
            s.servo_time, s.servo_lookahead, s.servo_gain = d[8], d[9], d[10]
            if s.mode != "servoj":
                s.mode = "servoj"
            s.cmd_active = cmd
            s.out_int[0] = 1  # real-time commands: processed, ready again
            s.servo_log.append(self.now())
            if len(s.servo_log) > 300_000:
                del s.servo_log[:100_000]
            return
        if cmd == CMD_SPEEDJ:
            s.speed_target = np.array(d[0:6])
            s.move_acc = max(d[6], 1e-3)
            s.mode = "speedj"
            s.cmd_active = cmd
            s.out_int[0] = 1
            return
        s.cmd_active = cmd
        if cmd == CMD_MOVEJ:
            s.target = np.array(d[0:6])
            s.move_speed, s.move_acc = max(d[6], 1e-3), max(d[7], 1e-3)
            s.mode = "movej"
            if s.in_int[1] == 1:  # asynchronous: done at once, progress in register 2
                s.out_int[0] = 2
        elif cmd == CMD_MOVEL:
            self._start_movel(np.array(d[0:6]), max(d[6], 1e-3), max(d[7], 1e-3))
            if s.in_int[1] == 1:
                s.out_int[0] = 2
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOPJ, CMD_STOPL):
            s.stop_dec = max(d[0], 1e-3)
            s.mode = "stop"
            if np.abs(s.qd).max() < 1e-9:
                s.mode = "idle"
                s.out_int[0] = 2
        elif cmd == CMD_SET_WATCHDOG:
            s.watchdog_hz = max(d[0], 0.0)
            s.last_input = self.now()
            s.out_int[0] = 2
        elif cmd == CMD_SET_PAYLOAD:
            s.payload = float(d[0])
            if any(d[1:4]):  # all zero: the script keeps the current centre of gravity
                s.payload_cog = [float(v) for v in d[1:4]]
            s.out_int[0] = 2
        elif cmd == CMD_SET_TCP:
            s.tcp = [float(v) for v in d[0:6]]
            self._tcp_cache = (None, [])
            s.out_int[0] = 2
        elif cmd == CMD_GET_TCP_OFFSET:
            s.out_double[0:6] = list(s.tcp)
            s.out_int[0] = 2
        elif cmd == CMD_PROTECTIVE_STOP:
            self._safety_stop(SAFETY_PROTECTIVE_STOP)
        elif cmd == CMD_STOP_SCRIPT:
            self._program_stop("stopScript")
        else:
            s.out_int[0] = 2  # commands uvd does not use: acknowledged, no motion

    def _tick(self, dt: float, stalled: float) -> None:
        """One controller cycle: the RTDE watchdog, the control script, the motion."""
        with self.lock:
            s = self.s
            s.stall_s = max(0.0, stalled)
            if stalled > 0.01:
                s.cycle_stalls.append((self.now(), round(stalled * 1e3, 1)))
                del s.cycle_stalls[:-50]
                # this process did not run (a Python simulator under load; a controller does
                # not stall): the client's commands may be waiting in the socket, so that time
                # is not the client's silence and does not count toward the RTDE watchdog
                s.last_input = min(s.last_input + stalled, self.now())
            if (
                s.watchdog_hz > 0
                and s.runtime_state == RUNTIME_PLAYING
                and self.now() - s.last_input > 1.0 / s.watchdog_hz
            ):
                # rtde_set_watchdog(..., "stop"); how long the client was silent, as read
                silent = 1e3 * (self.now() - s.input_seen)
                self._program_stop(f"RTDE watchdog (no control input for {silent:.0f} ms)")
            before = s.target.copy() if s.mode == "servoj" else None
            self._script()
            # a late cycle (this process not scheduled) covers the cycles it missed in 2 ms
            # steps; a servo target applied in it moves there along the straight line from
            # the last one, as the targets that queued meanwhile would have had it move (a
            # controller, never late, would have applied each in its own cycle). One long
            # step would cut the path's corner, or lose the time, and read as a tracking error
            n = max(1, int(round(dt / PERIOD_S)))
            if n > 1 and before is not None and s.mode == "servoj":
                after = s.target.copy()
                for i in range(1, n + 1):
                    s.target = before + (after - before) * (i / n)
                    self._step(dt / n)
                s.target = after
            else:
                for _ in range(n):
                    self._step(dt / n)
            s.out_int[2] = 1 if s.mode in ("movej", "movel") else 0
            s.cycles += 1
            if s.mode == "servoj" and s.cycles % TRACE_EVERY == 0:
                s.q_trace.append([self.now(), *s.q.tolist(), float(s.dout >> self.lamp_output & 1)])
                if len(s.q_trace) > RECORD_ROWS:
                    del s.q_trace[: RECORD_ROWS // 10]

    def _rt_loop(self) -> None:
        """The controller's real-time thread: the 500 Hz cycle and every RTDE connection.

        One thread does it all, as one event loop: it waits in ``select`` for the next cycle
        or for RTDE input, so a command is read the moment it arrives and each cycle runs on
        its deadline. (With a thread per connection and one per output stream, the threads
        queued for Python's interpreter lock and commands were read up to 5 ms late.) Inputs
        read before a cycle are applied in it; outputs are sent right after it."""
        nxt = time.monotonic()
        last = nxt
        clients: list[_RtdeClient] = []
        while not self.stopping.is_set():
            with self.lock:
                while self._new_rtde:
                    clients.append(_RtdeClient(self._new_rtde.pop()))
            delay = nxt - time.monotonic()
            if delay > 0:
                self._rtde_poll(clients, delay)
            else:
                # what arrived meanwhile is read before the cycle, also when the loop runs
                # late and cycles follow each other (a real controller reads its inputs every
                # cycle: a lamp write must not wait for the loop to catch up). The cycle's
                # time is read after its inputs, and the read is repeated when this process
                # stalled in it (a stopped process is mostly stopped on a system call's
                # return: after recv, the targets sent in the stall would wait for the next
                # cycle while this one's time had covered the stall, and the next would apply
                # them in one step): what a cycle applies arrived before its time, within 5 ms
                for _ in range(3):  # bounded: a machine that stalls every read still ticks
                    before = time.monotonic()
                    self._rtde_poll(clients, 0.0)
                    now = time.monotonic()
                    if now - before < 0.005:
                        break
                # motion follows the wall clock, even when late (a stall longer than 0.2 s
                # is lost time: the client's stale-state check has stopped the stream by then)
                dt = min(max(now - last, 1e-4), 0.2)
                stalled = now - last - PERIOD_S
                last = now
                try:
                    self._tick(dt, stalled)
                except Exception:  # noqa: BLE001 - nothing may stop the controller's cycle
                    log.exception("controller cycle")
                for c in clients:
                    if not c.closed:
                        try:
                            self._rtde_send_outputs(c, now)
                        except Exception:  # noqa: BLE001 - that client's recipe failed: drop it
                            log.exception("RTDE output")
                            c.close()
                nxt += PERIOD_S
                if nxt < time.monotonic() - PERIOD_S:
                    nxt = time.monotonic()  # far behind (a stall): resume the cycle from now
            for c in [c for c in clients if c.closed]:
                clients.remove(c)
                self._rtde_closed(c)
        for c in clients:
            self._rtde_closed(c)

    def _rtde_poll(self, clients: list[_RtdeClient], timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for RTDE input; read what came, flush what waits."""
        try:
            rd, wr, _ = select.select(
                [c.sock for c in clients], [c.sock for c in clients if c.wbuf], [], timeout_s
            )
        except (OSError, ValueError):  # a socket closed meanwhile: find it below
            rd, wr = [c.sock for c in clients], []
        for c in [c for c in clients if c.sock in rd and not c.closed]:
            self._rtde_read(c)
        for c in [c for c in clients if c.sock in wr and not c.closed]:
            c.flush()

    # ------------------------------------------------------------------ servers
    def _listen(self, port: int, handler: Callable[[socket.socket], None] | None) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, port))
        srv.listen(8)
        srv.settimeout(0.2)

        def accept() -> None:
            while not self.stopping.is_set():
                try:
                    conn, _ = srv.accept()
                except TimeoutError:
                    continue
                except OSError:
                    break
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                # drop MS: not served yet (a later drop may lengthen the hold; stopping ends it)
                while port != self.fault_port and not self.stopping.is_set():
                    hold = self.s.accept_hold_until - time.monotonic()
                    if hold <= 0 or self.stopping.wait(min(hold, 0.2)):
                        break
                with self.lock:
                    self.clients.append(conn)
                    if handler is None:  # RTDE: served by the real-time loop
                        self._new_rtde.append(conn)
                        continue
                threading.Thread(target=self._guard, args=(handler, conn), daemon=True).start()
            srv.close()

        t = threading.Thread(target=accept, daemon=True)
        t.start()
        self.threads.append(t)

    def _guard(self, handler: Callable[[socket.socket], None], conn: socket.socket) -> None:
        try:
            handler(conn)
        except (OSError, ConnectionError, struct.error):
            pass
        finally:
            with self.lock:
                if conn in self.clients:
                    self.clients.remove(conn)
            try:
                conn.close()
            except OSError:
                pass

    def _dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        f = conn.makefile("rb")
        for raw in f:
            cmd = raw.decode(errors="replace").strip()
            reply = self._dashboard_reply(cmd)
            conn.sendall((reply + "\n").encode())
            if cmd == "quit":
                return

    def _dashboard_reply(self, cmd: str) -> str:
        s = self.s
        with self.lock:
            low = cmd.lower()
            if low == "polyscopeversion":
                return "URSoftware 5.11.0.108249 (Nov 21 2021)"
            if low == "get serial number":
                return self.serial
            if low == "is in remote control":
                return "true" if self.remote_control else "false"
            if low == "robotmode":
                names = {7: "RUNNING", 5: "IDLE", 3: "POWER_OFF"}
                return f"Robotmode: {names.get(s.robot_mode, 'RUNNING')}"
            if low in ("safetymode", "safetystatus"):
                names = {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "ROBOT_EMERGENCY_STOP"}
                head = "Safetymode" if low == "safetymode" else "Safetystatus"
                return f"{head}: {names.get(s.safety_mode, 'NORMAL')}"
            if low == "power on":
                s.robot_mode = ROBOT_MODE_IDLE
                return "Powering on"
            if low == "power off":
                s.robot_mode = ROBOT_MODE_POWER_OFF
                return "Powering off"
            if low == "brake release":
                s.robot_mode = ROBOT_MODE_RUNNING
                return "Brake releasing"
            if low == "unlock protective stop":
                if s.safety_mode == SAFETY_PROTECTIVE_STOP:
                    s.safety_mode = SAFETY_NORMAL
                    return "Protective stop releasing"
                return (
                    "Cannot unlock protective stop until 5s after occurrence. "
                    "Always inspect cause of protective stop before unlocking"
                )
            if low == "close safety popup":
                return "closing safety popup"
            if low == "stop":
                s.runtime_state = RUNTIME_STOPPED
                return "Stopped"
            if low == "play":
                s.runtime_state = RUNTIME_PLAYING
                return "Starting program"
            if low == "pause":
                return "Pausing program"
            if low.startswith("load "):
                return f"Loading program: {cmd[5:]}"
            if low == "programstate":
                return (
                    "PLAYING rtde_control"
                    if s.runtime_state == RUNTIME_PLAYING
                    else "STOPPED <unnamed>"
                )
            if low == "running":
                return (
                    f"Program running: {'true' if s.runtime_state == RUNTIME_PLAYING else 'false'}"
                )
            if low == "restart safety":
                s.safety_mode = SAFETY_NORMAL
                return "Restarting safety"
            if low == "quit":
                return "Disconnected"
            return f"could not understand: '{cmd}'"

    def _script_port(self, conn: socket.socket) -> None:
        buf = b""
        while True:
            chunk = conn.recv(65536)
            if not chunk:
                return
            buf += chunk
            self.last_script = buf
            if (
                b"def rtde_control():" in buf
                and b"\nend" in buf[buf.index(b"def rtde_control():") :]
            ):
                with self.lock:
                    if self.s.safety_mode == SAFETY_NORMAL:
                        self.s.runtime_state = RUNTIME_PLAYING
                        self.s.out_int[0] = 1
                        self.s.cmd_active = 0
                        self._set_dout(self.s.dout_cmd)  # stuck outputs take their level
                        self.s.mode = "idle"
                buf = b""

    def _rtde_read(self, c: _RtdeClient) -> None:
        """Read what the connection has and handle every complete package."""
        try:
            chunk = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            c.close()
            return
        if not chunk:
            c.close()
            return
        try:
            # acknowledge at once: a client's next small write (ur_rtde sets no TCP_NODELAY
            # on its IO link) would otherwise wait for the delayed ACK, up to 40 ms
            c.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        except OSError:
            pass
        arrived = self.now()
        c.rbuf += chunk
        while len(c.rbuf) >= 3:
            size, kind = struct.unpack_from(">HB", c.rbuf)
            if size < 3:
                c.close()
                return
            if len(c.rbuf) < size:
                break
            body = bytes(c.rbuf[3:size])
            del c.rbuf[:size]
            try:
                self._rtde_package(c, chr(kind), body, arrived)
            except Exception:  # noqa: BLE001 - a malformed package: drop that client, not the loop
                log.warning("malformed RTDE package %r: connection closed", chr(kind))
                c.close()
                return

    def _rtde_package(self, c: _RtdeClient, k: str, body: bytes, arrived: float) -> None:
        if k == "V":
            c.reply(b"V", b"\x01")
        elif k == "v":
            c.reply(b"v", struct.pack(">IIII", *CONTROLLER_VERSION))
        elif k == "O":
            freq = struct.unpack(">d", body[:8])[0]
            names = [n for n in body[8:].decode().split(",") if n]
            types = [output_type(n) or "NOT_FOUND" for n in names]
            rid = 1 + len(c.outputs)
            if "NOT_FOUND" in types:
                log.warning(
                    "unknown RTDE outputs: %s",
                    [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"],
                )
                c.reply(b"O", b"\x00" + ",".join(types).encode())
            else:
                getters = [self._output_getter(n) for n in names]
                c.outputs[rid] = (
                    getters,
                    struct.Struct(">HBB" + "".join(FORMATS[t] for t in types)),
                    freq,
                )
                c.reply(b"O", bytes([rid]) + ",".join(types).encode())
        elif k == "I":
            names = [n for n in body.decode().split(",") if n]
            types = [input_type(n) or "NOT_FOUND" for n in names]
            with self.lock:
                busy = [n for n in names if self.input_owner.get(n, id(c)) != id(c)]
                if busy and "NOT_FOUND" not in types:
                    types = [
                        "IN_USE" if n in busy else tp for n, tp in zip(names, types, strict=True)
                    ]
                    c.reply(b"I", b"\x00" + ",".join(types).encode())
                    return
                for n in names:
                    self.input_owner[n] = id(c)
            rid = 1 + len(c.inputs)
            if "NOT_FOUND" in types:
                log.warning("unknown RTDE inputs: %s", names)
                c.reply(b"I", b"\x00" + ",".join(types).encode())
            else:
                c.inputs[rid] = (names, types)
                c.reply(b"I", bytes([rid]) + ",".join(types).encode())
        elif k == "S":
            c.started = True
            c.next_send = time.monotonic()
            c.reply(b"S", b"\x01")
        elif k == "P":
            c.started = False
            c.reply(b"P", b"\x01")
        elif k == "U":
            rid = body[0]
            if rid in c.inputs:
                names, types = c.inputs[rid]
                vals = unpack(types, body[1:])
                with self.lock:
                    for n, v in zip(names, vals, strict=True):
                        self._write_input(n, v)
                    if "input_int_register_0" in names:
                        self.s.last_input = arrived
                        armed = self.s.watchdog_hz > 0 and self.s.runtime_state == RUNTIME_PLAYING
                        if armed and arrived - self.s.input_seen > 0.02:
                            self.s.input_gaps.append(
                                (arrived, round((arrived - self.s.input_seen) * 1e3, 1))
                            )
                            del self.s.input_gaps[:-50]
                        self.s.input_seen = arrived
                        if self.s.in_int[0] == CMD_SERVOJ:
                            self.s.arrival_log.append(arrived)
                            if len(self.s.arrival_log) > 300_000:
                                del self.s.arrival_log[:100_000]
        # "M" (text messages) and anything else: nothing to do

    def _rtde_send_outputs(self, c: _RtdeClient, now: float) -> None:
        """Send the connection's output recipes when their period is due (after a cycle)."""
        if not c.started or not c.outputs or now < c.next_send or now < self.s.freeze_until:
            return
        freq = min(max(max(r[2] for r in c.outputs.values()), 1.0), 500.0)
        c.next_send += 1.0 / freq - 1e-4  # due on the cycle that reaches it (cycles jitter)
        if c.next_send < now:
            c.next_send = now + 1.0 / freq - 1e-4
        with self.lock:
            for rid, (getters, fmt, _) in c.outputs.items():
                flat: list[object] = []
                for is_list, get in getters:
                    if is_list:
                        flat.extend(get())
                    else:
                        flat.append(get())
                c.write(fmt.pack(fmt.size, ord("U"), rid, *flat))
        if (
            c.last_sent is not None
            and 0.02 < now - c.last_sent < 1.0
            and now > self.s.freeze_until + 0.01
        ):
            with self.lock:
                self.s.output_gaps.append((self.now(), round((now - c.last_sent) * 1e3, 1)))
                del self.s.output_gaps[:-50]
        c.last_sent = now

    def _rtde_closed(self, c: _RtdeClient) -> None:
        c.close()
        with self.lock:
            for n in [n for n, o in self.input_owner.items() if o == id(c)]:
                del self.input_owner[n]
            if c.sock in self.clients:
                self.clients.remove(c.sock)

    def _write_input(self, name: str, v: object) -> None:
        if not isinstance(v, (int, float)):
            return  # a vector field: every input this simulator acts on is a scalar
        s = self.s
        if name.startswith("input_int_register_"):
            s.in_int[int(name.rsplit("_", 1)[1]) % 48] = int(v)
        elif name.startswith("input_double_register_"):
            s.in_double[int(name.rsplit("_", 1)[1]) % 48] = float(v)
        elif name == "standard_digital_output":
            self._pending_dout = int(v)
            mask = getattr(self, "_pending_mask", 0)
            self._apply_dout(mask, int(v))
        elif name == "standard_digital_output_mask":
            self._pending_mask = int(v)

    def _apply_dout(self, mask: int, value: int) -> None:
        s = self.s
        if s.safety_mode != SAFETY_NORMAL and value & mask:
            return  # outputs stay low while stopped
        self._set_dout((s.dout_cmd & ~mask) | (value & mask))

    def _output_getter(self, name: str) -> tuple[bool, Callable[[], Any]]:
        """A recipe field's value as a function, looked up once when the recipe is set up
        (output packages are built at 500 Hz per connection: no name dispatch per cycle)."""
        s = self.s
        if name in ("actual_q", "target_q"):
            return True, lambda: s.q.tolist()
        if name in ("actual_qd", "target_qd"):
            return True, lambda: s.qd.tolist()
        if name == "target_qdd":
            return True, lambda: s.qdd.tolist()
        if name in ("actual_TCP_pose", "target_TCP_pose", "payload_cog", "tcp_offset"):
            return True, lambda: self._output_value(name)
        if name.startswith("output_int_register_"):
            i = int(name.rsplit("_", 1)[1]) % 48
            return False, lambda: s.out_int[i]
        if name.startswith("output_double_register_"):
            i = int(name.rsplit("_", 1)[1]) % 48
            return False, lambda: s.out_double[i]
        if name in (
            "timestamp",
            "robot_mode",
            "safety_mode",
            "safety_status",
            "runtime_state",
            "robot_status_bits",
            "safety_status_bits",
            "actual_digital_input_bits",
            "actual_digital_output_bits",
            "speed_scaling",
            "target_speed_fraction",
            "payload",
        ) or name.startswith(("input_int_register_", "input_double_register_")):
            return False, lambda: self._output_value(name)
        const = self._output_value(name)  # the fields the simulator holds constant
        if isinstance(const, list):
            return True, lambda: const
        return False, lambda: const

    def _output_value(self, name: str) -> object:
        s = self.s
        if name == "timestamp":
            return self.now()
        if name in ("actual_q", "target_q"):
            return s.q.tolist()
        if name in ("actual_qd", "target_qd"):
            return s.qd.tolist()
        if name == "target_qdd":
            return s.qdd.tolist()
        if name in ("actual_TCP_pose", "target_TCP_pose"):
            if self._tcp_cache[0] is not s.q:
                self._tcp_cache = (s.q, self.tcp_pose(s.q, s.tcp))
            return self._tcp_cache[1]
        if name == "robot_mode":
            return s.robot_mode
        if name == "safety_mode":
            return s.safety_mode
        if name == "safety_status":
            return s.safety_mode
        if name == "runtime_state":
            return s.runtime_state
        if name == "robot_status_bits":
            running = s.runtime_state == RUNTIME_PLAYING
            return (1 if s.robot_mode != ROBOT_MODE_POWER_OFF else 0) | (2 if running else 0)
        if name == "safety_status_bits":
            # bit 0 normal, 2 protective stopped, 6 robot emergency stopped, 7 emergency
            # stopped, 10 stopped due to safety (UR's RTDE guide)
            if s.safety_mode == SAFETY_PROTECTIVE_STOP:
                return (1 << 2) | (1 << 10)
            if s.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                return (1 << 6) | (1 << 7) | (1 << 10)
            return 1
        if name == "actual_digital_input_bits":
            return s.din
        if name == "actual_digital_output_bits":
            return s.dout
        if name.startswith("output_int_register_"):
            return s.out_int[int(name.rsplit("_", 1)[1]) % 48]
        if name.startswith("output_double_register_"):
            return s.out_double[int(name.rsplit("_", 1)[1]) % 48]
        if name.startswith("input_int_register_"):
            return s.in_int[int(name.rsplit("_", 1)[1]) % 48]
        if name.startswith("input_double_register_"):
            return s.in_double[int(name.rsplit("_", 1)[1]) % 48]
        if name == "speed_scaling":
            return 1.0  # the runtime scaling (no limit slows this arm); the slider is below
        if name == "target_speed_fraction":
            return s.slider
        if name == "payload":
            return s.payload
        if name == "payload_cog":
            return list(s.payload_cog)
        if name == "tcp_offset":
            return list(s.tcp)
        if name == "joint_mode":
            return [253] * 6  # JOINT_RUNNING_MODE
        if name == "joint_temperatures":
            return [30.0] * 6
        if name == "actual_main_voltage":
            return 48.0
        if name == "actual_robot_voltage":
            return 48.0
        t = output_type(name) or "DOUBLE"
        zero = {
            "VECTOR6D": [0.0] * 6,
            "VECTOR3D": [0.0] * 3,
            "VECTOR6INT32": [0] * 6,
            "VECTOR6UINT32": [0] * 6,
            "DOUBLE": 0.0,
            "BOOL": False,
        }
        return zero.get(t, 0)

    def _faults(self, conn: socket.socket) -> None:
        f = conn.makefile("rb")
        for raw in f:
            if len(raw) > 4096:
                conn.sendall(b"error: line too long\n")
                continue
            words = raw.decode(errors="replace").split()
            if not words:
                continue
            try:
                reply = self._fault_command(conn, words)
            except _BadCommand as e:
                reply = f"error: {e}"
            except Exception as e:  # noqa: BLE001 - a command may fail; the controller must not
                log.exception("fault command %r", words)
                reply = f"error: {type(e).__name__}: {e}"
            if reply is None:  # quit
                conn.sendall(b"ok\n")
                self.stopping.set()
                return
            conn.sendall((reply + "\n").encode())

    def _fault_command(self, conn: socket.socket, words: list[str]) -> str | None:
        """One fault-channel command: its reply, or None for ``quit``; bad arguments raise
        :class:`_BadCommand` before anything changes."""
        w, args = words[0], words[1:]

        def need(n: int, usage: str) -> None:
            if len(args) != n:
                raise _BadCommand(f"usage: {usage}")

        def number(v: str, what: str, lo: float, hi: float) -> float:
            try:
                x = float(v)
            except ValueError:
                raise _BadCommand(f"{what} {v!r}: a number from {lo:g} to {hi:g}") from None
            if not (np.isfinite(x) and lo <= x <= hi):
                raise _BadCommand(f"{what} {v!r}: a number from {lo:g} to {hi:g}")
            return x

        def index(v: str, what: str, hi: int) -> int:
            if not v.isdigit() or not 0 <= int(v) <= hi:
                raise _BadCommand(f"{what} {v!r}: an integer from 0 to {hi}")
            return int(v)

        with self.lock:
            s = self.s
            if w == "protective_stop":
                self._safety_stop(SAFETY_PROTECTIVE_STOP)
            elif w == "estop":
                self._safety_stop(SAFETY_ROBOT_EMERGENCY_STOP)
            elif w == "release":
                s.safety_mode = SAFETY_NORMAL
                s.mode = "idle"
            elif w == "drop":
                if args:
                    need(1, "drop [MS]")
                    ms = number(args[0], "MS", 0.0, 60000.0)
                    s.accept_hold_until = time.monotonic() + ms / 1000.0
                s.fault_log.append((self.now(), "connections dropped"))
                for c in list(self.clients):
                    if c is not conn:
                        try:
                            c.shutdown(socket.SHUT_RDWR)
                        except OSError:
                            pass
            elif w == "freeze":
                need(1, "freeze MS")
                ms = number(args[0], "MS", 0.0, 60000.0)
                s.fault_log.append((self.now(), "output frozen"))
                s.freeze_until = time.monotonic() + ms / 1000.0
            elif w == "di":
                need(2, "di N 0|1")
                n = index(args[0], "N", 7)
                if args[1] not in ("0", "1"):
                    raise _BadCommand(f"level {args[1]!r}: 0 or 1")
                level = int(args[1])
                s.fault_log.append((self.now(), f"digital input {n} = {level}"))
                s.din = (s.din | (1 << n)) if level else (s.din & ~(1 << n))
            elif w == "speed":
                need(1, "speed FRACTION")
                fr = number(args[0], "FRACTION", 0.0, 1.0)
                if fr <= 0.0:
                    raise _BadCommand("FRACTION must be above 0")
                s.fault_log.append((self.now(), f"speed slider {fr:g}"))
                s.slider = fr
            elif w == "push":
                need(2, "push J RAD")
                j = index(args[0], "J", 5)
                rad = number(args[1], "RAD", -0.5, 0.5)
                s.fault_log.append((self.now(), f"push joint {j} by {rad:g} rad"))
                s.q = s.q.copy()
                s.q[j] += rad
            elif w == "stick":
                need(2, "stick N 0|1|off")
                n = index(args[0], "N", 7)
                if args[1] not in ("0", "1", "off"):
                    raise _BadCommand(f"level {args[1]!r}: 0, 1 or off")
                s.fault_log.append((self.now(), f"output {n} stuck {args[1]}"))
                if args[1] == "off":
                    s.stuck.pop(n, None)
                else:
                    s.stuck[n] = int(args[1])
                self._set_dout(s.dout_cmd)
            elif w == "state":  # "state brief": without the servo log; "state record": with
                if args not in ([], ["brief"], ["record"]):
                    raise _BadCommand("usage: state [brief|record]")
                st: dict[str, Any] = {
                    "t": self.now(),
                    "q": s.q.tolist(),
                    "safety_mode": s.safety_mode,
                    "runtime_state": s.runtime_state,
                    "dout": s.dout,
                    "din": s.din,
                    "serial": self.serial,
                    "speed_slider": s.slider,
                    "dout_log": s.dout_log[-200:],
                    "fault_log": s.fault_log[-50:],
                    "servo_count": len(s.servo_log),
                    "servo_err_max": s.servo_err_max,
                    "output_gaps_ms": s.output_gaps[-50:],
                    "input_gaps_ms": s.input_gaps[-50:],
                    "cycle_stalls_ms": s.cycle_stalls[-50:],
                    "command_log": s.command_log[-50:],
                }
                if not args:
                    st["servo_log"] = s.servo_log[-100000:]
                    st["arrival_log"] = s.arrival_log[-100000:]
                if args == ["record"]:
                    st["lamp_output"] = self.lamp_output
                    st["output_changes"] = [[round(v, 6) for v in r] for r in s.output_changes]
                    st["q_trace"] = [[round(v, 6) for v in r] for r in s.q_trace]
                return json.dumps(st)
            elif w == "reset_stats":
                s.servo_log.clear()
                s.arrival_log.clear()
                s.servo_err_max = 0.0
            elif w == "quit":
                return None
            else:
                raise _BadCommand(f"unknown command '{w[:40]}'")
        return "ok"

    def start(self) -> None:
        self._listen(DASHBOARD_PORT, self._dashboard)
        self._listen(SCRIPT_PORT, self._script_port)
        self._listen(RTDE_PORT, None)
        self._listen(self.fault_port, self._faults)
        t = threading.Thread(target=self._rt_loop, daemon=True)
        t.start()
        self.threads.append(t)

    def serve_forever(self) -> None:
        self.start()
        while not self.stopping.wait(0.5):
            pass


def sim_options(
    host: str,
    fault_port: int,
    any_address: bool,
    initial_q: str | None,
    inputs_high: list[int],
    serial: str | None,
    remote_control: bool,
    speed_slider: float,
    kinematics: str | None,
    lamp_output: int,
) -> dict[str, Any]:
    """``uvd sim-robot``'s options checked, as :func:`main`'s keyword arguments; a bad one
    raises :class:`~uvd.errors.ConfigError` (one line, exit 2) before anything starts."""
    import ipaddress
    import math

    from drivers.ursim.kinematics import Dh
    from uvd.errors import ConfigError

    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise ConfigError(f"--host {host!r}: an IPv4 address, e.g. 127.0.0.2") from None
    if not host.startswith("127.") and not any_address:
        raise ConfigError(f"--host {host}: loopback only (127.x.y.z) unless --any-address is given")
    if not 1024 <= fault_port <= 65535 or fault_port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT):
        raise ConfigError(
            f"--fault-port {fault_port}: a port from 1024 to 65535 other than 29999, 30003, 30004"
        )
    q0 = None
    if initial_q:
        try:
            q0 = [float(v) for v in initial_q.split(",")]
        except ValueError:
            q0 = []
        if len(q0) != 6 or not all(math.isfinite(v) and abs(v) <= 2 * math.pi for v in q0):
            raise ConfigError(
                f"--initial-q {initial_q!r}: six finite joint angles in rad within +-2 pi, "
                "comma-separated"
            )
    din = 0
    for n in inputs_high:
        if not 0 <= n <= 7:
            raise ConfigError(f"--input-high {n}: a standard digital input is 0 to 7")
        din |= 1 << n
    if serial is not None and not (serial.isdigit() and len(serial) <= 20):
        raise ConfigError(f"--serial {serial!r}: digits only (ur_rtde checks), at most 20")
    if not (math.isfinite(speed_slider) and 0.0 < speed_slider <= 1.0):
        raise ConfigError(f"--speed-slider {speed_slider}: a fraction above 0, at most 1")
    if not 0 <= lamp_output <= 7:
        raise ConfigError(f"--lamp-output {lamp_output}: a standard digital output is 0 to 7")
    kin = None
    if kinematics:
        try:
            kin = json.loads(kinematics)
            if not isinstance(kin, dict):
                raise ValueError("a JSON object")
            Dh.with_deltas(kin)
        except ValueError as e:
            raise ConfigError(f"--kinematics: {e}") from None
    taken = check_ports_free(host, fault_port)
    if taken is not None:
        raise ConfigError(f"--host {host}: {taken}; is another simulator running there?")
    return {
        "host": host,
        "fault_port": fault_port,
        "initial_q": q0,
        "din": din,
        "serial": serial or SERIAL,
        "remote_control": remote_control,
        "speed_slider": speed_slider,
        "kinematics": kin,
        "lamp_output": lamp_output,
    }


def check_ports_free(host: str, fault_port: int) -> str | None:
    """None when the simulator's five ports are free on ``host``, else a line saying which is
    taken (checked before anything is printed)."""
    for port in (DASHBOARD_PORT, SCRIPT_PORT, RTDE_PORT, fault_port):
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind((host, port))
        except OSError as e:
            return f"{host}:{port} is in use or cannot be bound ({e.strerror or e})"
        finally:
            srv.close()
    return None


def main(
    host: str = "127.0.0.1",
    fault_port: int = FAULT_PORT,
    initial_q: list[float] | None = None,
    din: int = 0,
    serial: str = SERIAL,
    remote_control: bool = True,
    speed_slider: float = 1.0,
    kinematics: dict[str, list[float]] | None = None,
    lamp_output: int = 0,
) -> int:
    # above the driver's 80: the simulator stands in for a controller on its own machine,
    # which the client's threads (ur_rtde's receive threads wake on each package) cannot delay
    if not realtime_priority(90):
        log.warning(
            "no real-time priority (needs root or CAP_SYS_NICE): cycle timing may suffer under load"
        )
    import gc
    import sys

    sys.setswitchinterval(0.0002)  # short GIL slices: no thread waits long for the 500 Hz loops
    sim = Sim(
        host,
        fault_port,
        initial_q,
        din,
        serial,
        remote_control,
        speed_slider,
        kinematics,
        lamp_output,
    )
    gc.collect()
    gc.freeze()
    gc.disable()  # no collector pauses in the 500 Hz loops; the state holds no reference cycles
    sim.serve_forever()
    return 0
