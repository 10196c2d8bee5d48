"""Issue 17: every way into and out of a uvd process is clean (no hang, no orphan, no record
left RUNNING, no traceback for bad input). One named test per case the issue reproduced.

The subprocess tests are ``slow``; the in-process ones (job records, staging, schemas, the
bus) are ``fast``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from app.config import PROJECT_HOME

PCD = PROJECT_HOME / "tests" / "data" / "pcl" / "table_scene_mug_stereo_textured.pcd"


def uvd(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app", *args], capture_output=True, text=True, timeout=timeout
    )


def start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "app", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def one_line_error(r: subprocess.CompletedProcess[str], needle: str) -> None:
    err = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr, r.stderr
    assert len(err) == 1 and err[0].startswith("uvd: error:") and needle in err[0], r.stderr


def config(tmp_path: Path, **over: Any) -> Path:
    cfg: dict[str, Any] = {
        "run": {"runs_dir": str(tmp_path / "runs")},
        "status": {"enabled": False},
    }
    for k, v in over.items():
        cfg.setdefault(k, {}).update(v)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def simulators(host: str) -> list[int]:
    """Pids of controller simulators listening on ``host`` (from /proc: no pgrep needed)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sim-robot" in cmd and host.encode() in cmd:
            try:
                state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
            except (OSError, IndexError):
                continue
            if state != "Z":
                out.append(int(d.name))
    return out


def handles_sigterm(pid: int, seconds: float = 30.0) -> None:
    """Wait until the process catches SIGTERM (its SigCgt mask in /proc): uvd's first line
    installs the handler, about 50 ms after exec on a quiet machine."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            status = Path(f"/proc/{pid}/status").read_text()
        except OSError:
            return
        cgt = next((ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt")), "0")
        if int(cgt, 16) >> (signal.SIGTERM - 1) & 1:
            return
        time.sleep(0.005)
    pytest.fail(f"process {pid} never caught SIGTERM")


def children_of(pid: int) -> list[int]:
    """Live processes a uvd run started (they carry ``UVD_PARENT_PID=<its pid>``: the
    simulator, the arm's driver process), whoever their parent is now."""
    mark = f"UVD_PARENT_PID={pid}".encode()
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if mark in env and state != "Z":
            out.append(int(d.name))
    return out


def wait_no_children(pid: int, seconds: float = 10.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and children_of(pid):
        time.sleep(0.1)
    return children_of(pid)


def wait_gone(host: str, seconds: float = 10.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and simulators(host):
        time.sleep(0.1)
    return simulators(host)


def run_records(tmp_path: Path) -> list[dict[str, Any]]:
    return [json.loads(p.read_text()) for p in sorted((tmp_path / "runs").glob("*/run.json"))]


# --- life cycle: no hang, no orphan, never RUNNING ------------------------------------------


@pytest.mark.slow
def test_a_camera_file_on_a_real_run_is_refused_before_the_run_folder_exists(
    tmp_path: Path,
) -> None:
    """A real run plans the live scene: a recorded frame (here one that does not even exist)
    is a one-line error naming camera.source before anything is written (a dry run's camera
    is the simulated one, whatever camera.source says)."""
    cfg = config(tmp_path, camera={"source": "file", "file": str(tmp_path / "none.pcd")})
    r = uvd("run", "--config", str(cfg), timeout=60)
    assert r.returncode == 2
    one_line_error(r, "camera.source: 'file' is for dry runs")
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_start_up_failure_with_zenoh_on_exits_and_records_fault(tmp_path: Path) -> None:
    """The hang: a start-up error with a Zenoh session open (a real run, no RealSense on
    this machine, no controller at the address): FAULT (exit 3) within seconds, run.json and
    the job record FAULT with the reason."""
    cfg = config(
        tmp_path,
        camera={"source": "realsense"},
        robot={"host": "127.0.0.98", "connect_timeout_s": 2},
        status={
            "enabled": True,
            "zenoh": {"mode": "peer", "multicast_scouting": False, "listen": []},
        },
    )
    t0 = time.monotonic()
    r = uvd("run", "--config", str(cfg), "--quiet", timeout=60)
    assert time.monotonic() - t0 < 30
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    (rec,) = run_records(tmp_path)
    assert rec["outcome"] == "FAULT" and rec["reason"]
    r = uvd("jobs", "--runs-dir", str(tmp_path / "runs"), "--json")
    (job,) = json.loads(r.stdout)
    assert job["outcome"] == "FAULT" and job["ended"] is not None and job["reason"]


@pytest.mark.slow
def test_simulator_that_does_not_start_ends_in_fault_not_a_hang(tmp_path: Path) -> None:
    from drivers.ursim.launch import FREE_HOST_TRIES, next_loopback

    host = "127.0.0.93"
    # the fault port is taken on every address the dry run would try: no simulator can start
    held, cur = [], host
    try:
        for _ in range(FREE_HOST_TRIES):
            s = socket.socket()
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((cur, 30099))
            s.listen()
            held.append(s)
            cur = next_loopback(cur)
        cfg = config(tmp_path, sim={"host": host})
        t0 = time.monotonic()
        r = uvd("run", "--config", str(cfg), "--dry-run", "--quiet", timeout=90)
        assert time.monotonic() - t0 < 60
    finally:
        for s in held:
            s.close()
    assert "ports are held on 16 loopback addresses" in r.stderr, r.stderr
    assert r.returncode in (2, 3), r.stderr
    assert "Traceback" not in r.stderr
    recs = run_records(tmp_path)
    assert all(x["outcome"] in ("FAULT", "ABORTED") for x in recs)
    assert all(x.get("reason") for x in recs)
    assert wait_gone(host) == []


@pytest.mark.slow
@pytest.mark.parametrize("after_s", [0.0, 0.1, 0.5, 1.0, 2.0, 4.0])
def test_sigterm_while_a_dry_run_starts_exits_4_and_leaves_no_simulator(
    tmp_path: Path, after_s: float
) -> None:
    host = f"127.0.0.{80 + int(after_s * 10)}"
    cfg = config(tmp_path, sim={"host": host})
    p = start("run", "--config", str(cfg), "--dry-run", "--quiet")
    handles_sigterm(p.pid)  # counted from uvd's first line (before it, Python is starting)
    time.sleep(after_s)
    p.send_signal(signal.SIGTERM)
    try:
        _, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("uvd run did not exit within 60 s of SIGTERM")
    assert p.returncode == 4, err
    assert "Traceback" not in err
    for rec in run_records(tmp_path):  # nothing written, or a record that says ABORTED
        assert rec["outcome"] == "ABORTED" and "SIGTERM" in rec["reason"]
    assert wait_gone(host) == []
    assert wait_no_children(p.pid) == []


@pytest.mark.slow
def test_ctrl_c_while_a_dry_run_starts_exits_4(tmp_path: Path) -> None:
    host = "127.0.0.79"
    cfg = config(tmp_path, sim={"host": host})
    p = start("run", "--config", str(cfg), "--dry-run", "--quiet")
    handles_sigterm(p.pid)
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 4 and "SIGINT" in err and "Traceback" not in err, err
    assert wait_gone(host) == [] and wait_no_children(p.pid) == []


@pytest.mark.slow
def test_sigkill_of_a_dry_run_takes_its_simulator_and_the_record_is_interrupted(
    tmp_path: Path,
) -> None:
    host = "127.0.0.91"
    cfg = config(tmp_path, sim={"host": host})
    p = start("run", "--config", str(cfg), "--dry-run", "--quiet")
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not simulators(host):
        time.sleep(0.1)
    assert simulators(host), "the dry run's simulator never started"
    time.sleep(0.5)
    p.kill()
    p.wait(10)
    assert wait_gone(host) == [], "the simulator outlived its run (no parent-death signal)"
    assert wait_no_children(p.pid) == [], "a child of the run outlived it"
    r = uvd("jobs", "--runs-dir", str(tmp_path / "runs"), "--json")
    (job,) = json.loads(r.stdout)
    assert job["outcome"] == "INTERRUPTED" and str(p.pid) in job["reason"]
    (rec,) = run_records(tmp_path)
    assert rec["outcome"] == "INTERRUPTED"


# --- validation at the door -----------------------------------------------------------------


def _run_folder(tmp_path: Path, run_json: str, progress: str) -> Path:
    d = tmp_path / "runs" / "r1"
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(yaml.safe_dump({"status": {"enabled": False}}))
    (d / "run.json").write_text(run_json)
    (d / "progress.json").write_text(progress)
    return d


GOOD_RUN = json.dumps(
    {"run_id": "r1", "mode": "dry", "outcome": "FAULT", "started": 1.0, "attempts": 1}
)


@pytest.mark.slow
@pytest.mark.parametrize(
    "run_json, progress, needle",
    [
        ("[1, 2, 3]", "{}", "expected a JSON object"),
        ("{not json", "{}", "not valid JSON"),
        ('{"mode": "dry"}', "{}", "run_id"),
        (GOOD_RUN.replace('"dry"', '"moon"'), "{}", "mode"),
        (GOOD_RUN, '{"done": {"a": 1}}', "done"),
        (GOOD_RUN, '{"done": [-1]}', "done"),
        (GOOD_RUN, '{"last_q": [1, 2]}', "last_q"),
        (GOOD_RUN, "[]", "progress.json"),
    ],
)
def test_resume_with_a_malformed_run_folder_is_one_line_exit_2(
    tmp_path: Path, run_json: str, progress: str, needle: str
) -> None:
    d = _run_folder(tmp_path, run_json, progress)
    r = uvd("run", "--resume", str(d), timeout=60)
    assert r.returncode == 2, r.stderr
    one_line_error(r, needle)


@pytest.mark.slow
def test_perceive_empty_prompt_and_unwritable_out_exit_2_before_any_work(tmp_path: Path) -> None:
    r = uvd("perceive", str(PCD), "--prompt", "", "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    one_line_error(r, "--prompt")
    import resource

    def child_cpu_s() -> float:
        ru = resource.getrusage(resource.RUSAGE_CHILDREN)
        return ru.ru_utime + ru.ru_stime

    c0 = child_cpu_s()
    r = uvd("perceive", str(PCD), "--prompt", "table", "--out", "/proc/uvd-out")
    assert r.returncode == 2
    one_line_error(r, "/proc/uvd-out")
    # before any perception work: the error path takes about 1 s of the child's CPU, a
    # whole perceive of this frame about 6 s (CPU time, which the machine's load does not
    # stretch as it does the wall time)
    assert child_cpu_s() - c0 < 3.5
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = uvd("perceive", str(PCD), "--prompt", "table", "--out", str(blocker / "o"))
    assert r.returncode == 2
    one_line_error(r, "--out")


@pytest.mark.slow
@pytest.mark.parametrize("wait", ["-1", "0", "nan"])
def test_monitor_wait_must_be_positive(wait: str) -> None:
    r = uvd("monitor", "--once", "--wait", wait, timeout=30)
    assert r.returncode == 2
    one_line_error(r, "--wait")


@pytest.mark.slow
def test_plan_with_no_reachable_point_exits_2_and_writes_nothing(tmp_path: Path) -> None:
    csv = tmp_path / "far.csv"
    csv.write_text("x,y,z,nx,ny,nz\n5,5,5,0,0,1\n6,5,5,0,0,1\n")
    r = uvd("plan", "--points", str(csv), "--out", str(tmp_path / "o"))
    assert r.returncode == 2
    one_line_error(r, "none of the 2 points is reachable")
    assert not (tmp_path / "o").exists()


def _sigterm_at_step(out: Path, step: str) -> subprocess.Popen[str]:
    """Start ``uvd -v perceive`` and send SIGTERM when its debug log names ``step``: a point in
    the work that is known, not a guessed sleep (a fast machine finished in under 3 s)."""
    p = subprocess.Popen(
        [sys.executable, "-m", "app", "-v", "perceive", str(PCD), "--prompt", "table"]
        + ["--out", str(out), "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stderr is not None
    seen = []
    for line in p.stderr:
        seen.append(line)
        if f"step {step}" in line:
            p.send_signal(signal.SIGTERM)
            break
    else:
        raise AssertionError(f"no 'step {step}' in the log: {''.join(seen)[-2000:]}")
    p.communicate(timeout=60)
    return p


@pytest.mark.slow
def test_sigterm_while_perceive_loads_models_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "o"
    p = _sigterm_at_step(out, "loading models")
    assert p.returncode != 0
    left = [x.name for x in tmp_path.iterdir() if x.name.startswith(".")]
    assert left == [], left
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.slow
def test_sigterm_while_perceive_writes_leaves_nothing_or_the_whole_folder(tmp_path: Path) -> None:
    out = tmp_path / "o"
    p = _sigterm_at_step(out, "writing outputs")
    left = [x.name for x in tmp_path.iterdir() if x.name.startswith(".")]
    assert left == [], left  # never a staging folder
    if out.exists() and any(out.iterdir()):  # the signal came after the one rename: all of it
        names = {x.name for x in out.iterdir()}
        assert {"summary.json", "overlay.png"} <= names, names
        json.loads((out / "summary.json").read_text())
    else:
        assert p.returncode != 0


# --- in process: the pieces ----------------------------------------------------------------


@pytest.mark.fast
def test_running_record_with_no_live_process_is_marked_interrupted(tmp_path: Path) -> None:
    from app.jobs import INTERRUPTED, JobStore, process_start

    store = JobStore(tmp_path / "jobs.sqlite")
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    (run_dir / "run.json").write_text(json.dumps({"outcome": "RUNNING"}))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    common = dict(config_hash="h", prompt="p", mode="dry", started=1.0, attempts=1)
    store.upsert(run_id="gone", outcome="RUNNING", run_dir=str(run_dir), pid=dead.pid, **common)
    me = os.getpid()
    store.upsert(
        run_id="alive",
        outcome="RUNNING",
        run_dir=str(tmp_path / "x"),
        pid=me,
        pid_start=process_start(me),
        **common,
    )
    store.upsert(  # a pid reused by another process: its start time differs
        run_id="reused",
        outcome="RUNNING",
        run_dir=str(tmp_path / "y"),
        pid=me,
        pid_start=(process_start(me) or 0) + 1,
        **common,
    )
    assert sorted(store.mark_interrupted()) == ["gone", "reused"]
    rows = {r["run_id"]: r for r in store.list()}
    assert rows["gone"]["outcome"] == INTERRUPTED and str(dead.pid) in rows["gone"]["reason"]
    assert rows["alive"]["outcome"] == "RUNNING"
    assert json.loads((run_dir / "run.json").read_text())["outcome"] == INTERRUPTED
    assert store.mark_interrupted() == []


@pytest.mark.fast
def test_an_older_jobs_file_gains_the_new_columns(tmp_path: Path) -> None:
    import sqlite3

    from app.jobs import JobStore

    db = sqlite3.connect(tmp_path / "jobs.sqlite")
    db.execute(
        "create table jobs (run_id text primary key, config_hash text not null, prompt text "
        "not null, mode text not null, started real not null, ended real, outcome text not "
        "null, points_planned integer not null default 0, points_done integer not null "
        "default 0, faults text not null default '[]', run_dir text not null, attempts "
        "integer not null default 1)"
    )
    db.execute(
        "insert into jobs (run_id, config_hash, prompt, mode, started, outcome, run_dir) "
        "values ('old', 'h', 'p', 'dry', 1.0, 'RUNNING', '/nonexistent')"
    )
    db.commit()
    db.close()
    store = JobStore(tmp_path / "jobs.sqlite")
    assert store.mark_interrupted() == ["old"]  # no pid recorded: nobody is running it


@pytest.mark.fast
def test_staging_is_one_rename_and_leftovers_are_cleaned(tmp_path: Path) -> None:
    from app.perceive import OutputDir

    out = tmp_path / "o"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".o.partial-{dead.pid}"
    stale.mkdir()
    (stale / "half.png").write_text("x")
    od = OutputDir(out)
    assert not stale.exists()  # an interrupted stage is removed at the next write
    assert not out.exists()  # nothing in place until the commit
    od.write_json("a.json", {"v": 1})
    od.path("b.txt").write_text("b")
    od.commit()
    assert sorted(x.name for x in out.iterdir()) == ["a.json", "b.txt"]
    assert [x.name for x in tmp_path.iterdir()] == ["o"]
    # a second write replaces ours and keeps what is not ours (a plan/ folder inside)
    (out / "plan").mkdir()
    od = OutputDir(out)
    od.write_json("a.json", {"v": 2})
    od.commit()
    assert sorted(x.name for x in out.iterdir()) == ["a.json", "b.txt", "plan"]
    assert json.loads((out / "a.json").read_text()) == {"v": 2}
    # a write killed between its two renames: the old folder is put back
    old = tmp_path / f".o.old-{dead.pid}"
    out.rename(old)
    OutputDir(out).abort()
    assert out.is_dir() and (out / "plan").is_dir() and not old.exists()


@pytest.mark.fast
def test_staging_refuses_a_file_and_the_working_folder(tmp_path: Path) -> None:
    from app.perceive import OutputDir
    from uvd.errors import ConfigError

    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        OutputDir(f)
    with pytest.raises(ConfigError, match="working or home"):
        OutputDir(Path.cwd())


@pytest.mark.fast
def test_status_bus_is_closed_when_its_block_raises() -> None:
    from app.run_config import StatusConfig
    from app.status import StatusBus

    cfg = StatusConfig.model_validate(
        {"enabled": True, "zenoh": {"mode": "peer", "multicast_scouting": False}}
    )
    with pytest.raises(RuntimeError):
        with StatusBus(cfg, "s", "r") as bus:
            assert bus.enabled
            raise RuntimeError("start-up failed")
    assert not bus.enabled and bus._session is None
    bus.close()  # idempotent


@pytest.mark.fast
@pytest.mark.parametrize(
    "data, needle",
    [
        ([1, 2, 3], "expected a JSON object"),
        ({"mode": "dry"}, "run_id"),
        ({"run_id": "r", "mode": "dry", "outcome": "X", "started": -1, "attempts": 0}, "started"),
    ],
)
def test_run_record_schema(tmp_path: Path, data: Any, needle: str) -> None:
    from app.readback import read_run_record
    from uvd.errors import ConfigError

    p = tmp_path / "run.json"
    p.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=needle) as e:
        read_run_record(p)
    assert "\n" not in str(e.value) and str(p) in str(e.value)


@pytest.mark.fast
def test_progress_schema_rejects_nan_joint_angles(tmp_path: Path) -> None:
    from app.readback import read_progress
    from uvd.errors import ConfigError

    p = tmp_path / "progress.json"
    p.write_text('{"last_q": [NaN, 0, 0, 0, 0, 0]}')
    with pytest.raises(ConfigError, match="last_q"):
        read_progress(p)
    p.write_text('{"done": [0, 2], "unreachable": {"1": "no IK"}, "last_q": null}')
    assert read_progress(p).done == [0, 2]


@pytest.mark.fast
@pytest.mark.parametrize(
    "text, key",
    [
        ("planning: {home_q: [.nan, 0, 0, 0, 0, 0]}", "planning.home_q.0"),
        ("run: {capture: {look_from_m: [0.4, .inf, 1]}}", "run.capture.look_from_m.1"),
    ],
)
def test_config_with_nan_or_infinity_is_one_line(tmp_path: Path, text: str, key: str) -> None:
    from app.config import load_config
    from uvd.errors import ConfigError

    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=f"{key}: must be a finite number"):
        load_config(p)


@pytest.mark.slow
def test_a_busy_worker_thread_does_not_hold_a_finished_run_at_exit() -> None:
    """A plan still computing in a worker when the run was stopped: the process exits about
    STRAY_THREAD_GRACE_S after the run has recorded its outcome, with the run's exit code."""
    code = (
        "import threading, time; from app.cli import _exit_past_stray_threads; "
        "threading.Thread(target=time.sleep, args=(120,)).start(); "
        "_exit_past_stray_threads(4)"
    )
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 4 and time.monotonic() - t0 < 20, r.stderr
