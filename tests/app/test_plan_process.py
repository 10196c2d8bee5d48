"""The planner's own process (app.plan_process): the same plan as in this process, a child
killed mid-plan is a PlanningError and the next plan gets a new child, the child dies with
its parent, and the machine's PLAN ticks stay short while it plans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from app.config import UvdConfig
from app.plan_process import PlannerProcess, PlanRequest, run_request
from planning.config import BoxObstacle
from planning.planner import build_arm
from uvd.errors import PlanningError

pytestmark = pytest.mark.slow


def request(n_rows: int = 3) -> PlanRequest:
    base = UvdConfig().planning
    table = BoxObstacle(name="table", size_m=(0.6, 1.2, 0.05), center_m=(0.8, 0.0, -0.026))
    cfg = base.model_copy(update={"obstacles": (*base.obstacles, table)})
    xs, ys = np.meshgrid(np.linspace(0.65, 0.95, n_rows), np.linspace(-0.2, 0.2, 6))
    pts = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return PlanRequest(
        pts, nrm, pts, nrm, cfg, build_arm(cfg), np.asarray(cfg.home_q), None, None, 0.07, None
    )


def child_pid(pp: PlannerProcess) -> int:
    """The child's pid once it has started (within 30 s)."""
    deadline = time.monotonic() + 30
    while pp.pid() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    pid = pp.pid()
    assert pid is not None
    return pid


def test_the_child_plans_what_this_process_plans() -> None:
    r = request()
    here = run_request(r)
    pp = PlannerProcess(r.cfg, r.arm)
    try:
        there = pp.result(pp.submit(r))
    finally:
        pp.close()
    assert len(there.waypoints) == len(here.waypoints) > 0
    assert there.trajectory.duration_s == pytest.approx(here.trajectory.duration_s, rel=1e-9)
    np.testing.assert_allclose(there.trajectory.q, here.trajectory.q, atol=1e-9)
    assert [w.index for w in there.waypoints] == [w.index for w in here.waypoints]


def test_a_child_killed_mid_plan_is_a_planning_error_and_the_next_plan_works() -> None:
    r = request(n_rows=8)
    pp = PlannerProcess(r.cfg, r.arm, warm=False)
    try:
        fut = pp.submit(r)
        pid = child_pid(pp)
        time.sleep(1.0)  # inside the plan (imports and the plan take seconds)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(PlanningError, match="planner process died"):
            pp.result(fut)
        again = pp.result(pp.submit(request()))
        assert len(again.waypoints) > 0
        assert pp.pid() not in (None, pid)
    finally:
        pp.close()


def test_close_mid_plan_ends_the_child_and_the_pools_thread() -> None:
    """close() while a plan runs: the child is gone and the pool's manager thread has ended
    when it returns (an exit right after it, a start-up fault's, once met Python 3.11's
    process-pool exit hook waking that thread as it closed its pipe: "Exception ignored ...
    Bad file descriptor")."""
    import threading

    r = request(n_rows=8)
    pp = PlannerProcess(r.cfg, r.arm, warm=False)
    fut = pp.submit(r)
    pid = child_pid(pp)
    pp.close()
    assert not [t for t in threading.enumerate() if "ExecutorManager" in type(t).__name__]
    assert fut.done()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_the_child_dies_with_its_parent() -> None:
    code = textwrap.dedent(
        """
        import sys, time
        from tests.app.test_plan_process import request
        from app.plan_process import PlannerProcess
        r = request()
        pp = PlannerProcess(r.cfg, r.arm)
        while pp.pid() is None:
            time.sleep(0.05)
        print(pp.pid(), flush=True)
        time.sleep(120)
        """
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=os.getcwd()
    )
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        time.sleep(1.0)  # the child's initializer (the parent-death signal) has run
        parent.kill()
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            # a zombie of a dead parent is reaped by init: gone from the table soon
            time.sleep(0.1)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail(f"planner child {child} outlived its parent by 10 s")
    finally:
        if parent.poll() is None:
            parent.kill()
