"""A stream's trajectory reaches the driver process through a file, not the pipe.

A 60 s trajectory is 1.7 MB; written into the pipe, the tick that starts the stream waits for
the driver process to read every 64 kB of it (a 426 ms EXECUTE tick in a soak, issue 16). The
tick writes the file whole, sends its path, and the driver reads and removes it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from drivers.arm import SPOOL_PREFIX, UrRtdeArm, _put_trajectory, _spool_dir, _take_trajectory
from uvd.errors import DriverError

pytestmark = pytest.mark.fast


def _trajectory(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    t = np.arange(n) * 0.002
    return t, rng.uniform(-3.1, 3.1, (n, 6)), rng.random(n) > 0.4


def test_the_file_carries_the_trajectory_exactly_and_is_removed_once_read(
    tmp_path: Path,
) -> None:
    t, q, lamp = _trajectory(30_000)  # 60 s at 500 Hz
    path = _put_trajectory(str(tmp_path), t, q, lamp)
    assert os.path.getsize(path) > 1_500_000
    t2, q2, lamp2 = _take_trajectory(path)
    assert np.array_equal(t2, t) and np.array_equal(q2, q) and np.array_equal(lamp2, lamp)
    assert lamp2.dtype == bool and q2.shape == (30_000, 6)
    assert not os.path.exists(path)


def test_a_file_that_cannot_be_read_is_an_error_and_is_still_removed(tmp_path: Path) -> None:
    p = tmp_path / "x.npy"
    p.write_bytes(b"not a trajectory")
    with pytest.raises(ValueError):
        _take_trajectory(str(p))
    assert not p.exists()


class _Proc:
    def is_alive(self) -> bool:
        return False

    def join(self, timeout: float | None = None) -> None:
        pass


def test_start_execute_sends_a_path_and_a_killed_driver_leaves_no_file() -> None:
    client, end = mp.Pipe()
    arm = UrRtdeArm("127.0.0.1")
    arm._conn, arm._proc = client, _Proc()  # a connected arm's pipe and driver process
    t, q, lamp = _trajectory(5_000)
    arm.start_execute(t, q, lamp)
    msg = end.recv()
    assert msg[1] == "execute" and isinstance(msg[2], str) and len(msg) == 4
    spool = os.path.dirname(msg[2])
    assert os.path.exists(msg[2])  # the driver reads it; this one never does
    arm.abandon_stream()  # the caller gave up on the driver
    assert not os.path.exists(spool)
    client.close()
    end.close()


def _connected_arm() -> tuple[UrRtdeArm, Any]:
    client, end = mp.Pipe()
    arm = UrRtdeArm("127.0.0.1")
    arm._conn, arm._proc = client, _Proc()
    return arm, end


def test_a_malformed_trajectory_is_a_driver_error_and_nothing_is_sent() -> None:
    arm, end = _connected_arm()
    t, q, lamp = _trajectory(100)
    with pytest.raises(DriverError, match=r"q of \(100, 6\)"):
        arm.start_execute(t, q[:, :5], lamp)
    with pytest.raises(DriverError, match=r"lamp of \(100,\)"):
        arm.start_execute(t, q, lamp[:50])
    assert not end.poll(0.05) and not arm.streaming


def test_a_folder_that_refuses_the_file_falls_back_and_then_is_a_driver_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import drivers.arm as arm_mod

    blocked = tmp_path / "blocked"  # a /dev/shm that refuses (a file where a folder goes)
    blocked.write_text("not a folder")
    ok = tmp_path / "ok"
    ok.mkdir()
    monkeypatch.setattr(arm_mod.tempfile, "tempdir", str(ok))  # the temporary folder
    monkeypatch.setattr(arm_mod, "_spool_bases", lambda: [str(blocked), None])
    arm, end = _connected_arm()
    t, q, lamp = _trajectory(100)
    arm.start_execute(t, q, lamp)  # /dev/shm stand-in refused: the temporary folder
    path = end.recv()[2]
    assert path.startswith(str(ok)) and os.path.exists(path)
    arm.abandon_stream()
    monkeypatch.setattr(arm_mod, "_spool_bases", lambda: [str(blocked)])
    arm2, end2 = _connected_arm()
    with pytest.raises(DriverError, match="could not be written for the driver"):
        arm2.start_execute(t, q, lamp)
    assert not end2.poll(0.05) and not arm2.streaming


def test_folders_of_processes_gone_are_swept_and_live_ones_kept(tmp_path: Path) -> None:
    gone = tmp_path / f"{SPOOL_PREFIX}999999999-abc"  # no such pid
    gone.mkdir()
    (gone / "t.npy").write_bytes(b"x")
    live = tmp_path / f"{SPOOL_PREFIX}{os.getpid()}-def"
    live.mkdir()
    other = tmp_path / "unrelated"
    other.mkdir()
    new = _spool_dir(str(tmp_path))
    assert not gone.exists() and live.exists() and other.exists()
    assert os.path.basename(new).startswith(f"{SPOOL_PREFIX}{os.getpid()}-")
