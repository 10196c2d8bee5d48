"""Coverage against the true surface: what a row of UV dosimeter cards would show after a run.

The planner's own ``covered_fraction`` is measured over the samples its cleaning points stand
for; this module measures over the **free surface** of the target instead, independently of
the planner:

* **Ground truth** (dry runs and ``uvd bench coverage``): from the simulated scene's meshes.
  The target's top is found by casting rays straight down on a 2.5 mm grid at the target's
  parts alone (upward-facing hits: normal z > 0.5); the objects' footprint by casting the same
  rays at the objects alone, counting hits above the top. The free surface is the top minus
  the footprint dilated by ``report.free_margin_m``. Distances from the objects and from the
  surface's edges are exact Euclidean distance transforms of the grid.
* **Perceived surface** (real runs): the target cloud thinned to the dose samples' spacing,
  free where farther than the margin from every object point, the edges those of the cloud's
  own grid footprint.
* **Dose model**: the lamp's Lambertian disc integrated numerically in numpy (a midpoint rule
  over equal-area rings and sectors, 10 x 12 nodes; 3 x 6 past 0.15 m, where the
  integrand is smooth), over the lamp-on samples of the trajectory every ``TIME_STEP_S``,
  with the true normals of the surface and of the objects' faces. It shares nothing with the
  planner's closed-form irradiance or its quadrature but the lamp's radiance (from the
  datasheet figure) and the cell grid that finds the poses near a point; a test checks the
  two agree. The loop is compiled (numba, :mod:`app.coverage_kernel`); the same sum in numpy
  (:func:`disc_dose_numpy`) is its reference in the tests. Shadows are not modelled: a
  point an object hides from part of the disc is counted as lit by all of it (the figures
  near tall objects are an upper bound; the objects' own dose is too).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

#: the ray grid that finds the top, the footprint and the edges (m)
GRID_M = 0.0025
#: the dose samples on the free surface: every n-th grid cell each way (10 mm)
SAMPLE_EVERY = 4
#: trajectory samples of the dose model (s); the planner's map uses its own 0.04 s
TIME_STEP_S = 0.02
#: pose-to-point distances (disc centre to point) past which contributions are left out, and
#: past which the coarse node set is used (m)
CUTOFF_M, NEAR_M = 0.3, 0.15
#: distance bands (m) of the table: from the objects, and from the edges (more than 70 mm from
#: any object)
OBJECT_BANDS = ((0.0, 0.04), (0.04, 0.07), (0.07, 0.1), (0.1, np.inf))
EDGE_BANDS = ((0.0, 0.035), (0.035, 0.07), (0.07, np.inf))
EDGE_FAR_FROM_OBJECTS_M = 0.07


@dataclass(frozen=True)
class Surface:
    """Samples of the target's top. points, normals (N, 3); free (N,) bool; d_object_m,
    d_edge_m (N,) metres; area_m2 the area each sample stands for; source 'scene' or
    'perceived'."""

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    free: NDArray[np.bool_]
    d_object_m: NDArray[np.float64]
    d_edge_m: NDArray[np.float64]
    area_m2: float
    source: str


@dataclass(frozen=True)
class ObjectSamples:
    """Points on one object's faces (M, 3) with their outward unit normals."""

    name: str
    points: NDArray[np.float64]
    normals: NDArray[np.float64]


# ----------------------------------------------------------------------------- geometry
def _raycast_down(
    meshes: list[Any], xs: NDArray[np.float64], ys: NDArray[np.float64], z0: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(H, W) hit heights (nan: none) and normal z of rays cast down from ``z0``."""
    import open3d as o3d

    cpu = o3d.core.Device("CPU:0")  # (the dtypes and device Tensor would infer)
    rs = o3d.t.geometry.RaycastingScene()
    for v, t in meshes:
        rs.add_triangles(
            o3d.core.Tensor(np.asarray(v, np.float32), o3d.core.float32, cpu),
            o3d.core.Tensor(np.asarray(t, np.uint32), o3d.core.uint32, cpu),
        )
    gx, gy = np.meshgrid(xs, ys)
    rays = np.zeros((*gx.shape, 6), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2], rays[..., 5] = gx, gy, z0, -1.0
    hit = rs.cast_rays(o3d.core.Tensor(rays, o3d.core.float32, cpu))
    t = hit["t_hit"].numpy().astype(np.float64)
    nz = hit["primitive_normals"].numpy()[..., 2].astype(np.float64)
    z = np.where(np.isfinite(t), z0 - t, np.nan)
    return z, nz


def scene_parts(scene: list[Any]) -> tuple[list[Any], list[Any]]:
    """The scene's target parts (label 1) and its objects (every other label but context 9
    and background 0); ``scene``: the simulated camera's SceneObjects."""
    from drivers.meshes import TARGET
    from drivers.sim_scenes import CONTEXT

    return (
        [o for o in scene if o.label == TARGET],
        [o for o in scene if o.label not in (TARGET, CONTEXT, 0)],
    )


def scene_surface(scene: list[Any], free_margin_m: float) -> tuple[Surface, list[ObjectSamples]]:
    """The true top of the scene's target parts and the objects on it (:func:`scene_parts`)."""
    target, objects = scene_parts(scene)
    if not target:
        raise ValueError("the scene has no target part")
    v = np.vstack([o.vertices for o in target])
    lo, hi = v.min(axis=0) - 2 * GRID_M, v.max(axis=0) + 2 * GRID_M
    xs = np.arange(lo[0], hi[0] + GRID_M, GRID_M)
    ys = np.arange(lo[1], hi[1] + GRID_M, GRID_M)
    z0 = float(max(hi[2], *(o.vertices[:, 2].max() for o in objects), hi[2]) + 1.0)
    zt, nz = _raycast_down([(o.vertices, o.triangles) for o in target], xs, ys, z0)
    top = np.isfinite(zt) & (nz > 0.5)
    if objects:
        zo, _ = _raycast_down([(o.vertices, o.triangles) for o in objects], xs, ys, z0)
        # an object over the top, or beyond it (hanging over an edge)
        foot = np.isfinite(zo) & (~np.isfinite(zt) | (zo > np.nan_to_num(zt, nan=-np.inf) + 1e-4))
    else:
        foot = np.zeros_like(top)
    d_obj = distance_transform_edt(~foot) * GRID_M if foot.any() else np.full(top.shape, np.inf)
    d_edge = distance_transform_edt(top) * GRID_M  # to the nearest cell off the top
    free = top & (d_obj > free_margin_m)
    # the dose samples: every SAMPLE_EVERY-th cell of the top, offset to the cells' middle
    s = SAMPLE_EVERY
    sub = np.zeros_like(top)
    sub[s // 2 :: s, s // 2 :: s] = True
    keep = top & sub
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx[keep], gy[keep], zt[keep]], axis=1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    surf = Surface(
        pts,
        nrm,
        free[keep],
        d_obj[keep],
        d_edge[keep],
        # the top's area (its grid cells) shared by its samples
        float(top.sum()) * GRID_M**2 / max(1, int(keep.sum())),
        "scene",
    )
    return surf, [_object_samples(o) for o in objects]


def _object_samples(o: Any, per_m2: float = 20000.0, cap: int = 1500) -> ObjectSamples:
    """Points spread over the object's faces by area (seeded: the same each run)."""
    v, t = np.asarray(o.vertices, np.float64), np.asarray(o.triangles, np.int64)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    cr = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    ok = area > 1e-12
    a, b, c, cr, area = a[ok], b[ok], c[ok], cr[ok], area[ok]
    n = int(min(cap, max(50, round(area.sum() * per_m2))))
    rng = np.random.default_rng(0)
    tri = rng.choice(len(area), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s1 = np.sqrt(r1)
    p = (1 - s1)[:, None] * a[tri] + (s1 * (1 - r2))[:, None] * b[tri] + (s1 * r2)[:, None] * c[tri]
    nrm = cr[tri] / np.linalg.norm(cr[tri], axis=1, keepdims=True)
    return ObjectSamples(o.name, p, nrm)


def perceived_surface(
    target: NDArray[np.float64],
    normals_at: tuple[NDArray[np.float64], NDArray[np.float64]],
    objects: NDArray[np.float64],
    free_margin_m: float,
    spacing_m: float = 0.01,
) -> tuple[Surface, list[ObjectSamples]]:
    """The same figures over the perceived target cloud (real runs): samples one per
    ``spacing_m`` voxel, each with the normal of its nearest cleaning point (``normals_at``:
    points, normals); edges: the edges of the samples' own footprint on their grid; the
    objects: the object points, facing up (their faces' normals are not known)."""
    from selection.voxels import voxel_nearest_to_centroid

    c = np.asarray(target, np.float64)
    c = c[np.isfinite(c).all(axis=1)]
    if not len(c) or not len(normals_at[0]):
        z3 = np.zeros((0, 3))
        zf = np.zeros(0)
        return Surface(
            z3, z3.copy(), np.zeros(0, bool), zf, zf.copy(), spacing_m**2, "perceived"
        ), []
    s = c[voxel_nearest_to_centroid(c, spacing_m)]
    _, j = cKDTree(normals_at[0]).query(s)
    n = np.asarray(normals_at[1], np.float64)[j]
    if len(objects):
        d_obj, _ = cKDTree(objects).query(s)
    else:
        d_obj = np.full(len(s), np.inf)
    # edges: the samples' xy grid; cells with a sample are the surface
    ij = np.floor((s[:, :2] - s[:, :2].min(axis=0)) / spacing_m).astype(np.int64) + 1
    grid = np.zeros(tuple(ij.max(axis=0) + 2), bool)
    grid[ij[:, 0], ij[:, 1]] = True
    d_edge = (distance_transform_edt(grid) * spacing_m)[ij[:, 0], ij[:, 1]]
    obj = (
        [ObjectSamples("objects", np.asarray(objects), np.tile([0.0, 0.0, 1.0], (len(objects), 1)))]
        if len(objects)
        else []
    )
    return Surface(s, n, d_obj > free_margin_m, d_obj, d_edge, spacing_m**2, "perceived"), obj


# ----------------------------------------------------------------------------- dose model
def disc_nodes(radius_m: float, rings: int, sectors: int) -> NDArray[np.float64]:
    """(rings x sectors, 3): x, y on the disc and the area each node stands for: a midpoint
    rule over equal-area rings, each ring's sectors turned by half a sector from the last."""
    k = np.arange(rings)
    r = radius_m * np.sqrt((k + 0.5) / rings)
    th = 2 * np.pi * (np.arange(sectors)[None, :] + 0.5 * (k[:, None] % 2)) / sectors
    x = (r[:, None] * np.cos(th)).ravel()
    y = (r[:, None] * np.sin(th)).ravel()
    w = np.full(x.size, np.pi * radius_m**2 / x.size)
    return np.stack([x, y, w], axis=1)


def disc_dose(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    poses: NDArray[np.float64],
    radius_m: float,
    radiance: float,
    seconds_per_pose: float,
) -> NDArray[np.float64]:
    """Dose (mJ/cm^2) at each point (N, 3) with unit normal (N, 3) from a Lambertian disc of
    ``radius_m`` and ``radiance`` (mW/cm^2/sr) held ``seconds_per_pose`` at each pose (K, 4, 4:
    origin the disc's centre, z the direction it emits): the sum of :func:`disc_dose_numpy`
    by a compiled loop (each point visits the poses of the 27 cells of ``CUTOFF_M`` around
    it, points in parallel)."""
    p = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    n = np.ascontiguousarray(normals, np.float64).reshape(-1, 3)
    if not len(p) or not len(poses):
        return np.zeros(len(p))
    from app.coverage_kernel import disc_dose_sums

    T = np.asarray(poses, np.float64)
    out = disc_dose_sums(
        p,
        n,
        np.ascontiguousarray(T[:, :3, 3]),
        np.ascontiguousarray(T[:, :3, 0]),
        np.ascontiguousarray(T[:, :3, 1]),
        np.ascontiguousarray(T[:, :3, 2]),
        disc_nodes(radius_m, 10, 12),
        disc_nodes(radius_m, 3, 6),
        CUTOFF_M,
        NEAR_M,
    )
    return np.asarray(out * radiance * seconds_per_pose, np.float64)


def disc_dose_numpy(
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    poses: NDArray[np.float64],
    radius_m: float,
    radiance: float,
    seconds_per_pose: float,
) -> NDArray[np.float64]:
    """:func:`disc_dose` in numpy (pairs from a k-d tree, the nodes summed per chunk): the
    compiled loop's reference."""
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    out = np.zeros(len(p))
    if not len(p) or not len(poses):
        return out
    near_nodes = disc_nodes(radius_m, 10, 12)
    far_nodes = disc_nodes(radius_m, 3, 6)
    centres = poses[:, :3, 3]
    tree = cKDTree(p)
    for k0 in range(0, len(poses), 64):
        ks = range(k0, min(k0 + 64, len(poses)))
        lists = tree.query_ball_point(centres[k0 : ks.stop], CUTOFF_M)
        ki = np.concatenate([np.full(len(lst), k, np.int64) for k, lst in zip(ks, lists)])
        pi = np.concatenate([np.asarray(lst, np.int64) for lst in lists])
        if not len(pi):
            continue
        dist = np.linalg.norm(p[pi] - centres[ki], axis=1)
        for sel, nodes in ((dist <= NEAR_M, near_nodes), (dist > NEAR_M, far_nodes)):
            if sel.any():
                e = _pairs(p[pi[sel]], n[pi[sel]], poses[ki[sel]], nodes)
                out += np.bincount(pi[sel], e, minlength=len(p))
    return out * radiance * seconds_per_pose


def _pairs(
    p: NDArray[np.float64],
    n: NDArray[np.float64],
    T: NDArray[np.float64],
    nodes: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Sum over the disc nodes of cos(emission) cos(incidence) / d^2 dA, per (point, pose)."""
    res = np.empty(len(p))
    step = max(1, 400_000 // len(nodes))
    for a in range(0, len(p), step):
        b = min(a + step, len(p))
        ex, ey, ez, c = T[a:b, :3, 0], T[a:b, :3, 1], T[a:b, :3, 2], T[a:b, :3, 3]
        q = (
            c[:, None, :]
            + nodes[None, :, 0, None] * ex[:, None, :]
            + nodes[None, :, 1, None] * ey[:, None, :]
        )
        w = p[a:b, None, :] - q  # node -> point
        d2 = (w * w).sum(axis=2)
        cs = (w * ez[:, None, :]).sum(axis=2)  # |w| cos(emission)
        cr = -(w * n[a:b, None, :]).sum(axis=2)  # |w| cos(incidence)
        f = np.clip(cs, 0, None) * np.clip(cr, 0, None) / (d2 * d2)
        res[a:b] = f @ nodes[:, 2]
    return res


def lamp_poses(plan: Any, t_end: float | None = None) -> tuple[NDArray[np.float64], float]:
    """The lamp poses of the plan's lamp-on samples every ``TIME_STEP_S`` (up to ``t_end``
    when the run stopped early), and the seconds each stands for."""
    tr = plan.trajectory
    hz = 1.0 / float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 500.0
    stride = max(1, int(round(TIME_STEP_S * hz)))
    on = tr.lamp if t_end is None else tr.lamp & (tr.t <= t_end)
    idx = np.flatnonzero(on)[stride // 2 :: stride]  # the planner's map starts at 0
    if not len(idx):
        return np.zeros((0, 4, 4)), stride / hz
    return plan.arm.poses(tr.q[idx], "lamp"), stride / hz


# ----------------------------------------------------------------------------- figures
def _share(x: NDArray[np.bool_]) -> float | None:
    return round(float(x.mean()), 4) if len(x) else None


def coverage(
    surface: Surface,
    objects: list[ObjectSamples],
    poses: NDArray[np.float64],
    seconds_per_pose: float,
    lamp: Any,
    required_mJ_cm2: float,
    lamp_on_s: float,
    duration_s: float,
    plan_dose: dict[str, Any] | None = None,
    reachable: NDArray[np.bool_] | None = None,
    samples_out: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The figures of ``coverage.json``. ``lamp``: the planner's LampModel (radius and
    radiance only are read); ``reachable`` (N,): the samples within the arm's reach
    (``reachable_area_m2``, ``reachable_dosed_share``: over the free ones); ``samples_out``:
    given, filled with the samples' ``points`` (N, 3), ``dose_fraction`` (N,, x D) and
    ``free`` (N,) (the report's coverage map, issue 21)."""
    D = required_mJ_cm2
    r, L = float(lamp.radius_m), float(lamp.radiance)
    dose = disc_dose(surface.points, surface.normals, poses, r, L, seconds_per_pose)
    if samples_out is not None:
        samples_out.update(points=surface.points, dose_fraction=dose / D, free=surface.free)
    f = surface.free
    free_d = dose[f] / D
    ok = free_d >= 1.0
    area = surface.area_m2
    dosed_area = float(ok.sum()) * area
    p = lamp.power_on_plane
    bound_dosed = D * dosed_area / p
    bound_free = D * float(f.sum()) * area / p

    def band(
        d: NDArray[np.float64], lo: float, hi: float, extra: NDArray[np.bool_]
    ) -> dict[str, Any]:
        m = f & (d >= lo) & (d < hi) & extra
        return {
            "from_m": lo,
            "to_m": None if not np.isfinite(hi) else hi,
            "samples": int(m.sum()),
            "dosed_share": _share(dose[m] >= D),
            "half_dosed_share": _share(dose[m] >= 0.5 * D),
        }

    everywhere = np.ones(len(dose), bool)
    far = surface.d_object_m > EDGE_FAR_FROM_OBJECTS_M
    objs: list[dict[str, Any]] = []
    for o in objects:
        od = disc_dose(o.points, o.normals, poses, r, L, seconds_per_pose) / D
        objs.append(
            {
                "name": o.name,
                "samples": len(od),
                "max_fraction": round(float(od.max()), 4) if len(od) else 0.0,
                "mean_fraction": round(float(od.mean()), 4) if len(od) else 0.0,
            }
        )
    out: dict[str, Any] = {
        "source": surface.source,
        "required_mJ_cm2": D,
        "free_margin_m": None,
        "top_area_m2": round(len(dose) * area, 4),
        "free_area_m2": round(float(f.sum()) * area, 4),
        "dosed_share": _share(ok),
        "half_dosed_share": _share(free_d >= 0.5),
        "dose_free_min_fraction": round(float(free_d.min()), 3) if len(free_d) else None,
        "dose_free_median_fraction": round(float(np.median(free_d)), 3) if len(free_d) else None,
        "dosed_area_m2": round(dosed_area, 4),
        "by_object_distance": [
            band(surface.d_object_m, lo, hi, everywhere) for lo, hi in OBJECT_BANDS
        ],
        "by_edge_distance": [band(surface.d_edge_m, lo, hi, far) for lo, hi in EDGE_BANDS],
        "objects": objs,
        "object_max_fraction": max((float(o["max_fraction"]) for o in objs), default=0.0),
        "lamp_on_s": round(lamp_on_s, 2),
        "execute_s": round(duration_s, 2),
        "execute_over_lamp_on": round(duration_s / lamp_on_s, 3) if lamp_on_s > 0 else None,
        "lower_bound_dosed_s": round(bound_dosed, 2),
        "lamp_on_over_bound": round(lamp_on_s / bound_dosed, 3) if bound_dosed > 0 else None,
        "lower_bound_free_s": round(bound_free, 2),
        "lamp_on_over_free_bound": round(lamp_on_s / bound_free, 3) if bound_free > 0 else None,
        "model": {
            "kind": "numpy midpoint rule over the lamp disc (uvd's app/coverage.py)",
            "time_step_s": seconds_per_pose,
            "poses": len(poses),
            "grid_m": GRID_M if surface.source == "scene" else None,
            "sample_area_m2": area,
            "shadows": False,
        },
    }
    if reachable is not None:
        fr = f & np.asarray(reachable, bool)
        out["reachable_area_m2"] = round(float(fr.sum()) * area, 4)
        out["reachable_dosed_share"] = _share(dose[fr] >= D)
    if plan_dose is not None:
        out["planner"] = {
            "covered_fraction": plan_dose.get("covered_fraction"),
            "over_area_m2": plan_dose.get("target_area_m2"),
        }
    return out


def run_coverage(
    plan: Any,
    cfg: Any,
    scene: list[Any] | None,
    perceived: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    t_end: float | None = None,
    target: NDArray[np.float64] | None = None,
    samples_out: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``coverage.json`` of a run: over the scene's true geometry when ``scene`` is given (a
    dry run), else over ``perceived`` (target cloud, object points). ``target``: with the
    scene, the perceived target cloud (one view's or the fused one): ``perceived_share`` and
    ``leak_share`` (:func:`perceived_figures`)."""
    from planning.dose import LampModel

    dc = cfg.planning.dose
    lamp = LampModel.from_reference(
        cfg.planning.lamp_diameter_m, dc.irradiance_mW_cm2, dc.reference_distance_m
    )
    margin = cfg.report.free_margin_m
    if scene is not None:
        surf, objs = scene_surface(scene, margin)
    else:
        if perceived is None:
            raise ValueError("coverage needs the scene or the perceived clouds")
        w = plan.waypoints
        nrm_at = (
            np.array([x.target.point for x in w]).reshape(-1, 3),
            np.array([x.target.normal for x in w]).reshape(-1, 3),
        )
        surf, objs = perceived_surface(perceived[0], nrm_at, perceived[1], margin)
    sc = cfg.selection
    reach = np.linalg.norm(surf.points - np.asarray(sc.reach_origin_m), axis=1) <= sc.max_reach_m
    poses, dt = lamp_poses(plan, t_end)
    tr = plan.trajectory
    on = tr.lamp if t_end is None else tr.lamp & (tr.t <= t_end)
    hz = 1.0 / float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 500.0
    lamp_on = float(on.sum()) / hz
    duration = tr.duration_s if t_end is None else min(tr.duration_s, t_end)
    pd = plan.dose.summary() if plan.dose is not None else None
    out = coverage(
        surf,
        objs,
        poses,
        dt,
        lamp,
        dc.required_mJ_cm2,
        lamp_on,
        duration,
        pd,
        reachable=reach,
        samples_out=samples_out,
    )
    out["free_margin_m"] = margin
    if scene is not None and target is not None:
        out.update(perceived_figures(scene, surf, reach, target))
    return out


#: a true free sample is perceived when a perceived target point lies this close (m)
PERCEIVED_WITHIN_M = 0.01
#: the perceived target thinned to this for the leak share (m)
LEAK_SPACING_M = 0.01


def perceived_figures(
    scene: list[Any],
    surface: Surface,
    reachable: NDArray[np.bool_],
    target: NDArray[np.float64],
) -> dict[str, Any]:
    """What perception (one view, or the views fused) made of the true surface:
    ``perceived_share``: of the reachable free surface, the share with a perceived target
    point within :data:`PERCEIVED_WITHIN_M`; ``leak_share``: of the perceived target
    (thinned to :data:`LEAK_SPACING_M`), the share whose nearest scene part is not a target
    part (an object, the context); ``leak_object_share``: an object's."""
    import open3d as o3d

    from drivers.meshes import TARGET
    from drivers.sim_scenes import CONTEXT
    from selection.voxels import voxel_nearest_to_centroid

    t = np.asarray(target, np.float64)
    t = t[np.isfinite(t).all(axis=1)]
    fr = surface.free & np.asarray(reachable, bool)
    if not len(t):
        return {"perceived_share": 0.0 if fr.any() else None, "leak_share": None}
    d, _ = cKDTree(t).query(surface.points[fr], distance_upper_bound=PERCEIVED_WITHIN_M)
    s = t[voxel_nearest_to_centroid(t, LEAK_SPACING_M)]
    cpu = o3d.core.Device("CPU:0")
    rs = o3d.t.geometry.RaycastingScene()
    labels = {}
    for o in scene:
        gid = rs.add_triangles(
            o3d.core.Tensor(np.asarray(o.vertices, np.float32), o3d.core.float32, cpu),
            o3d.core.Tensor(np.asarray(o.triangles, np.uint32), o3d.core.uint32, cpu),
        )
        labels[int(gid)] = int(o.label)
    near = rs.compute_closest_points(o3d.core.Tensor(s.astype(np.float32), o3d.core.float32, cpu))
    lab = np.array([labels.get(int(g), 0) for g in near["geometry_ids"].numpy()])
    return {
        "perceived_share": _share(np.isfinite(d)),
        "perceived_target_samples": len(s),
        "leak_share": _share(lab != TARGET),
        "leak_object_share": _share((lab != TARGET) & (lab != CONTEXT) & (lab != 0)),
    }


def write_coverage(
    rd: Any, cfg: Any, work: Any, camera: Any, finished: bool
) -> dict[str, Any] | None:
    """Write ``coverage.json`` into the run folder ``rd`` (a RunDir) from the run's last plan:
    over the simulated scene when ``camera`` is the simulated one (its ``scene``), else
    over the perceived surface; up to the trajectory time reached when the run did not
    finish. Never raises: a run's records must not fail on its report (a warning is logged)."""
    import logging

    log = logging.getLogger(__name__)
    plan = getattr(work, "plan", None)
    if plan is None or not len(plan.trajectory.t):
        return None
    try:
        scene = getattr(camera, "scene", None)  # a dry run's simulated camera: its scene
        perceived = None
        if scene is None:
            if work.target_cloud is None:
                return None
            keep = work.keep_out if work.keep_out is not None else np.zeros((0, 3))
            perceived = (np.asarray(work.target_cloud), np.asarray(keep))
        t_end = None if finished else float(work.t_reached)
        samples: dict[str, Any] = {}
        cov = run_coverage(plan, cfg, scene, perceived, t_end, work.target_cloud, samples)
        cov["finished"] = finished
        cov["views"] = views_figures(work.views)
        rd.write_json("coverage.json", cov)
        if samples:  # the report's coverage map (app/report.py)
            np.savez_compressed(rd.path / "coverage_map.npz", **samples)
        return cov
    except Exception as e:  # noqa: BLE001  # the report must not end a run; the lamp is off by now
        log.warning("coverage.json not written: %s", e)
        return None


def views_figures(views: dict[str, Any] | None) -> dict[str, Any]:
    """coverage.json's ``views``: how many views the run used (1 without multi-view), those
    left out and why, and the seconds of perception and fusion per view."""
    if not views:
        return {"count": 1, "left_out": [], "seconds_per_view": None}
    used = [v for v in views["views"] if v["used"]]
    per = [(v["perceive_ms"] + v["fuse_ms"]) / 1e3 for v in used]
    extra = per[1:]
    return {
        "count": len(used),
        "taken": len(views["views"]),
        "left_out": views.get("left_out", []),
        "seconds_per_view": round(float(np.mean(per)), 3) if per else None,
        "seconds_per_extra_view": round(float(np.mean(extra)), 3) if extra else None,
        # what the views added to the run on top of their captures and moves (pipelined:
        # each view's perception runs during the move to the next; app.multiview)
        "overhead_s_per_extra_view": views.get("overhead_s_per_extra_view"),
        "unseen_estimate_m2": views.get("unseen_estimate_m2"),
    }


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


def report_tables(cov: dict[str, Any]) -> list[tuple[list[str], list[list[Any]]]]:
    """The coverage tables of report.html: (header, rows) each."""
    over = "the scene's true surface" if cov["source"] == "scene" else "the perceived surface"
    pl = cov.get("planner") or {}
    head = [
        f"free surface (m^2, {over})",
        "at >= D",
        "at >= D/2",
        "objects max (x D)",
        "lamp on (s)",
        "lamp on / bound of the area dosed",
        "execute / lamp on",
        "plan's covered share (over m^2)",
    ]
    row = [
        cov["free_area_m2"],
        _pct(cov["dosed_share"]),
        _pct(cov["half_dosed_share"]),
        cov["object_max_fraction"],
        cov["lamp_on_s"],
        cov["lamp_on_over_bound"],
        cov["execute_over_lamp_on"],
        f"{_pct(pl.get('covered_fraction'))} ({pl.get('over_area_m2')})" if pl else "-",
    ]

    def bands(key: str) -> list[list[Any]]:
        return [
            [
                f"{1000 * b['from_m']:.0f} to "
                + ("..." if b["to_m"] is None else f"{1000 * b['to_m']:.0f}")
                + " mm",
                b["samples"],
                _pct(b["dosed_share"]),
                _pct(b["half_dosed_share"]),
            ]
            for b in cov[key]
        ]

    band_head = ["distance", "samples", "at >= D", "at >= D/2"]
    extra: list[tuple[list[str], list[list[Any]]]] = []
    if "reachable_area_m2" in cov:  # issue 21: over the reachable true surface, and the views
        v = cov.get("views") or {}
        extra.append(
            (
                [
                    "views used",
                    "reachable free m^2",
                    "at >= D",
                    "perceived as target",
                    "leak (perceived target off the target)",
                    "perception + fusion s / view",
                    "left out",
                ],
                [
                    [
                        v.get("count", 1),
                        cov["reachable_area_m2"],
                        _pct(cov.get("reachable_dosed_share")),
                        _pct(cov.get("perceived_share")),
                        _pct(cov.get("leak_share")),
                        v.get("seconds_per_view") or "-",
                        "; ".join(
                            f"view {x['index']}: {x['reason']}" for x in v.get("left_out", [])
                        )
                        or "-",
                    ]
                ],
            )
        )
    return [
        (head, [row]),
        *extra,
        (["from the objects", *band_head[1:]], bands("by_object_distance")),
        (["from the edges (> 70 mm from objects)", *band_head[1:]], bands("by_edge_distance")),
        (
            ["object", "samples", "max (x D)", "mean (x D)"],
            [
                [o["name"], o["samples"], o["max_fraction"], o["mean_fraction"]]
                for o in cov["objects"]
            ],
        ),
    ]


#: today's rules before issue 15, for ``uvd bench coverage --baseline``
#: the rules before issue 15 (``uvd bench coverage --baseline``): the buffer from the whole
#: non-target mask, the paper's 70 mm spacing, the dose only over the samples the cleaning
#: points stand for outside the buffer, no bound on the objects
BASELINE: dict[str, dict[str, Any]] = {
    "selection": {"buffer_from": "nontarget-mask", "voxel_target_m": 0.07, "buffer_m": None},
    "dose": {"required_margin_m": None, "object_max_fraction": None},
}


def baseline_config(cfg: Any) -> Any:
    """``cfg`` with :data:`BASELINE`'s rules."""
    sel = cfg.selection.model_copy(update=BASELINE["selection"])
    dose = cfg.planning.dose.model_copy(update=BASELINE["dose"])
    planning = cfg.planning.model_copy(update={"dose": dose})
    return cfg.model_copy(update={"selection": sel, "planning": planning})


def least_lamp_time(
    samples_xy: NDArray[np.float64],
    lamp_xy: NDArray[np.float64],
    lamp: Any,
    standoff_m: float,
    required_mJ_cm2: float,
    cutoff_m: float = CUTOFF_M,
) -> float | None:
    """The least lamp-on time (s) of any lamp motion that gives every sample (S, 2: points
    on a plane, facing the lamp) ``required_mJ_cm2``, the lamp parallel to the plane at
    ``standoff_m`` and resting anywhere among the candidate centres ``lamp_xy`` (L, 2) for
    as long as it likes: no speed cap, no path, no travel (a linear programme over the
    dwell times, the disc's closed-form irradiance ``lamp.parallel``, contributions past
    ``cutoff_m`` left out). A lower bound for every plan whose lamp stays among the
    candidates and parallel (sample grids as fine as the figures' own). None: no
    solution (a sample no candidate reaches)."""
    from scipy.optimize import linprog
    from scipy.sparse import csr_matrix

    s = np.asarray(samples_xy, np.float64).reshape(-1, 2)
    c = np.asarray(lamp_xy, np.float64).reshape(-1, 2)
    if not len(s):
        return 0.0
    if not len(c):
        return None
    near = cKDTree(c).query_ball_point(s, cutoff_m)
    cols = [np.asarray(n, np.int64) for n in near]
    rows = np.repeat(np.arange(len(s)), [len(x) for x in cols])
    col = np.concatenate(cols)
    rho = np.linalg.norm(c[col] - s[rows], axis=1)
    a = csr_matrix((lamp.parallel(standoff_m, rho), (rows, col)), shape=(len(s), len(c)))
    res = linprog(
        np.ones(len(c)),
        A_ub=-a,
        b_ub=np.full(len(s), -float(required_mJ_cm2)),
        bounds=(0, None),
        method="highs",
    )
    return float(res.fun) if res.status == 0 else None


def simulated_scene(cfg: Any) -> list[Any]:
    """The simulated camera's scene as ``sim.scene`` names it (base frame)."""
    from drivers.sim_camera import hospital_table_scene
    from drivers.sim_scenes import SCENES

    sc = cfg.sim.scene
    if sc.kind == "table":
        return hospital_table_scene(
            sc.table_center_m, sc.table_top_z_m, sc.table_size_m, sc.objects
        )
    return SCENES[sc.kind]()


def with_views(cfg: Any, views: int) -> Any:
    """``cfg`` with multi-view on for ``views`` > 1 (``run.capture.max_views`` = views)."""
    c = cfg.run.capture.model_copy(update={"multi_view": views > 1, "max_views": views})
    return cfg.model_copy(update={"run": cfg.run.model_copy(update={"capture": c})})


def scene_case(cfg: Any, views: int = 1, scene: list[Any] | None = None) -> dict[str, Any]:
    """A dry run's stages in process: the arm's capture configuration, the simulated
    camera's frame from it, perception (with ``views`` > 1: each further view the run would
    choose, app.multiview, its perception fused), selection and the plan as the run makes
    them (``app.machine``), and the coverage of the planned trajectory (what EXECUTE
    streams) over the scene's true surface. The moves between views are not streamed here.
    ``scene``: instead of the one ``sim.scene`` names (:func:`simulated_scene`)."""
    import time

    from app.plan_process import surface_samples
    from app.multiview import Views
    from app.perceive import build_stack, perceive
    from app.select_stage import select
    from drivers.sim_camera import SimulatedCamera, d435_intrinsics
    from planning.capture import capture_configuration
    from planning.planner import build_arm, build_world, plan
    from uvd.errors import PerceptionError, PlanningError

    cfg = with_views(cfg, views)
    pc, c = cfg.planning, cfg.run.capture
    scene = simulated_scene(cfg) if scene is None else scene
    arm = build_arm(pc)
    q = capture_configuration(
        arm, build_world(arm, pc, None), c.look_from_m, c.look_at_m, np.asarray(pc.home_q)
    )
    cam = SimulatedCamera(
        scene=scene,
        intrinsics=d435_intrinsics(cfg.camera.width, cfg.camera.height),
        noise=cfg.sim.camera_noise,
        seed=cfg.sim.seed,
    )
    stack = build_stack(cfg)
    mv = Views(cfg, arm) if views > 1 else None
    per_view: list[float] = []
    while True:
        T = arm.pose(q, "camera")
        frame = cam.capture(T)
        t0 = time.perf_counter()
        try:
            res = perceive(frame, cfg.run.prompt, stack, cfg)
        except PerceptionError as e:
            if mv is None or not mv.used:
                raise
            mv.start(T)  # a further view that fails is left out, as in the run
            mv.leave_out(f"perception failed: {e}")
            nxt = mv.plan_next(q)
            if nxt is None:
                res = mv.fused_result(cfg.run.prompt)
                break
            q = nxt.q
            continue
        ms = (time.perf_counter() - t0) * 1e3
        if mv is None:
            per_view.append(ms / 1e3)
            break
        mv.start(T)
        if not mv.add(res, ms) and not mv.used:
            raise PerceptionError(f"no target found for '{cfg.run.prompt}' in the first view")
        t1 = time.perf_counter()
        nxt = mv.plan_next(q)
        if nxt is None:
            res = mv.fused_result(cfg.run.prompt)
        r = mv.records[-1]
        fuse_s = r.fuse_ms / 1e3 + (time.perf_counter() - t1 if nxt is None else 0.0)
        per_view.append(ms / 1e3 + fuse_s)
        if nxt is None:
            break
        q = nxt.q
    sel, _ = select(res, cfg)
    keep = np.asarray(sel.nontarget_down)
    surf = (
        surface_samples(
            res.target_cloud.points if sel.dose_points is None else sel.dose_points,
            sel.points,
            sel.normals,
            pc.dose.sample_spacing_m,
        )
        if len(sel.points) and pc.dose.enabled
        else None
    )
    t0 = time.perf_counter()
    for k in range(cfg.run.max_replans + 1):  # as the machine: another seed, more OMPL time
        pk = pc.model_copy(update={"seed": pc.seed + k, "ompl_time_s": pc.ompl_time_s * 2**k})
        try:
            p = plan(
                np.asarray(sel.points),
                np.asarray(sel.normals),
                pk,
                cloud=np.vstack([res.target_cloud.points, res.nontarget_cloud.points]),
                arm=arm,
                start_q=q,
                keep_out=keep,
                keep_out_m=cfg.selection.buffer,
                surface=surf,
                nontarget_samples=keep,
            )
            break
        except PlanningError:
            if k == cfg.run.max_replans:
                raise
    plan_ms = (time.perf_counter() - t0) * 1e3
    cov = run_coverage(
        p,
        cfg,
        scene,
        target=res.target_cloud.points if sel.dose_points is None else sel.dose_points,
    )
    vf = views_figures(mv.summary() if mv is not None else None)
    if mv is None:
        vf["seconds_per_view"] = round(per_view[0], 3)
    cov.update(
        cleaning_points=len(sel.points),
        unreachable=len(p.unreachable),
        plan_ms=round(plan_ms, 1),
        views=vf,
        # perception and fusion of each view after the first, and the fusion at the end
        seconds_per_view=round(float(np.mean(per_view[1:] or per_view)), 3),
    )
    return cov


#: a case's figures (None in a case that failed)
CASE_FIGURES = (
    "free_area_m2",
    "reachable_area_m2",
    "dosed_share",
    "reachable_dosed_share",
    "perceived_share",
    "leak_share",
    "leak_object_share",
    "seconds_per_view",
    "half_dosed_share",
    "object_max_fraction",
    "lamp_on_over_bound",
    "lamp_on_s",
    "execute_over_lamp_on",
    "plan_ms",
    "planner_covered_fraction",
    "planner_area_m2",
    "by_object_distance",
    "by_edge_distance",
)
#: the scenes of ``uvd bench coverage``: the shipped configs, the issue 21 scenes too
BENCH_CONFIGS = ("kiosk", "mobile", "wide-table", "bed-rail")
#: ``uvd eval``'s targets in ``uvd bench coverage``: this many of each target's objects (the
#: paper's list, in order), placed with this seed; the wrist camera this far back (-x) and up
#: from the target's look-at point
TARGET_OBJECTS, TARGET_SEED, TARGET_LOOK_FROM_M = 3, 0, (-0.35, 0.0, 0.8)


def target_case(base: Any, name: str) -> tuple[Any, list[Any]]:
    """(config, scene) of ``uvd eval``'s target ``name`` (drivers.sim_scenes.TARGETS) for
    :func:`scene_case`: the target with its first :data:`TARGET_OBJECTS` objects placed at
    random (seeded), the prompt the target's, the capture looking at it from
    :data:`TARGET_LOOK_FROM_M` off."""
    from drivers.sim_scenes import TARGETS, place_objects

    t = TARGETS[name]()
    objs = place_objects(t, list(t.objects[:TARGET_OBJECTS]), np.random.default_rng(TARGET_SEED))
    at = tuple(float(x) for x in t.look_at)
    frm = tuple(a + d for a, d in zip(at, TARGET_LOOK_FROM_M, strict=True))
    cap = base.run.capture.model_copy(update={"look_from_m": frm, "look_at_m": at})
    run = base.run.model_copy(update={"prompt": t.prompt, "capture": cap})
    return base.model_copy(update={"run": run}), [*t.parts, *objs]


def bench_coverage(baseline: bool, configs: list[str] | None = None) -> dict[str, Any]:
    """``uvd bench coverage``: the shipped scenes (config/kiosk.yaml, mobile.yaml,
    wide-table.yaml, bed-rail.yaml), one view each and (issue 21) ``run.capture.max_views``
    views each, with today's rules and, with ``baseline``, the rules before issue 15 (one
    view); without ``configs``, ``uvd eval``'s five targets too (:func:`target_case`, the
    default config, one view)."""
    from app.config import PROJECT_HOME, load_config
    from drivers.sim_scenes import TARGETS
    from uvd.errors import UvdError

    paths = configs or [str(PROJECT_HOME / "config" / f"{n}.yaml") for n in BENCH_CONFIGS]
    runs: list[tuple[str, Any, list[Any] | None]] = [
        (Path(p).stem, load_config(p), None) for p in paths
    ]
    if configs is None:
        runs += [(name, *target_case(load_config(None), name)) for name in TARGETS]
    cases = []
    for scene_name, base, scene in runs:
        variants = [("current", base, 1)]
        if base.run.capture.max_views > 1 and base.camera.mount == "wrist" and scene is None:
            variants.append(("current", base, base.run.capture.max_views))
        if baseline:
            variants.append(("baseline", baseline_config(base), 1))
        for rules, cfg, views in variants:
            try:
                cov = scene_case(cfg, views, scene)
            except UvdError as e:  # a case that fails is recorded, the others still run
                cases.append(
                    {
                        "scene": scene_name,
                        "rules": rules,
                        "views": None,
                        "max_views": views,
                        "error": str(e),
                        **{k: None for k in CASE_FIGURES},
                    }
                )
                continue
            cases.append(
                {
                    "scene": scene_name,
                    "rules": rules,
                    "views": cov["views"]["count"],
                    "max_views": views,
                    "free_area_m2": cov["free_area_m2"],
                    "reachable_area_m2": cov.get("reachable_area_m2"),
                    "dosed_share": cov["dosed_share"],
                    "reachable_dosed_share": cov.get("reachable_dosed_share"),
                    "perceived_share": cov.get("perceived_share"),
                    "leak_share": cov.get("leak_share"),
                    "leak_object_share": cov.get("leak_object_share"),
                    "seconds_per_view": cov["seconds_per_view"],
                    "half_dosed_share": cov["half_dosed_share"],
                    "object_max_fraction": cov["object_max_fraction"],
                    "lamp_on_over_bound": cov["lamp_on_over_bound"],
                    "lamp_on_s": cov["lamp_on_s"],
                    "execute_over_lamp_on": cov["execute_over_lamp_on"],
                    "plan_ms": cov["plan_ms"],
                    "planner_covered_fraction": (cov.get("planner") or {}).get("covered_fraction"),
                    "planner_area_m2": (cov.get("planner") or {}).get("over_area_m2"),
                    "by_object_distance": cov["by_object_distance"],
                    "by_edge_distance": cov["by_edge_distance"],
                }
            )
    return {"cases": cases}


def print_cases(res: dict[str, Any]) -> None:
    """``uvd bench coverage``'s table: a case a row."""
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title="coverage of the free surface (the scene's true geometry)",
        caption="s/view: perception + fusion of a view in process, one after another; a run "
        "perceives each view during the move to the next (views.json: "
        "overhead_s_per_extra_view)",
    )
    cols = [
        ("scene", "scene"),
        ("rules", "rules"),
        ("views", "views"),
        ("free_area_m2", "free m^2"),
        ("reachable_area_m2", "reach m^2"),
        ("dosed_share", ">= D"),
        ("reachable_dosed_share", "reach >= D"),
        ("perceived_share", "perceived"),
        ("leak_share", "leak"),
        ("seconds_per_view", "s/view"),
        ("half_dosed_share", ">= D/2"),
        ("object_max_fraction", "objects max x D"),
        ("lamp_on_s", "lamp on s"),
        ("lamp_on_over_bound", "lamp on / bound"),
        ("execute_over_lamp_on", "execute / lamp on"),
        ("plan_ms", "plan ms"),
        ("planner_covered_fraction", "plan's share"),
        ("planner_area_m2", "over m^2"),
    ]
    for _, head in cols:
        t.add_column(head, justify="left" if head in ("scene", "rules") else "right")
    for c in res["cases"]:
        t.add_row(
            *(
                _pct(c[k])
                if k.endswith(("share", "fraction")) and k != "object_max_fraction"
                else str(c[k])
                for k, _ in cols
            )
        )
    con = Console(width=160)
    con.print(t)
    for c in res["cases"]:
        if c.get("error"):
            con.print(f"{c['scene']} ({c['max_views']} views): {c['error']}")
