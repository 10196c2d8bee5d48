"""The ceiling of a scene's coverage when the objects' dose is bounded (issue 15).

How much of a target's free surface can *any* lamp schedule dose to D while every point of
every object stays under ``f`` D? The question is a linear programme, and its answer tells a
user whether a goal is the planner's to reach or the lamp's physics to forbid.

* **Lamp poses**: the lamp-on rule's own set, discretised: disc centres over the target's top
  (outside the objects' footprint) on a ``step_m`` grid, at the standoff and at its
  ``lamp_on_tolerance_m`` either side, facing straight down or tilted by the rule's
  ``lamp_on_angle_deg`` toward each of the four grid directions; a pose whose disc meets an
  object taller than it is left out (the objects' bounding boxes), as is one out of
  ``selection.max_reach_m``. Any schedule is allowed: each pose may be held as long as it
  takes, no path, no speed cap, no time limit.
* **Dose**: :mod:`app.coverage`'s model (the same Lambertian disc and quadrature as the
  figures in coverage.json), one term per (sample, pose) (``disc_dose_matrix``).
* **Programme**: maximise sum_s z_s with 0 <= z_s <= 1, z_s <= (dose at s) / D and
  (dose at every object sample) <= f D, over the dwell times x >= 0. Its optimum over the
  number of samples is an **upper bound** on the share any schedule of these poses can dose
  to D (a sample at D contributes 1 to the sum; one short of it less). The optimum's own
  schedule, evaluated with every term, gives a share that **is** reached (a lower bound).

What the figures are not: a bound over poses off the grid (a finer grid may add a little:
docs/benchmarks.md measures it), or with shadows (not modelled: objects and samples are
lit as if nothing stood between). Terms under ``drop`` of the largest are left out of the
programme's dose rows (the schedule's share is evaluated with all of them).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.coverage import CUTOFF_M, NEAR_M, Surface, disc_nodes, scene_parts, scene_surface

#: a sample share is reported per bound on the objects' dose (x D)
FRACTIONS = (0.1, 0.25, 0.5)


def candidate_poses(
    surface: Surface,
    boxes: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
    standoff_m: float,
    radius_m: float,
    step_m: float,
    tolerance_m: float,
    tilt_deg: float,
    reach: tuple[NDArray[np.float64], float] | None = None,
) -> NDArray[np.float64]:
    """(K, 4, 4) lamp poses (origin the disc's centre, z the direction it emits) that the
    lamp-on rule allows over ``surface`` (module docstring); ``boxes``: the objects' (min,
    max) corners; ``reach``: (origin, radius) the centres must lie within."""
    top = surface.points[surface.d_object_m > 0.0]
    if not len(top):
        return np.zeros((0, 4, 4))
    _, first = np.unique(np.round(top[:, :2] / step_m), axis=0, return_index=True)
    centres = top[np.sort(first)]
    if reach is not None:
        centres = centres[np.linalg.norm(centres - reach[0], axis=1) <= reach[1]]
    t = np.deg2rad(tilt_deg) * 0.999  # inside the rule's bounds, not on them
    dirs = [np.array([0.0, 0.0, -1.0])] + [
        np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), -np.cos(t)])
        for a in np.arange(4) * np.pi / 2
    ]
    out = []
    for dh in (-0.999 * tolerance_m, 0.0, 0.999 * tolerance_m):
        c = centres + np.array([0.0, 0.0, standoff_m + dh])
        ok = np.ones(len(c), bool)
        for lo, hi in boxes:  # the disc's plane below the object's top, the disc over it
            gx = np.maximum(np.maximum(lo[0] - c[:, 0], 0.0), c[:, 0] - hi[0])
            gy = np.maximum(np.maximum(lo[1] - c[:, 1], 0.0), c[:, 1] - hi[1])
            ok &= ~((hi[2] >= c[:, 2] - 0.002) & (gx * gx + gy * gy < radius_m**2))
        for ez in dirs:
            ex = np.cross([0.0, 1.0, 0.0], ez)
            ex /= np.linalg.norm(ex)
            ey = np.cross(ez, ex)
            T = np.tile(np.eye(4), (int(ok.sum()), 1, 1))
            T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = ex, ey, ez, c[ok]
            out.append(T)
    return np.concatenate(out) if out else np.zeros((0, 4, 4))


def dose_matrix(
    points: NDArray[np.float64], normals: NDArray[np.float64], poses: NDArray[np.float64], r: float
) -> NDArray[np.float32]:
    """(N, K) dose terms of each point from each pose (the coverage model's, unscaled)."""
    from app.coverage_kernel import disc_dose_matrix

    if not len(points) or not len(poses):
        return np.zeros((len(points), len(poses)), np.float32)
    T = np.asarray(poses, np.float64)
    return np.asarray(
        disc_dose_matrix(
            np.ascontiguousarray(points, np.float64),
            np.ascontiguousarray(normals, np.float64),
            np.ascontiguousarray(T[:, :3, 3]),
            np.ascontiguousarray(T[:, :3, 0]),
            np.ascontiguousarray(T[:, :3, 1]),
            np.ascontiguousarray(T[:, :3, 2]),
            disc_nodes(r, 10, 12),
            disc_nodes(r, 3, 6),
            CUTOFF_M,
            NEAR_M,
        )
    )


def share_bound(
    G: NDArray[np.float32], A: NDArray[np.float32], f: float, drop: float = 1e-3
) -> dict[str, Any]:
    """The programme (module docstring) for samples' terms ``G`` (S, K) and objects' ``A``
    (O, K), bound ``f``: ``upper_share`` (no schedule of these poses doses more of the
    samples to D), ``schedule_share`` and ``schedule_object_max`` (the optimum's own
    schedule, every term counted, scaled back under ``f`` where the terms the programme
    left out put it over), ``lp_s``."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix, hstack, identity, vstack

    S, K = G.shape
    if S == 0:
        return {"upper_share": None, "schedule_share": None, "schedule_object_max": None}
    g0 = float(G.max())
    if g0 <= 0.0:  # no pose reaches any sample
        return {"upper_share": 0.0, "schedule_share": 0.0, "schedule_object_max": 0.0, "lp_s": 0}
    Gs = csr_matrix(np.where(G >= drop * g0, G / g0, 0.0))
    # the objects' rows: terms far under the largest only loosen their constraints
    As = csr_matrix(np.where(A >= 1e-4 * g0, A / g0, 0.0))
    n_obj = As.shape[0]
    a_ub = vstack([hstack([-Gs, identity(S)]), hstack([As, csr_matrix((n_obj, S))])]).tocsr()
    b_ub = np.concatenate([np.zeros(S), np.full(n_obj, f)])
    cost = np.concatenate([np.zeros(K), -np.ones(S)])
    t0 = time.perf_counter()
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(0, None)] * K + [(0, 1)] * S, method="highs")
    lp_s = time.perf_counter() - t0
    if res.status != 0:
        raise RuntimeError(f"the coverage bound's programme: {res.message}")
    x = np.asarray(res.x[:K]) / g0
    spill = A.astype(np.float64) @ x if len(A) else np.zeros(1)
    # the terms left out of the objects' rows and the solver's tolerance: scaled back under
    # the bound, so the schedule reported keeps it
    x *= min(1.0, f / max(float(spill.max()), 1e-30))
    spill = A.astype(np.float64) @ x if len(A) else np.zeros(1)
    dose = G.astype(np.float64) @ x
    return {
        "upper_share": round(float(-res.fun) / S, 4),
        "schedule_share": round(float(np.mean(dose >= 1.0 - 1e-6)), 4),
        "schedule_object_max": round(float(spill.max()), 4),
        "lp_s": round(lp_s, 1),
    }


def scene_bound(
    cfg: Any,
    scene: list[Any],
    fractions: tuple[float, ...] = FRACTIONS,
    step_m: float = 0.02,
    max_samples: int = 2500,
) -> dict[str, Any]:
    """The ceiling (module docstring) over ``scene``'s true free surface (the reachable
    part), for each bound in ``fractions``. More than ``max_samples`` free samples are
    thinned evenly (the figures are then over the thinned set: ``samples``)."""
    pl, sc = cfg.planning, cfg.selection
    surf, objs = scene_surface(scene, cfg.report.free_margin_m)
    origin = np.asarray(sc.reach_origin_m, np.float64)
    boxes = [(o.vertices.min(axis=0), o.vertices.max(axis=0)) for o in scene_parts(scene)[1]]
    r = pl.lamp_diameter_m / 2
    t0 = time.perf_counter()
    poses = candidate_poses(
        surf,
        boxes,
        pl.standoff_m,
        r,
        step_m,
        pl.lamp_on_tolerance_m,
        pl.lamp_on_angle_deg,
        (origin, sc.max_reach_m),
    )
    keep = surf.free & (np.linalg.norm(surf.points - origin, axis=1) <= sc.max_reach_m)
    idx = np.flatnonzero(keep)
    if len(idx) > max_samples:
        idx = idx[:: int(np.ceil(len(idx) / max_samples))]
    G = dose_matrix(surf.points[idx], surf.normals[idx], poses, r)
    if objs:
        A = dose_matrix(
            np.vstack([o.points for o in objs]), np.vstack([o.normals for o in objs]), poses, r
        )
    else:
        A = np.zeros((0, len(poses)), np.float32)
    matrix_s = time.perf_counter() - t0
    return {
        "samples": int(len(idx)),
        "free_samples": int(keep.sum()),
        "object_samples": int(len(A)),
        "poses": int(len(poses)),
        "grid_m": step_m,
        "matrix_s": round(matrix_s, 1),
        "bounds": [{"object_max_fraction": f, **share_bound(G, A, f)} for f in fractions],
    }


def bench_bound(config: str | None = None) -> dict[str, Any]:
    """``uvd bench coverage-bound``: for the scene of ``config`` (default: config/kiosk.yaml),
    one view, side by side in one run: the plan as shipped, the plan with its own spill bound
    (``planning.dose.object_max_fraction`` 0.1, lamp-off intervals), and the ceiling of
    :func:`scene_bound` at each bound of :data:`FRACTIONS` (upper bound, and the share the
    programme's own schedule reaches)."""
    from app.config import PROJECT_HOME, load_config
    from app.coverage import scene_case, simulated_scene

    path = config or str(PROJECT_HOME / "config" / "kiosk.yaml")
    cfg = load_config(path)
    plans = []
    for name, f in (("shipped", None), ("spill bound 0.1", 0.1)):
        c = cfg
        if f is not None:
            dose = cfg.planning.dose.model_copy(
                update={"object_max_fraction": f, "lamp_off_intervals": True}
            )
            c = cfg.model_copy(update={"planning": cfg.planning.model_copy(update={"dose": dose})})
        cov = scene_case(c, 1)
        plans.append(
            {
                "plan": name,
                "dosed_share": cov["dosed_share"],
                "reachable_dosed_share": cov.get("reachable_dosed_share"),
                "object_max_fraction": cov["object_max_fraction"],
                "lamp_on_s": cov["lamp_on_s"],
            }
        )
    bound = scene_bound(cfg, simulated_scene(cfg))
    return {"config": path, "plans": plans, **bound}


def print_bound(res: dict[str, Any]) -> None:
    """``uvd bench coverage-bound``'s two tables."""
    from rich.console import Console
    from rich.table import Table

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    t = Table(title=f"plans of {Path(res['config']).name} (one view, the scene's true surface)")
    for col in ("plan", "free top at >= D", "objects max (x D)", "lamp on (s)"):
        t.add_column(col)
    for p in res["plans"]:
        t.add_row(
            p["plan"],
            pct(p["dosed_share"]),
            f"{p['object_max_fraction']:.2f}",
            f"{p['lamp_on_s']:.1f}",
        )
    b = Table(
        title=(
            f"the ceiling: any schedule of {res['poses']} lamp poses ({res['grid_m'] * 1000:.0f} mm"
            f" grid), {res['samples']} free samples, {res['object_samples']} object samples"
        )
    )
    for col in (
        "objects <= (x D)",
        "no schedule doses more than",
        "the programme's schedule doses",
        "its objects max (x D)",
        "LP (s)",
    ):
        b.add_column(col)
    for r in res["bounds"]:
        b.add_row(
            f"{r['object_max_fraction']:.2f}",
            pct(r["upper_share"]),
            pct(r["schedule_share"]),
            "-" if r["schedule_object_max"] is None else f"{r['schedule_object_max']:.3f}",
            str(r.get("lp_s", "-")),
        )
    con = Console(width=140)
    con.print(t)
    con.print(b)
