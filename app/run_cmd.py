"""``uvd run``: one disinfection run, real or dry, driven by :mod:`app.machine`.

A dry run starts the controller simulator (``uvd sim-robot``) as a subprocess and renders
the simulated scene from the wrist camera's pose, read from the simulator's joint angles.
The real ur_rtde client drives the simulator exactly as it would a UR10e.

Exit codes: 0 DONE, 2 bad input, 3 ended in FAULT, 4 ABORTED. The last line printed is the
run folder.
"""

from __future__ import annotations


import contextlib
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from numpy.typing import NDArray

from app.config import (
    DEFAULT_CONFIG,
    UvdConfig,
    config_as_dict,
    config_hash,
    load_config,
    resolve_path,
)
from app.jobs import JobStore, process_start
from app.lifecycle import PARENT_ENV, RunStopped, StopSignals, current_stop
from app.machine import FINAL, Hooks, Machine, State, Work
from app.readback import load_json, read_progress, read_run_record
from app.rundir import RunDir, new_run_id
from app.fleet.robot import remote_abort
from app.status import StatusBus
from app.sim_source import SimCameraSource
from drivers.cameras import FileSource, RealSenseSource
from drivers.protocols import Camera
from uvd.errors import ConfigError, DriverError, PerceptionError, UvdError

if TYPE_CHECKING:
    from app.perceive import PerceptionResult, ScoutClouds, StackInfo
    from selection.pipeline import Selection
    from uvd.frame import RgbdFrame
    from app.perception_process import PerceptionProcess
    from drivers.arm import UrRtdeArm
    from drivers.ursim.launch import SimulatorProcess

INJECTABLE = {
    "protective-stop": "protective_stop",
    "estop": "estop",
    # every link dropped and no new one answered for 1 s (a network fault): ur_rtde's
    # inline reconnect blocks the driver, whose watcher then reports it (drivers.arm.STUCK_S)
    "disconnect": "drop 1000",
    "interlock": None,
    "speed-scaling": "speed 0.5",  # the pendant slider to 50%
    "push": "push 0 0.05",  # an external push: joint 1 (the base) by 0.05 rad
    "lamp-stuck-low": None,  # the lamp output stuck at that level (robot.lamp_output)
    "lamp-stuck-high": None,
    "presence": None,  # the first of robot.presence_inputs goes low
}
EXIT = {State.DONE: 0, State.FAULT: 3, State.ABORTED: 4}


def parse_inject(spec: str | None, cfg: UvdConfig, dry: bool) -> tuple[str, float] | None:
    if spec is None:
        return None
    if not dry:
        raise ConfigError(f"--inject {spec}: faults are injected in dry runs only (add --dry-run)")
    kind, _, frac = spec.partition("@")
    if kind not in INJECTABLE:
        raise ConfigError(
            f"--inject {spec}: unknown fault '{kind}' (allowed: {', '.join(INJECTABLE)})"
        )
    try:
        f = float(frac)
    except ValueError:
        raise ConfigError(
            f"--inject {spec}: FRACTION must be a number between 0 and 1, e.g. {kind}@0.5"
        ) from None
    if not 0.0 < f < 1.0:
        raise ConfigError(f"--inject {spec}: FRACTION must be between 0 and 1 (exclusive)")
    if kind == "interlock" and cfg.robot.interlock_input is None:
        raise ConfigError(
            f"--inject {spec}: robot.interlock_input is null; set the interlock's digital input"
        )
    if kind == "presence" and not cfg.robot.presence_inputs:
        raise ConfigError(
            f"--inject {spec}: robot.presence_inputs is empty; set the presence sensors' inputs"
        )
    return kind, f


class RunHooks(Hooks):
    """The machine's outside: camera, perception, selection, and the run folder."""

    def __init__(
        self,
        cfg: UvdConfig,
        rd: RunDir,
        camera: Camera,
        sim: Any,
        perception: PerceptionProcess | None = None,
    ):
        self.cfg, self.rd, self.camera, self.sim = cfg, rd, camera, sim
        #: perception and selection in a child process (run.perception_process), else here
        self.perception = perception
        self._stack: Any = None
        self._info: StackInfo | None = None
        self.stage_ms: dict[str, float] = {}
        self._capture_wait_ms = 0.0

    def capture(self, T_base_camera: NDArray[np.float64] | None) -> RgbdFrame:
        t0 = time.perf_counter()
        if self.perception is not None:
            self.perception.last_capture_ms = None
        frame = self.camera.capture(T_base_camera)
        ms = (time.perf_counter() - t0) * 1e3
        own = None if self.perception is None else self.perception.last_capture_ms
        self.stage_ms["capture"] = ms
        self._capture_wait_ms = 0.0 if own is None else max(0.0, ms - own)
        return frame

    def capture_wait_ms(self) -> float:
        return self._capture_wait_ms

    def pipelined(self) -> bool:
        return (
            self.perception is not None  # perception in this process: no parallel to gain
            and self.cfg.run.capture.pipelined
            and self.cfg.perception.detector.backend == "geometric"
        )

    def scout(self, frame: RgbdFrame) -> ScoutClouds | None:
        if not self.pipelined() or self.perception is None:
            return None
        return self.perception.scout(frame)

    def perceive_later(self, frame: RgbdFrame) -> Callable[[], PerceptionResult]:
        if self.perception is None:
            return super().perceive_later(frame)
        wait = self.perception.perceive_later(frame)
        return lambda: self._from_child(wait())

    def _from_child(self, out: tuple[PerceptionResult, StackInfo, float]) -> PerceptionResult:
        """The child's perception, its models' description and load time recorded."""
        res, self._info, load_ms = out
        if load_ms:
            self.stage_ms["load_models"] = load_ms
        self.stage_ms["perceive"] = res.total_ms
        return res

    def perceive(self, frame: RgbdFrame) -> PerceptionResult:
        from app.perceive import build_stack, perceive

        if self.perception is not None:  # this thread only waits on the child
            return self._from_child(self.perception.perceive(frame))
        else:
            if self._stack is None:
                t0 = time.perf_counter()
                self._stack = build_stack(self.cfg)
                self._info = self._stack.info()
                self.stage_ms["load_models"] = (time.perf_counter() - t0) * 1e3
            res = perceive(frame, self.cfg.run.prompt, self._stack, self.cfg)
        self.stage_ms["perceive"] = res.total_ms
        return res

    def select(self, result: PerceptionResult) -> Selection:
        from app.overlay import perception_overlay
        from app.perceive import OutputDir, summary, write_perception
        from app.select_stage import draw_selection, select, write_selection

        if self._info is None:  # perceive() sets it (a fused multi-view result too)
            raise PerceptionError("a selection came before any perception")
        sel, ms = (
            self.perception.select(result)
            if self.perception is not None
            else select(result, self.cfg)
        )
        self.stage_ms["select"] = ms
        out = OutputDir(self.rd.path / "perception")
        try:
            m = result.masks
            img = perception_overlay(
                result.frame.color,
                m.target,
                m.nontarget,
                result.target_detections,
                result.fine_detections + result.nontarget_detections,
            )
            write_perception(
                result, out, draw_selection(img, result, sel, self.cfg.selection.buffer)
            )
            write_selection(out, sel)  # cleaning points and the buffer's points
            s = summary(result, self._info, self.cfg)
            s["counts"].update({f"selection_{k}": v for k, v in sel.counts.items()})
            s["timings_ms"]["select"] = round(ms, 2)
            out.write_json("summary.json", s)
            out.commit()
        except BaseException:
            out.abort()
            raise
        return sel

    def save_plan(self, p: Any, points: NDArray[np.float64]) -> None:
        from app.plan_cmd import dose_png, plan_json, plan_png

        n = 1
        while (self.rd.path / ("plan" if n == 1 else f"plan-{n}")).exists():
            n += 1
        self.stage_ms["plan"] = float(sum(p.timings_ms.values()))
        d = self.rd.sub("plan" if n == 1 else f"plan-{n}")
        data = plan_json(p, self.cfg, points)
        data["waypoint_done_t"] = [round(float(v), 4) for v in p.waypoint_done_t]
        tmp = d / ".trajectory.npz.tmp.npz"
        tr = p.trajectory
        np.savez_compressed(tmp, t=tr.t, q=tr.q, qd=tr.qd, lamp=tr.lamp)
        tmp.replace(d / "trajectory.npz")
        plan_png(p, d / ".plan.png.tmp.png", points)
        (d / ".plan.png.tmp.png").replace(d / "plan.png")
        if dose_png(p, d / ".dose.png.tmp.png"):
            (d / ".dose.png.tmp.png").replace(d / "dose.png")
        if p.dose is not None:
            np.savez_compressed(
                d / ".dose.npz.tmp.npz",
                samples=p.dose.samples,
                dose=p.dose.dose,
                reachable=p.dose.reachable,
                nontarget_dose=p.dose.nontarget_dose,
            )
            (d / ".dose.npz.tmp.npz").replace(d / "dose.npz")
        (d / "plan.json").write_text(json.dumps(data, indent=2) + "\n")

    def saved(self, what: str, work: Work, extra: dict[str, Any] | None = None) -> None:
        if what == "capture":
            from drivers.frame_files import save_frame_folder

            if work.frame is not None:
                n = work.view_index  # multi-view: capture/, capture-2/, ...
                save_frame_folder(work.frame, self.rd.sub("capture" if n <= 1 else f"capture-{n}"))
            return
        if what == "views":  # multi-view: each view, what it gave, the fusion's counts
            if work.views is not None:
                self.rd.write_json("views.json", work.views)
            return
        if what == "selection" and work.points is not None and work.normals is not None:
            # the run's cleaning points as planned (after a re-capture on resume: the done
            # ones first, then the fresh ones), so progress.json's indices match the file
            from app.select_stage import CSV_HEADER

            rows = [CSV_HEADER] + [
                ",".join(f"{v:.6f}" for v in (*p, *n))
                for p, n in zip(work.points, work.normals, strict=True)
            ]
            self.rd.write_text("perception/cleaning_points.csv", "\n".join(rows) + "\n")
        self.rd.write_json("progress.json", progress_json(work))

    def inject(self, kind: str) -> None:
        if self.sim is None:
            return
        lo = self.cfg.robot.lamp_output
        pin = self.cfg.robot.presence_inputs
        cmd = INJECTABLE[kind] or {
            "lamp-stuck-low": f"stick {lo} 0",
            "lamp-stuck-high": f"stick {lo} 1",
            "presence": f"di {pin[0] if pin else 0} 0",
        }.get(kind, f"di {self.cfg.robot.interlock_input} 0")
        self.sim.fault(cmd)

    def expected_serial(self) -> str | None:
        """A dry run: the nonce its own simulator was started with; a real run:
        ``robot.serial`` when set."""
        return self.sim.serial if self.sim is not None else self.cfg.robot.serial

    def lamp_output_off(self) -> bool | None:
        if self.sim is None:
            return None
        try:
            return not (int(self.sim.state(brief=True)["dout"]) >> self.cfg.robot.lamp_output & 1)
        except (OSError, ValueError, KeyError):
            return None


def progress_json(w: Work) -> dict[str, Any]:
    return {
        "t_reached_s": round(w.t_reached, 4),
        "done": sorted(int(i) for i in w.done),
        "unreachable": {str(k): v for k, v in sorted(w.unreachable.items())},
        "points": 0 if w.points is None else len(w.points),
        "last_q": None if w.q is None else [float(v) for v in w.q],
        "plan_attempts": w.plan_attempts,
        "lamp_on_s": round(w.lamp_on_s, 3),
    }


def real_camera(cfg: UvdConfig) -> Camera:
    """A D435i (pyrealsense2), or a frame file (dry runs and tools; a real run refuses it at
    the door): the pose is the wrist camera's, per capture, or the fixed one."""
    fixed = cfg.camera.transform()
    pose = None if fixed is None else np.asarray(fixed, np.float64)
    if cfg.camera.source == "realsense":
        return RealSenseSource(
            cfg.camera.width,
            cfg.camera.height,
            tuple(cfg.camera.realsense_filters),
            cfg.camera.realsense_serial,
            pose,
        )
    if not cfg.camera.file:
        raise ConfigError("camera.file: camera.source is 'file' but no file is given")
    return FileSource(resolve_path(cfg.camera.file), pose)


def restore_work(rd: RunDir) -> Work:
    """What a faulted run had done: its cleaning points, scene, done and unreachable points."""
    from app.plan_cmd import read_points_csv, scene_cloud

    per = rd.path / "perception"
    if not (per / "cleaning_points.csv").is_file():
        raise ConfigError(
            f"{rd.path}: the run faulted before its cleaning points were chosen; start a new run"
        )
    pts, nrm = read_points_csv(per / "cleaning_points.csv")
    prog = read_progress(rd.path / "progress.json")
    w = Work(points=pts, normals=nrm, cloud=scene_cloud(per))  # scene_cloud checks the .npy
    from app.select_stage import buffer_points, dose_surface_points

    w.keep_out = buffer_points(per)  # what the lamp keeps away from (selection.buffer_from)
    w.target_cloud = dose_surface_points(per)
    w.done = set(prog.done)
    w.unreachable = {int(k): v for k, v in prog.unreachable.items()}
    w.plan_attempts = 0
    w.lamp_on_s = prog.lamp_on_s  # run.max_lamp_on_s is per run: a resume goes on counting
    if any(i >= len(pts) for i in w.done | set(w.unreachable)):
        raise ConfigError(
            f"{rd.path / 'progress.json'}: done points do not match cleaning_points.csv"
        )
    return w


#: faults after which the scene may have changed: a resume captures and perceives again
RECAPTURE_AFTER = ("interlock", "estop", "disconnect", "preflight", "presence", "heartbeat")


def recapture_reason(prior: dict[str, Any]) -> str | None:
    """Why a resume must capture again (the last attempt's first fault), or None: after an
    interlock (the door was opened), an emergency stop, a lost link or driver (uvd cannot
    tell how long it was down, so every one counts as longer than 2 s) or a preflight
    refusal. After a protective stop, tracking, speed-scaling or a requested stop the scene
    is taken as unchanged."""
    hist = prior.get("history") or []
    faults = hist[-1].get("faults", []) if hist and isinstance(hist[-1], dict) else []
    kind = faults[0].get("kind") if faults and isinstance(faults[0], dict) else None
    return str(kind) if kind in RECAPTURE_AFTER else None


def _check_real_run(cfg: UvdConfig, src: Path | str) -> None:
    """A real run plans real scenes in the base frame: a live camera (``realsense``; a file
    or the simulated camera would plan recorded or rendered points as if they were the
    scene in front of the arm) and a camera pose (the wrist's, or a fixed camera's
    ``T_base_camera``)."""
    if cfg.camera.source != "realsense":
        raise ConfigError(
            f"{src}: camera.source: '{cfg.camera.source}' is for dry runs (a real run needs "
            "the live camera: realsense); add --dry-run, or set camera.source: realsense"
        )
    if cfg.camera.mount == "fixed" and cfg.camera.T_base_camera is None:
        raise ConfigError(
            f"{src}: camera.T_base_camera: a real run with camera.mount: fixed needs the "
            "camera's pose in the base frame (4x4), or mount: wrist"
        )


class LiveStatus:
    """``uvd run``'s progress on stderr when stderr is a terminal and not ``--quiet``: one
    live line, the stage and how long it has lasted (redrawn 4 times a second, gone at the
    end); nothing otherwise, so a log file or a pipe gets only the log lines. Standard
    output goes through the same console only when it is a terminal too."""

    def __init__(self, quiet: bool) -> None:
        self._live: Any = None
        self._text = ""
        if quiet or not sys.stderr.isatty():
            return
        from rich.console import Console
        from rich.live import Live
        from rich.spinner import Spinner

        self._spinner = Spinner("dots", text="starting")
        self._live = Live(
            self._spinner,
            console=Console(stderr=True),
            transient=True,
            refresh_per_second=4,
            redirect_stdout=sys.stdout.isatty(),
            redirect_stderr=True,
        )

    def __enter__(self) -> LiveStatus:
        if self._live is not None:
            self._live.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._live is not None:
            self._live.stop()

    def show(self, text: str) -> None:
        if self._live is not None and text != self._text:
            self._text = text
            self._spinner.update(text=text)


def stage_line(machine: Machine, now: float) -> str:
    """The machine's state and its time in it (whole seconds); in EXECUTE, the share of the
    points done."""
    line = f"{machine.state} {now - machine.entered:.0f} s"
    if machine.state == State.EXECUTE and machine.points_total():
        line += f", {100 * machine.progress():.0f}% of {machine.points_total()} points"
    return line


def warm_before_ticks(cfg: UvdConfig) -> None:
    """What a worker thread would otherwise load while the ticks run, holding the interpreter
    lock the whole time: the lamp-rule kernels the preflight's kinematics check calls (their
    cache load, 1.05 s measured: a 660 ms tick in CONNECT), the batch FK kernel and
    matplotlib's fonts for the plan's figures (456 ms for the fonts: a 127 ms tick in PLAN;
    985 ms in a fresh clone, where the FK kernel was compiled there), and the modules a tick
    would import first (multi-view's, 150 ms: a 134 ms CAPTURE tick; scipy's rotations for the
    first progress report). About 1.5 s more before the run starts (a first run after an
    install compiles instead), none of it in a tick."""
    from app.plan_cmd import warm_plots
    from app.preflight import arm_model, kinematics_error

    from scipy.spatial.transform import Rotation  # noqa: F401 - the first progress's tcp

    if cfg.run.capture.multi_view:
        import app.multiview  # noqa: F401 - 150 ms of imports: a 134 ms CAPTURE tick

    home = tuple(float(v) for v in cfg.planning.home_q)
    kinematics_error(cfg, home, (0.5, 0.0, 0.5, 0.0, 3.14, 0.0))
    arm_model(cfg).poses(np.tile(np.asarray(home, np.float64), (2, 1)), "lamp")  # the figures'
    warm_plots()
    # what is loaded by now stays for the run: out of the collector's full passes, which
    # otherwise walk it all in whichever tick allocates at the wrong moment (220,000 objects
    # here, a 125 ms pass of CPU; a mobile dry run under load had a 1.4 s EXECUTE tick, 325 ms
    # of it CPU, inside a 1 kB progress.json write)
    import gc

    gc.collect()
    gc.freeze()


def run(
    config_path: str | None,
    dry_run: bool,
    inject_spec: str | None,
    resume: str | None,
    quiet: bool,
    views: int | None = None,
) -> int:
    """One run. SIGINT/SIGTERM are handled from the first line: exit 4 at any moment.
    ``views``: ``--views N`` (1: one frame; more: multi-view with at most N views)."""
    stop = current_stop()
    try:
        return _run(config_path, dry_run, inject_spec, resume, quiet, stop, views)
    finally:
        stop.restore()


def with_views(cfg: UvdConfig, views: int | None) -> UvdConfig:
    """``cfg`` with ``--views N``: run.capture.multi_view on when N > 1, max_views N."""
    if views is None:
        return cfg
    if not 1 <= views <= 12:
        raise ConfigError(f"--views {views}: must be 1 (one frame) to 12")
    if views > 1 and cfg.camera.mount != "wrist":
        raise ConfigError(f"--views {views}: more views need a wrist camera (camera.mount: wrist)")
    c = cfg.run.capture.model_copy(update={"multi_view": views > 1, "max_views": views})
    return cfg.model_copy(update={"run": cfg.run.model_copy(update={"capture": c})})


def _run(
    config_path: str | None,
    dry_run: bool,
    inject_spec: str | None,
    resume: str | None,
    quiet: bool,
    stop: StopSignals,
    views: int | None = None,
) -> int:
    say: Callable[[str], None] = (lambda _s: None) if quiet else (lambda s: print(s, flush=True))
    prior: dict[str, Any] = {}
    work: Work | None = None
    rd: RunDir | None = None
    if resume is not None:
        if config_path is not None or views is not None:
            raise ConfigError(
                "--resume RUN_DIR takes its config from the run folder; leave out "
                + ("--config" if config_path is not None else "--views")
            )
        rd = RunDir.open_existing(Path(resume))
        record = read_run_record(rd.path / "run.json")
        prior = load_json(rd.path / "run.json")
        if record.outcome == "DONE":
            raise ConfigError(f"{rd.path}: this run is already DONE; nothing to resume")
        last_q = read_progress(rd.path / "progress.json").last_q  # every file checked first
        cfg = load_config(rd.path / "config.yaml")
        dry_run = record.mode == "dry"
        work = restore_work(rd)
    else:
        cfg = with_views(load_config(config_path), views)
        last_q = None
    src = rd.path / "config.yaml" if rd is not None else config_path or DEFAULT_CONFIG
    inject = parse_inject(inject_spec, cfg, dry_run)
    if not dry_run:  # before anything is written; a dry run's camera is the simulated one
        _check_real_run(cfg, src)
    stop.check()  # nothing written yet: a stop here leaves nothing behind
    mode = "dry" if dry_run else "real"
    jobs = JobStore(resolve_path(cfg.run.runs_dir) / "jobs.sqlite")
    for old in jobs.mark_interrupted():
        print(f"uvd: warning: run {old} was interrupted (marked INTERRUPTED)", file=sys.stderr)
    if rd is None:
        rd = RunDir.create(resolve_path(cfg.run.runs_dir), new_run_id(cfg.run.robot_name))
        (rd.path / "config.yaml").write_text(
            "# the effective configuration of this run (every key); uvd run --resume reads it\n"
            + yaml.safe_dump(config_as_dict(cfg), sort_keys=False)
        )
    attempts = int(prior.get("attempts", 0)) + 1
    started = float(prior.get("started", time.time()))
    meta = {
        "run_id": rd.run_id,
        "mode": mode,
        "prompt": cfg.run.prompt,
        "config_hash": config_hash(cfg),
        "site": cfg.run.site,
        "robot": cfg.run.robot_name,
        "started": started,
        "attempts": attempts,
        "inject": [*prior.get("inject", []), inject_spec]
        if inject_spec
        else prior.get("inject", []),
        "outcome": "RUNNING",
        "pid": os.getpid(),
        "history": prior.get("history", []),
    }
    meta.pop("reason", None)
    rd.write_json("run.json", meta)
    if work is None:
        rd.write_json("progress.json", progress_json(Work()))
    jobs.upsert(
        run_id=rd.run_id,
        config_hash=meta["config_hash"],
        prompt=cfg.run.prompt,
        mode=mode,
        started=started,
        ended=None,
        outcome="RUNNING",
        run_dir=str(rd.path),
        attempts=attempts,
        pid=os.getpid(),
        pid_start=process_start(os.getpid()),
        reason=None,
    )
    rd.log(f"run {rd.run_id} attempt {attempts} ({mode}){' resume' if work else ''}")

    sim: SimulatorProcess | None = None
    camera: Camera | None = None
    arm: UrRtdeArm | None = None
    machine: Machine | None = None
    hooks: RunHooks | None = None
    bus: StatusBus | None = None
    error: BaseException | None = None
    folder_error: str | None = None
    lamp_after = None
    lamp_rtde: bool | None = None
    t_start = time.monotonic()
    with contextlib.ExitStack() as closing:
        # From here on every path out closes the bus (its Zenoh threads would keep the
        # process alive), stops the simulator, and records an outcome: never RUNNING.
        try:
            live = closing.enter_context(LiveStatus(quiet))
            live.show("connecting to the status bus")
            bus = closing.enter_context(
                StatusBus(cfg.status, cfg.run.site, cfg.run.robot_name, resolve_path)
            )
            # a remote abort (the dashboard's control/abort) takes the SIGINT path
            bus.serve_fleet(jobs.path, lambda why: remote_abort(stop, why))
            if bus.warning:
                rd.log(f"WARNING: {bus.warning}")
                print(f"uvd: warning: {bus.warning}", file=sys.stderr)
            stop.check()
            from drivers.arm import UrRtdeArm

            perception: PerceptionProcess | None = None
            if cfg.run.perception_process:
                from app.perception_process import PerceptionProcess

                # its start and the models' load run beside CONNECT and HOME; a resume that
                # goes straight to PLAN never starts it
                recapturing = work is None or recapture_reason(prior) is not None
                perception = PerceptionProcess(cfg, load=recapturing, sim_camera=dry_run)
                closing.callback(perception.close)
            if dry_run:
                from drivers.ursim.launch import start_on_free_host

                il = cfg.robot.interlock_input
                live.show("starting the simulator")
                os.environ[PARENT_ENV] = str(os.getpid())  # the simulator dies with this run
                # its own port set: sim.host, or the next loopback address nobody holds
                sim = start_on_free_host(
                    cfg.sim.host,
                    cfg.sim.fault_port,
                    initial_q=last_q,
                    inputs_high=(() if il is None else (il,)) + tuple(cfg.robot.presence_inputs),
                    speed_slider=cfg.sim.speed_slider,
                    remote_control=cfg.sim.remote_control,
                    kinematics=cfg.sim.kinematics.model_dump() if cfg.sim.kinematics else None,
                    lamp_output=cfg.robot.lamp_output,
                    log_path=rd.path / "simulator.log",  # its stderr, never a full pipe
                )
                stop.check()
                if perception is not None:  # rendered in the perception process
                    from app.perception_process import ChildSimCamera

                    camera = ChildSimCamera(perception, cfg)
                else:
                    camera = SimCameraSource(cfg)
                host = sim.host
            else:
                camera = real_camera(cfg)
                host = cfg.robot.host
            stop.check()
            live.show("connecting to the arm")
            stale, wd = (
                (cfg.sim.stale_state_s, cfg.sim.watchdog_hz)
                if dry_run
                else (cfg.robot.stale_state_s, cfg.robot.watchdog_hz)
            )
            arm = UrRtdeArm(
                host,
                cfg.robot.lamp_output,
                cfg.robot.interlock_input,
                cfg.robot.servo_lookahead_s,
                cfg.robot.servo_gain,
                stale,
                wd,
                presence_inputs=cfg.robot.presence_inputs,
            )
            hooks = RunHooks(cfg, rd, camera, sim, perception)
            warm_before_ticks(cfg)
            rd.start_background()  # the ticks' run-folder writes wait in their own thread

            def log_line(line: str) -> None:
                rd.log(line)
                say(f"[{time.monotonic() - t_start:6.1f} s] {line}")

            machine = Machine(
                cfg,
                arm,
                hooks,
                bus,
                rd.run_id,
                mode,
                log_line,
                resume=work,
                inject=inject,
                run_dir=str(rd.path),
                recapture=recapture_reason(prior) if work is not None else None,
            )
            stop.check()
            stop.on_stop = machine.request_abort
            period = 1.0 / cfg.run.tick_hz
            nxt = time.monotonic()
            while not machine.finished:
                machine.tick()
                live.show(stage_line(machine, time.monotonic()))
                nxt += period
                time.sleep(max(0.0, nxt - time.monotonic()))
                if time.monotonic() - nxt > 1.0:
                    nxt = time.monotonic()
        except BaseException as e:  # recorded below as FAULT or ABORTED, then re-raised
            error = e
        finally:
            stop.on_stop = None
            lamp_rtde = _final_readback(machine)
            lamp_after = _shut_down(cfg, rd, machine, arm, sim, camera)
            folder_error = rd.stop_background()  # every queued write done before run.json

        if isinstance(error, RunStopped | KeyboardInterrupt):
            state, reason = State.ABORTED, stop.reason or "stopped by SIGINT"
        elif error is not None:
            state = State.FAULT
            reason = (
                str(error) if isinstance(error, UvdError) else f"{type(error).__name__}: {error}"
            )
        else:  # the loop ran to its end: the machine exists
            state, reason = (machine.state if machine else State.FAULT), None
            if state not in FINAL:
                state = State.ABORTED
            if state != State.DONE and machine is not None:  # why, as the machine said it
                reason = machine.abort_reason or (
                    machine.transitions[-1].reason if machine.transitions else str(state)
                )
        if reason is not None:
            rd.log(f"{state}: {reason}")
        if folder_error is not None:
            rd.log(f"WARNING: {folder_error}")
            say(f"warning: {folder_error}")
        summary = machine.summary() if machine is not None else {}
        summary["run_dir"] = str(rd.path)
        wall = time.monotonic() - t_start
        meta["history"] = [
            *meta["history"],
            {
                "attempt": attempts,
                "outcome": str(state),
                "wall_s": round(wall, 2),
                "stages_s": summary.get("stages_s", {}),
                "tick_ms_max": summary.get("tick_ms_max"),  # the machine's longest tick
                "ticks": summary.get("ticks"),  # per state, and where slow ticks' time went
                "stage_ms": {k: round(v, 1) for k, v in hooks.stage_ms.items()} if hooks else {},
                "transitions": [t.__dict__ for t in machine.transitions] if machine else [],
                "faults": summary.get("faults", []),
                "lamp_output_off_after": lamp_after,
                # the lamp output read back over RTDE on every way out (off: True / False;
                # None: it could not be read)
                "lamp_readback": machine.lamp_readback if machine else [],
                "lamp_off_rtde": lamp_rtde,
                "preflight": machine.preflight if machine else None,
                "sched_fifo": getattr(arm, "sched_fifo", None),
                "stream": machine.work.stream if machine else None,
                "inject": inject_spec,
                "recaptured": machine.recapture if machine else None,
                "run_folder_error": folder_error,  # a queued run-folder write that failed
                **({"reason": reason} if reason else {}),
            },
        ]
        meta.update(
            outcome=str(state),
            ended=time.time(),
            points_planned=summary.get("points_planned", 0),
            points_done=summary.get("points_done", 0),
            faults=[f for h in meta["history"] for f in h["faults"]],
        )
        if reason is not None:
            meta["reason"] = reason
        rd.write_json("run.json", meta)
        if machine is not None:
            rd.write_json("progress.json", progress_json(machine.work))
            from app.coverage import write_coverage  # coverage.json (issue 15; never raises)

            write_coverage(rd, cfg, machine.work, camera, state == State.DONE)
        jobs.upsert(
            run_id=rd.run_id,
            config_hash=meta["config_hash"],
            prompt=cfg.run.prompt,
            mode=mode,
            started=started,
            ended=meta["ended"],
            outcome=str(state),
            points_planned=meta["points_planned"],
            points_done=meta["points_done"],
            faults=meta["faults"],
            run_dir=str(rd.path),
            attempts=attempts,
            reason=reason,
        )
        try:
            from app.report import write_report

            write_report(rd, meta)
        except Exception as e:  # the outcome is recorded; a report that fails is a warning
            print(f"uvd: warning: report.html not written ({e})", file=sys.stderr)
        if bus is not None:
            bus.set_summary({**summary, "state": str(state)})
    if error is not None and not isinstance(error, RunStopped | KeyboardInterrupt | UvdError):
        raise error  # a bug: its traceback, after the outcome is recorded
    if isinstance(error, RunStopped | KeyboardInterrupt):
        print(f"uvd: {reason} (ABORTED)", file=sys.stderr)
    elif error is not None:
        print(f"uvd: error: {reason}", file=sys.stderr)
    if not quiet:
        stages = ", ".join(f"{k} {v:.1f} s" for k, v in summary.get("stages_s", {}).items())
        print(
            f"{state}: {meta['points_done']} of {meta['points_planned']} points "
            f"in {wall:.1f} s ({stages})"
        )
        if lamp_after is not None:
            print(f"lamp output at the end: {'off' if lamp_after else 'ON'}")
        if lamp_rtde is not None:
            print(f"lamp output read back over RTDE: {'off' if lamp_rtde else 'ON'}")
        for pj in sorted(rd.path.glob("plan*/plan.json")):
            try:
                dz = json.loads(pj.read_text()).get("dose")
            except (OSError, ValueError):
                dz = None
            if dz:
                print(
                    f"dose ({pj.parent.name}): {100 * dz['covered_fraction']:.1f}% "
                    f"of {dz['target_area_m2']:.3f} m^2 at >= {dz['required_mJ_cm2']:g} mJ/cm^2, "
                    f"overdose mean {dz['overdose_mean']:.2f}x max {dz['overdose_max']:.2f}x, "
                    f"non-target max {dz['nontarget_max_mJ_cm2']:.2f} mJ/cm^2, "
                    f"lamp on {dz['lamp_on_s']:.1f} s = "
                    f"{dz['lamp_on_over_lower_bound']:.2f}x the lower bound"
                )
        print(f"report: {rd.path / 'report.html'}")
    print(rd.path)
    code, problem = exit_code(
        state,
        isinstance(error, ConfigError),
        lamp_rtde,
        machine is not None and machine.ever_connected,
    )
    if problem:
        print(f"uvd: {problem}", file=sys.stderr)
    return code


def exit_code(
    state: State, config_error: bool, lamp_off_rtde: bool | None, reached_controller: bool
) -> tuple[int, str | None]:
    """A run's exit code and the line that says why it is not the state's own: 2 for a
    configuration error; 3 on every way out (DONE, FAULT, ABORTED) when the lamp output reads
    on over RTDE, or could not be read once the controller was reached (a run stopped before
    that commanded no output, and keeps its state's code); otherwise 0, 3, 4 (``EXIT``)."""
    if config_error:
        return 2, None
    if lamp_off_rtde is False:
        return 3, "WARNING: the lamp output reads ON after the run"
    if lamp_off_rtde is None and reached_controller:
        return 3, "the lamp output could not be read back over RTDE"
    return EXIT[state], None


def _final_readback(machine: Machine | None) -> bool | None:
    """The lamp output over RTDE as the run ends (True: off; None: it could not be read):
    the machine's read-back at its final state, or one now when it never got there."""
    if machine is None:
        return None
    try:
        if machine.state not in FINAL or not machine.lamp_readback:
            machine.read_lamp_back("shutdown")
        if machine.lamp_readback and machine.lamp_readback[-1]["off"] is None:
            machine.lamp_off_over_a_new_link()  # the driver died: a new one, off, read
    except Exception:  # noqa: BLE001 - a read-back that fails is reported as not read
        return None
    return machine.lamp_readback[-1]["off"] if machine.lamp_readback else None


def _shut_down(
    cfg: UvdConfig,
    rd: RunDir,
    machine: Machine | None,
    arm: UrRtdeArm | None,
    sim: SimulatorProcess | None,
    camera: Camera | None,
) -> bool | None:
    """Lamp off, arm disconnected, simulator stopped and reaped, camera closed: each step
    runs even if one before it fails. Returns whether the simulator's lamp output is off."""
    lamp_after = None
    steps: list[Callable[[], None]] = []
    if machine is not None:
        steps.append(machine.close)
    if arm is not None:

        def arm_off() -> None:
            try:
                if arm.connected and not arm.streaming:
                    arm.lamp(False)
            except DriverError:
                pass
            arm.disconnect()  # stops a running stream first

        steps.append(arm_off)
    if sim is not None:

        def sim_record() -> None:
            nonlocal lamp_after
            try:
                sst = sim.record()  # with output_changes and q_trace
                lamp_after = not (int(sst["dout"]) >> cfg.robot.lamp_output & 1)
                rd.write_json("simulator.json", sst)  # the controller's own record
            except (OSError, ValueError, KeyError):
                pass

        steps += [sim_record, sim.stop]
    if camera is not None and hasattr(camera, "close"):
        steps.append(camera.close)
    for step in steps:
        try:
            step()
        except Exception as e:  # broad on purpose: the next step (the simulator's stop) runs
            rd.log(f"WARNING: shutting down: {type(e).__name__}: {e}")
    if sim is not None and sim.proc.poll() is None:  # still there: kill and reap it
        sim.proc.kill()
        sim.proc.wait(5.0)
    return lamp_after
