"""Real-time scheduling for the processes that run 500 Hz loops."""

from __future__ import annotations

import os


def realtime_priority(priority: int) -> bool:
    """SCHED_FIFO for this process's threads (as a real controller's are), when allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, AttributeError, OSError):
        return False
