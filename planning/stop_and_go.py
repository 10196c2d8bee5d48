"""The stop-and-go baseline with the dose model: what a user would run without uvd's sweep.

The same waypoints in the same order as a plan, the same joint limits and the same
transitions (approach, retreat, travel, home); within a stroke the arm hops from waypoint to
waypoint rest-to-rest with the lamp off (a Ruckig move along the joint segment), and at each
waypoint the lamp rests, on, at the waypoint's standoff. The dose is the same model as the
plan's (:func:`planning.dose.dose_map_compiled`: the disc lamp's closed form, contributions
within ``CUTOFF_M``) on the same samples: those of the plan's dose map that the plan doses.

Two ways to set the rests:

* :func:`stop_and_go_lp`: each waypoint's dwell from a linear programme, the same kind of
  optimisation as the sweep's (``planning.dose_lp``): minimise the total dwell sum(t_k)
  under U t >= D, t >= 0, with U (samples x waypoints) the dose per second of rest at each
  waypoint; HiGHS through scipy. The fair baseline.
* :func:`stop_and_go_uniform`: one dwell for every waypoint, the shortest that doses the
  same samples (set by the worst one): what a user would set by hand.

* :func:`stop_and_go_speed_cap`: without the dose model, a rest per point as long as the
  sweep spends on it (equal mean exposure, not an even dose).

All give every waypoint its hop, even one whose dwell is 0 (the arm stops there anyway:
the hops are those of the uniform baseline, so the two differ only in their rests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from uvd.errors import PlanningError

if TYPE_CHECKING:
    from planning.config import PlanningConfig
    from planning.dose import LampModel
    from planning.planner import Plan


@dataclass(frozen=True)
class StopAndGo:
    """A stop-and-go schedule and its duration.

    Attributes:
        method: 'lp' (a dwell per waypoint from the programme) or 'uniform' (one dwell).
        dwell_s: (K,) the lamp's rest at each waypoint, in the plan's order [s].
        hops_s: the rest-to-rest moves between the waypoints of each stroke, lamp off [s].
        transition_s: the plan's time outside strokes, the same pieces [s].
        samples: surface samples dosed to the required dose (the plan's dosed samples).
        samples_left_out: of the plan's dosed samples, those no waypoint's lamp reaches
            at rest (no dwell can dose them; not counted in ``samples``).
        solve_ms: matrix and solve [ms].
    """

    method: str
    dwell_s: NDArray[np.float64]
    hops_s: float
    transition_s: float
    samples: int
    samples_left_out: int
    solve_ms: float

    @property
    def lamp_on_s(self) -> float:
        """Total lamp time: the sum of the dwells [s]."""
        return float(self.dwell_s.sum())

    @property
    def duration_s(self) -> float:
        """Hops, dwells and transitions [s]."""
        return self.hops_s + self.lamp_on_s + self.transition_s

    def summary(self) -> dict[str, float | int | str]:
        d = self.dwell_s
        return {
            "method": self.method,
            "duration_s": round(self.duration_s, 1),
            "lamp_on_s": round(self.lamp_on_s, 1),
            "hops_s": round(self.hops_s, 1),
            "transition_s": round(self.transition_s, 1),
            "dwell_s_mean": round(float(d.mean()), 3) if len(d) else 0.0,
            "dwell_s_max": round(float(d.max()), 3) if len(d) else 0.0,
            "dwell_s_min": round(float(d.min()), 3) if len(d) else 0.0,
            "waypoints_without_dwell": int((d <= 1e-9).sum()),
            "samples": self.samples,
            "samples_left_out": self.samples_left_out,
            "solve_ms": round(self.solve_ms, 1),
        }


def lamp_of(cfg: PlanningConfig) -> LampModel:
    """The plan's lamp model, from the configuration's lamp and dose sections."""
    from planning.dose import LampModel

    dc = cfg.dose
    return LampModel.from_reference(
        cfg.lamp_diameter_m, dc.irradiance_mW_cm2, dc.reference_distance_m
    )


def rest_poses(p: Plan) -> NDArray[np.float64]:
    """(K, 4, 4) lamp poses at the plan's waypoints (at their standoff), in its order."""
    return p.arm.poses(np.array([w.q for w in p.waypoints]), "lamp")


def dosed_samples(p: Plan, cfg: PlanningConfig) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The samples (N, 3) and their normals (N, 3) that the plan doses to the required dose
    (of those its cleaning points stand for): what the baseline must dose too."""
    if p.dose is None or not p.waypoints:
        raise PlanningError(
            "the stop-and-go baseline needs a plan made with the dose model (dose.enabled)"
        )
    d = p.dose
    ok = d.reachable & (d.dose >= cfg.dose.required_mJ_cm2 * (1 - 1e-9))
    return d.samples[ok], d.normals[ok]


def unit_dose(
    lamp: LampModel,
    poses: NDArray[np.float64],
    samples: NDArray[np.float64],
    normals: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N, K) mJ/cm^2 at each sample per second of rest at each pose: column k is the dose
    map of pose k alone (:func:`planning.dose.dose_map_compiled`, dt = 1 s), so U t is the
    dose map of rests t, the same numbers."""
    from planning.dose import dose_map_compiled

    u = np.zeros((len(samples), len(poses)))
    for k in range(len(poses)):
        u[:, k] = dose_map_compiled(lamp, poses[k : k + 1], 1.0, samples, normals)
    return u


def hops_s(p: Plan, cfg: PlanningConfig) -> float:
    """The rest-to-rest moves (Ruckig, lamp off) between consecutive waypoints of each
    stroke, with the plan's joint limits [s]."""
    from planning.timing import move_piece

    arm = p.arm
    vel, acc = arm.max_vel * cfg.velocity_scale, arm.max_acc * cfg.acceleration_scale
    total = 0.0
    for stroke in p.strokes:
        ws = [p.waypoints[k] for k in stroke]
        for a, b in zip(ws[:-1], ws[1:], strict=True):
            total += move_piece(a.q, b.q, vel, acc, cfg.max_jerk_rad_s3, "stop-and-go").duration
    return total


def _matrix(p: Plan, cfg: PlanningConfig) -> tuple[NDArray[np.float64], int, float]:
    """U over the dosed samples some waypoint reaches; how many none reaches; its time."""
    t0 = time.perf_counter()
    pts, nrm = dosed_samples(p, cfg)
    u = unit_dose(lamp_of(cfg), rest_poses(p), pts, nrm)
    reached = u.max(axis=1) > 0 if len(u) else np.zeros(0, bool)
    if not reached.any():
        raise PlanningError("stop-and-go: no dosed sample is under any waypoint's lamp")
    return u[reached], int((~reached).sum()), (time.perf_counter() - t0) * 1e3


def _dose_floor(u: NDArray[np.float64], t: NDArray[np.float64], required: float) -> float:
    """The factor that lifts the least-dosed sample of U t to ``required`` (>= 1)."""
    low = float((u @ t).min())
    return max(1.0, required / low) if low > 0 else np.inf


def stop_and_go_lp(p: Plan, cfg: PlanningConfig) -> StopAndGo:
    """Each waypoint's dwell from the linear programme min sum(t) s.t. U t >= D, t >= 0.

    The solution is scaled up by the solver's feasibility tolerance where it left a sample a
    hair short, so every sample gets at least D by the dose map (tested)."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix

    u, left_out, matrix_ms = _matrix(p, cfg)
    t0 = time.perf_counter()
    required = cfg.dose.required_mJ_cm2
    k = u.shape[1]
    res = linprog(
        np.ones(k),
        A_ub=-csr_matrix(u),
        b_ub=-np.full(len(u), required),
        bounds=(0.0, None),
        method="highs",
    )
    if res.status != 0 or res.x is None:
        raise PlanningError(f"stop-and-go: the dwell programme failed ({res.message})")
    t = np.maximum(np.asarray(res.x, np.float64), 0.0)
    t *= _dose_floor(u, t, required)
    return StopAndGo(
        "lp",
        t,
        hops_s(p, cfg),
        p.transition_s,
        len(u),
        left_out,
        matrix_ms + (time.perf_counter() - t0) * 1e3,
    )


def stop_and_go_uniform(p: Plan, cfg: PlanningConfig) -> StopAndGo:
    """One dwell for every waypoint: the shortest that doses every sample
    :func:`stop_and_go_lp` doses (D over the least per-second dose of any of them)."""
    u, left_out, matrix_ms = _matrix(p, cfg)
    dwell = cfg.dose.required_mJ_cm2 / float(u.sum(axis=1).min())
    t = np.full(u.shape[1], dwell)
    t *= _dose_floor(u, t, cfg.dose.required_mJ_cm2)  # rounding: never a hair short
    return StopAndGo("uniform", t, hops_s(p, cfg), p.transition_s, len(u), left_out, matrix_ms)


def stop_and_go_speed_cap(p: Plan, cfg: PlanningConfig) -> float:
    """The baseline without the dose model [s]: the same hops and transitions, and at each
    waypoint a rest of ``spacing / max_lamp_speed`` (the time the continuous sweep spends per
    point, so both deliver the same mean exposure per point; it does not dose evenly)."""
    from planning.timing import move_piece

    arm = p.arm
    vel, acc = arm.max_vel * cfg.velocity_scale, arm.max_acc * cfg.acceleration_scale
    total = 0.0
    for stroke in p.strokes:
        ws = [p.waypoints[k] for k in stroke]
        for a, b in zip(ws[:-1], ws[1:], strict=True):
            hop = move_piece(a.q, b.q, vel, acc, cfg.max_jerk_rad_s3, "stop-and-go")
            step = float(np.linalg.norm(b.target.position - a.target.position))
            total += hop.duration + step / cfg.max_lamp_speed_m_s
    return total + p.transition_s
