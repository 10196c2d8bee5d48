"""OMPL's search budget is CPU time: a loaded machine does not drop a path an idle one finds."""

from __future__ import annotations

import time

import numpy as np
import pytest

from planning import paths
from planning.config import BoxObstacle, PlanningConfig
from planning.planner import build_arm, build_world
from uvd.errors import PlanningError


class _Starved:
    """A collision world whose every check also waits 1 ms off the CPU (a hundred times the
    check's own CPU time): the search thread of a machine whose other work takes the cores
    (the check itself is the real one)."""

    def __init__(self, world: object) -> None:
        self._w = world
        self.checks = 0

    def in_collision(self, q: np.ndarray) -> bool:
        self.checks += 1
        time.sleep(0.001)
        return bool(self._w.in_collision(q))  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> object:
        return getattr(self._w, name)


def _around_a_box() -> tuple[object, np.ndarray, np.ndarray, float]:
    cfg = PlanningConfig()
    arm = build_arm(cfg)
    home = np.asarray(cfg.home_q, float)
    p = arm.pose(home, "lamp")[:3, 3]
    box = BoxObstacle(name="box", size_m=(0.05, 0.6, 1.2), center_m=tuple(float(v) for v in p))
    world = build_world(arm, PlanningConfig(obstacles=(box,)), None)
    qa, qb = home.copy(), home.copy()
    qa[0] -= 0.9
    qb[0] += 0.9  # the straight swing of the base passes the lamp through the box
    assert not world.segment_free(qa, qb, cfg.check_step_rad)
    return world, qa, qb, cfg.check_step_rad


@pytest.mark.slow  # a few seconds: every check of the search waits 1 ms
def test_a_starved_search_goes_on_until_it_has_had_its_cpu_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    world, qa, qb, step = _around_a_box()
    slow = _Starved(world)
    monkeypatch.setattr(paths, "WALL_CAP", 1000.0)  # the clock's cap out of the way
    t0 = time.monotonic()
    # idle, the search finds it within 0.05 s in 4 of 4 seeds, within 0.01 s in 2 of 4
    path = paths.joint_path(slow, qa, qb, 0.05, step, 0, "test")  # type: ignore[arg-type]
    wall = time.monotonic() - t0
    # more wall time than the budget went by (every check waited), and the path was found
    assert wall > 0.1 and slow.checks > 100
    assert np.allclose(path[0], qa) and np.allclose(path[-1], qb)
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert world.segment_free(a, b, step)  # type: ignore[attr-defined]


@pytest.mark.fast
def test_a_search_stops_at_its_wall_clock_cap(monkeypatch: pytest.MonkeyPatch) -> None:
    world, qa, qb, step = _around_a_box()

    class Stalled(_Starved):
        def in_collision(self, q: np.ndarray) -> bool:
            time.sleep(0.01)
            return True if self.checks > 2 else super().in_collision(q)

    monkeypatch.setattr(paths, "WALL_CAP", 3.0)
    t0 = time.monotonic()
    with pytest.raises(PlanningError, match=r"no collision-free path in 0\.1 s of CPU"):
        paths.joint_path(Stalled(world), qa, qb, 0.1, step, 0, "test")  # type: ignore[arg-type]
    assert time.monotonic() - t0 < 3.0 * 0.1 + 1.0  # the cap, not the CPU budget, ended it
