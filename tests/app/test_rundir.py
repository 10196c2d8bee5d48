"""The run folder's writer thread: order kept, the latest progress wins, a failed write is
raised at the next one, and a stop leaves every queued write on the disk."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from app.rundir import BackgroundWrites, RunDir, RunFolderError


def held(rd: RunDir) -> threading.Event:
    """``rd`` writing through its thread, held by a slow disk until the event is set."""
    rd.start_background()
    assert rd._bg is not None
    gate = threading.Event()
    rd._bg.submit(gate.wait)
    return gate


@pytest.mark.fast
def test_writes_keep_their_order_and_the_latest_progress_wins(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    gate = held(rd)  # the disk is slow: nothing below is written yet
    rd.log("first")
    for i in range(5):
        rd.write_json("progress.json", {"i": i})
    rd.log("second")
    rd.write_json("progress.json", {"i": 99})
    assert not (tmp_path / "progress.json").exists()  # nothing waited in the caller
    gate.set()
    assert rd.stop_background() is None
    assert json.loads((tmp_path / "progress.json").read_text()) == {"i": 99}
    lines = (tmp_path / "log.txt").read_text().splitlines()
    assert [ln.split(" ", 2)[2] for ln in lines] == ["first", "second"]
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind
    # after the stop, writes are direct again
    rd.write_json("progress.json", {"i": 100})
    assert json.loads((tmp_path / "progress.json").read_text()) == {"i": 100}


@pytest.mark.fast
def test_a_value_changed_after_the_call_is_written_as_it_was(tmp_path: Path) -> None:
    rd = RunDir(tmp_path)
    gate = held(rd)
    data = {"done": [1, 2]}
    rd.write_json("views.json", data)
    data["done"].append(3)
    gate.set()
    rd.stop_background()
    assert json.loads((tmp_path / "views.json").read_text()) == {"done": [1, 2]}


@pytest.mark.fast
def test_a_failed_write_is_raised_at_the_next_and_reported_at_the_stop(tmp_path: Path) -> None:
    rd = RunDir(tmp_path / "gone")  # the folder is not there: every write fails
    rd.start_background()
    rd.write_json("progress.json", {"i": 1})  # queued: the caller does not wait for it
    assert rd._bg is not None and rd._bg.flush(5.0)
    with pytest.raises(RunFolderError, match=r"progress\.json.*cannot write the run folder"):
        rd.write_json("progress.json", {"i": 2})
    assert RunFolderError("x").kind == "run-folder"  # the machine's FAULT kind
    rd.log("a fault's log line never raises")
    rd.write_json("progress.json", {"i": 3})  # raised once: the fault path's writes go on
    err = rd.stop_background()
    assert err is not None and "cannot write the run folder" in err and "\n" not in err


@pytest.mark.fast
def test_a_closed_writer_takes_nothing_and_a_slow_flush_says_so() -> None:
    bg = BackgroundWrites()
    gate = threading.Event()
    bg.submit(gate.wait)
    assert bg.flush(0.05) is False  # still writing
    gate.set()
    assert bg.close(5.0) is True
    with pytest.raises(RuntimeError):
        bg.submit(lambda: None)
