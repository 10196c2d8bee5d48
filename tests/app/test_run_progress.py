"""Issue 17: ``uvd run`` shows its stage and the time in it on stderr when stderr is a
terminal, and nothing when it is not (a log file, a pipe) or with --quiet."""

from __future__ import annotations

import io
import sys
import time
from types import SimpleNamespace

import pytest

from app.machine import State
from app.run_cmd import LiveStatus, stage_line

pytestmark = pytest.mark.fast


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _machine(state: State, entered: float, done: float = 0.0, total: int = 0) -> object:
    return SimpleNamespace(
        state=state, entered=entered, progress=lambda: done, points_total=lambda: total
    )


def test_the_stage_line_names_the_state_and_its_time() -> None:
    m = _machine(State.PLAN, entered=100.0)
    assert stage_line(m, 112.4) == "PLAN 12 s"  # type: ignore[arg-type]
    m = _machine(State.EXECUTE, entered=0.0, done=0.25, total=44)
    assert stage_line(m, 61.0) == "EXECUTE 61 s, 25% of 44 points"  # type: ignore[arg-type]


def test_a_terminal_sees_the_stage_live(monkeypatch: pytest.MonkeyPatch) -> None:
    err, out = _Tty(), io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(sys, "stdout", out)
    with LiveStatus(quiet=False) as live:
        live.show("PERCEIVE 3 s")
        time.sleep(0.6)  # the line is redrawn 4 times a second
        print("a log line")  # stdout is not a terminal: it stays on stdout
    assert "PERCEIVE 3 s" in err.getvalue()
    assert out.getvalue() == "a log line\n"


@pytest.mark.parametrize("tty, quiet", [(False, False), (True, True)])
def test_no_terminal_or_quiet_shows_nothing(
    monkeypatch: pytest.MonkeyPatch, tty: bool, quiet: bool
) -> None:
    err = _Tty() if tty else io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with LiveStatus(quiet=quiet) as live:
        live.show("PLAN 1 s")
        time.sleep(0.3)
    assert err.getvalue() == ""
