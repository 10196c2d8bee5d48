"""How a uvd process starts and stops: signals, and children that die with their parent.

- :class:`StopSignals` is installed first thing in ``uvd run``, before any child process,
  session or file exists. During start-up a SIGINT/SIGTERM is recorded and honoured at the
  next step boundary (so a child being started is always known to the cleanup code and
  stopped); a second signal stops at once. Once the state machine runs, a signal asks it to
  abort (ABORTED, lamp off). Either way the run ends with exit code 4.
- :func:`die_with_parent` is called at a child's start (``uvd sim-robot`` started by
  ``uvd run``): Linux delivers SIGTERM to it when its parent dies, whatever the way
  (SIGKILL included), so no simulator outlives the run that started it. The parent names
  itself in ``UVD_PARENT_PID``; a child whose parent is already gone exits at once.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
from collections.abc import Callable
from types import FrameType
from typing import Any

#: Set by a parent for the children it starts; the child dies with that process.
PARENT_ENV = "UVD_PARENT_PID"
_PR_SET_PDEATHSIG = 1


class RunStopped(BaseException):  # noqa: N818  # a stop request, like KeyboardInterrupt
    """SIGINT/SIGTERM during start-up. A BaseException so that no ``except Exception`` in a
    driver swallows it."""

    exit_code = 4


class StopSignals:
    """SIGINT and SIGTERM handlers for one run; :meth:`restore` puts the old ones back."""

    def __init__(self) -> None:
        self.reason: str | None = None
        self.on_stop: Callable[[str], None] | None = None
        self._count = 0
        self._old: dict[int, Any] = {}

    def install(self) -> StopSignals:
        """In the main thread only (Python's rule); elsewhere (a test driving ``run`` from a
        thread) the caller's own handling stays."""
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self._count += 1
        if self.reason is None:
            self.reason = f"stopped by {signal.Signals(signum).name}"
            _exit_after(STOP_DEADLINE_S, self.reason)
        if self.on_stop is not None:
            self.on_stop(self.reason)  # the state machine aborts at its next tick
        elif self._count > 1:
            raise RunStopped(self.reason)  # a second signal during start-up: at once

    def check(self) -> None:
        """At a start-up step boundary: raise :class:`RunStopped` if a stop was asked for."""
        if self.reason is not None and self.on_stop is None:
            raise RunStopped(self.reason)


#: A stop request ends the process within this many seconds, whatever blocks the orderly way
#: out (a safety net: the orderly way takes well under 10 s; the controller's RTDE watchdog
#: stops the program, and with it the lamp, once uvd stops feeding it; children die with uvd)
STOP_DEADLINE_S = 30.0


def _exit_after(seconds: float, reason: str) -> None:
    """Start a daemon timer that ends the process (exit 4) if it is still running then."""
    import threading

    def force() -> None:
        sys.stderr.write(
            f"uvd: {reason}, and the orderly stop did not end within {seconds:.0f} s: exiting\n"
        )
        sys.stderr.flush()
        os._exit(RunStopped.exit_code)

    t = threading.Timer(seconds, force)
    t.daemon = True
    t.start()


_EARLY: StopSignals | None = None


def early_stop() -> StopSignals:
    """The process's stop handlers, installed by the CLI before anything else; ``uvd run``
    takes them over (:func:`current_stop`), other commands restore the defaults."""
    global _EARLY
    if _EARLY is None or not _EARLY._old:  # installed once (``python -m app`` does it first)
        _EARLY = StopSignals().install()
    return _EARLY


def current_stop() -> StopSignals:
    """The handlers the CLI installed, or new ones (``run`` called from Python)."""
    return _EARLY if _EARLY is not None and _EARLY._old else StopSignals().install()


def child_env() -> dict[str, str]:
    """The environment for a child that must die with this process."""
    return {**os.environ, PARENT_ENV: str(os.getpid())}


def die_with_parent() -> None:
    """If started by a uvd parent (``UVD_PARENT_PID``): SIGTERM when the parent dies (Linux
    ``prctl(PR_SET_PDEATHSIG)``); exit now if the parent is already gone."""
    want = os.environ.get(PARENT_ENV)
    if not want or not sys.platform.startswith("linux"):
        return
    try:
        parent = int(want)
    except ValueError:
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the prctl: nobody will signal us
        raise SystemExit(4)
