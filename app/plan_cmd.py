"""``uvd plan``: cleaning points (CSV) -> trajectory.csv, plan.json, plan.png."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig
from planning.config import BoxObstacle
from planning.planner import Plan, plan
from uvd.errors import ConfigError, PlanningError

CSV_COLUMNS = ("x", "y", "z", "nx", "ny", "nz")


def read_points_csv(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points and unit normals from a CSV with header ``x,y,z,nx,ny,nz`` (metres, base frame)."""
    if not path.is_file():
        raise ConfigError(f"{path}: no such points file (a CSV with header x,y,z,nx,ny,nz)")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file; expected a CSV x,y,z,nx,ny,nz") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot be read ({e.strerror})") from None
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise ConfigError(f"{path}: empty; expected the header x,y,z,nx,ny,nz")
    header = [h.strip() for h in lines[0].split(",")]
    if header != list(CSV_COLUMNS):
        raise ConfigError(f"{path}: header is {','.join(header)!r}; expected 'x,y,z,nx,ny,nz'")
    rows = []
    for k, ln in enumerate(lines[1:], start=2):
        cells = ln.split(",")
        if len(cells) != 6:
            raise ConfigError(f"{path}: line {k} has {len(cells)} values; expected 6")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            raise ConfigError(f"{path}: line {k}: not a number in {ln!r}") from None
        if not np.isfinite(vals).all():
            raise ConfigError(f"{path}: line {k}: values must be finite")
        if np.linalg.norm(vals[3:]) < 1e-9:
            raise ConfigError(f"{path}: line {k}: the normal (nx, ny, nz) has length zero")
        rows.append(vals)
    a = np.asarray(rows, np.float64).reshape(-1, 6)
    return a[:, :3], a[:, 3:] / np.linalg.norm(a[:, 3:], axis=1, keepdims=True)


def fitted_surface(
    points: NDArray[np.float64], thickness_m: float = 0.05, margin_m: float = 0.05
) -> BoxObstacle | None:
    """Without a perceived scene: the surface the points lie on, as a slab under them."""
    if len(points) < 3:
        return None
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2] if vt[2][2] >= 0 else -vt[2]
    if n[2] < np.cos(np.radians(20)):
        return None  # not a horizontal surface: a yaw-only box cannot hold it, leave it out
    u = vt[0]
    yaw = float(np.degrees(np.arctan2(u[1], u[0])))
    a, b = (points - c) @ vt[0], (points - c) @ vt[1]
    size = (float(np.ptp(a) + 2 * margin_m), float(np.ptp(b) + 2 * margin_m), thickness_m)
    centre = (
        c
        + vt[0] * (a.max() + a.min()) / 2
        + vt[1] * (b.max() + b.min()) / 2
        - n * (thickness_m / 2 + 0.001)
    )
    cx, cy, cz = (float(v) for v in centre)
    return BoxObstacle(name="surface", size_m=size, center_m=(cx, cy, cz), yaw_deg=yaw)


def scene_cloud(frame_dir: Path) -> NDArray[np.float64]:
    parts = []
    for name in ("target_points.npy", "nontarget_points.npy"):
        p = frame_dir / name
        if not p.is_file():
            raise ConfigError(f"{p}: missing; --frame takes a folder written by 'uvd perceive'")
        try:
            a = np.load(p)
        except (ValueError, OSError) as e:
            raise ConfigError(f"{p}: not a readable .npy file ({e})") from None
        if a.ndim != 2 or a.shape[1] != 3:
            raise ConfigError(f"{p}: must be N x 3, got {a.shape}")
        parts.append(a[np.isfinite(a).all(axis=1)])
    return np.concatenate(parts).astype(np.float64)


def plan_json(p: Plan, cfg: UvdConfig, points: NDArray[np.float64]) -> dict[str, Any]:
    return {
        "robot": cfg.planning.robot,
        "T_flange_lamp": np.asarray(cfg.planning.T_flange_lamp).ravel().tolist(),
        "standoff_m": cfg.planning.standoff_m,
        "waypoints": [
            {
                "pose": w.pose.ravel().round(6).tolist(),
                "source_point": points[w.index].round(6).tolist(),
                "point_index": w.index,
                "q": w.q.round(6).tolist(),
                "ik": "ok",
            }
            for w in p.waypoints
        ],
        "unreachable": [
            {"point": points[i].round(6).tolist(), "point_index": i, "reason": r}
            for i, r in p.unreachable
        ],
        "strokes": len(p.strokes),
        "ordering": {"method": p.ordering, "tour_length_m": round(p.tour_length_m, 4)},
        "timings_ms": {k: round(v, 2) for k, v in p.timings_ms.items()},
        "duration_s": round(p.trajectory.duration_s, 4),
        "lamp_on_s": round(float(p.trajectory.lamp.sum()) / cfg.planning.sample_hz, 4),
        "dose": p.dose.summary() if p.dose is not None else None,
    }


def dose_line(p: Plan, enabled: bool = True) -> str:
    """The dose in one line; says why there is none (off in the config, or nothing planned)."""
    if p.dose is None:
        if enabled:
            return "dose: not computed (no waypoint was planned)"
        return "dose: off (planning.dose.enabled is false)"
    d = p.dose.summary()
    nt_share = 100 * d["nontarget_max_mJ_cm2"] / d["required_mJ_cm2"]
    return (
        f"dose: {100 * d['covered_fraction']:.1f}% of {d['target_area_m2']:.3f} m^2 "
        f"at >= {d['required_mJ_cm2']:g} mJ/cm^2, "
        f"overdose mean {d['overdose_mean']:.2f}x max {d['overdose_max']:.2f}x, non-target max "
        f"{d['nontarget_max_mJ_cm2']:.2f} mJ/cm^2 ({nt_share:.0f}% of D); "
        f"lamp on {d['lamp_on_s']:.1f} s = {d['lamp_on_over_lower_bound']:.2f}x "
        f"the lower bound {d['lower_bound_s']:.1f} s"
    )


def dose_png(p: Plan, path: Path) -> bool:
    """The dose heat map over the target samples (from above), as a multiple of D."""
    if p.dose is None:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = p.dose
    fig, ax = plt.subplots(figsize=(8, 6))
    ratio = d.dose / d.required
    r = d.reachable
    sc = ax.scatter(
        d.samples[r, 0],
        d.samples[r, 1],
        c=np.minimum(ratio[r], 3.0),
        s=4,
        cmap="viridis",
        vmin=0,
        vmax=3,
    )
    if (~r).any():
        ax.scatter(
            d.samples[~r, 0],
            d.samples[~r, 1],
            c="0.8",
            s=2,
            label="buffer zone / outside (not counted)",
        )
    short = r & (ratio < 1.0)
    if short.any():
        ax.scatter(
            d.samples[short, 0],
            d.samples[short, 1],
            marker="x",
            c="red",
            s=10,
            label="under the dose",
        )
    fig.colorbar(sc, ax=ax, label="dose / required (capped at 3)")
    s = d.summary()
    ax.set_title(
        f"dose: {100 * s['covered_fraction']:.1f}% >= {s['required_mJ_cm2']:g} mJ/cm^2, "
        f"mean {s['overdose_mean']:.2f}x, non-target max {s['nontarget_max_mJ_cm2']:.2f} mJ/cm^2"
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, base frame)")
    ax.set_ylabel("y (m)")
    if (~r).any() or short.any():
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return True


def trajectory_csv(p: Plan) -> str:
    tr = p.trajectory
    head = (
        "t,"
        + ",".join(f"q{i}" for i in range(1, 7))
        + ","
        + ",".join(f"qd{i}" for i in range(1, 7))
        + ",lamp"
    )
    data = np.column_stack([tr.t, tr.q, tr.qd, tr.lamp.astype(int)])
    body = "\n".join(
        ",".join([f"{r[0]:.4f}", *(f"{v:.6f}" for v in r[1:13]), str(int(r[13]))]) for r in data
    )
    return head + "\n" + body + "\n"


def warm_plots() -> None:
    """Matplotlib's Agg backend and fonts, loaded once. A process's first figure holds the
    interpreter lock about 0.5 s (loading the fonts; measured 456 ms, and 20 ms for a plan's
    figure after this): ``uvd run`` calls this before its ticks start, since the plan's
    figures are drawn in a worker thread while the ticks run."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1))
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0.0, 1.0], [0.0, 1.0], label="a")
    ax.set_xlabel("x")
    ax.legend(fontsize=7)
    fig.savefig(io.BytesIO(), format="png", dpi=20)
    plt.close(fig)


def plan_png(p: Plan, path: Path, points: NDArray[np.float64]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, arm = p.trajectory, p.arm
    fig = plt.figure(figsize=(14, 9))
    ax_q, ax_v, ax_top = (
        fig.add_subplot(2, 2, 1),
        fig.add_subplot(2, 2, 3),
        fig.add_subplot(1, 2, 2),
    )
    on = tr.lamp.astype(int)
    edges = np.flatnonzero(np.diff(np.r_[0, on, 0]))
    for ax in (ax_q, ax_v):
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            ax.axvspan(tr.t[a], tr.t[min(b, len(tr.t) - 1)], color="#7b3fe4", alpha=0.12, lw=0)
    for j in range(6):
        ax_q.plot(tr.t, tr.q[:, j], lw=1, label=f"q{j + 1}")
        line = ax_v.plot(tr.t, tr.qd[:, j], lw=1, label=f"qd{j + 1}")[0]
        ax_v.axhline(arm.max_vel[j], color=line.get_color(), ls=":", lw=0.8)
        ax_v.axhline(-arm.max_vel[j], color=line.get_color(), ls=":", lw=0.8)
    ax_q.axhline(2 * np.pi, color="k", ls=":", lw=0.8)
    ax_q.axhline(-2 * np.pi, color="k", ls=":", lw=0.8)
    ax_q.set_ylabel("joint position (rad), limits dotted")
    ax_v.set_ylabel("joint speed (rad/s), limits dotted")
    ax_v.set_xlabel("time (s); lamp on shaded")
    ax_q.legend(ncol=6, fontsize=7, loc="upper right")
    lamp = arm.poses(tr.q[::10], "lamp")[:, :3, 3]
    ax_top.plot(lamp[:, 0], lamp[:, 1], color="0.6", lw=0.8, label="lamp path")
    lit = arm.poses(tr.q[tr.lamp][::10], "lamp")[:, :3, 3] if tr.lamp.any() else np.zeros((0, 3))
    ax_top.plot(lit[:, 0], lit[:, 1], ".", color="#7b3fe4", ms=1.5, label="lamp on")
    ax_top.plot(
        points[:, 0], points[:, 1], "o", mfc="none", color="green", ms=5, label="cleaning points"
    )
    if p.unreachable:
        u = points[[i for i, _ in p.unreachable]]
        ax_top.plot(u[:, 0], u[:, 1], "x", color="red", ms=6, label="unreachable")
    ax_top.set_aspect("equal")
    ax_top.set_xlabel("x (m, base frame)")
    ax_top.set_ylabel("y (m)")
    ax_top.set_title(
        f"{len(p.waypoints)} waypoints, {len(p.strokes)} strokes, {tr.duration_s:.1f} s"
    )
    ax_top.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


#: From this many points a plan takes seconds: each stage is reported on stderr as it ends.
LONG_PLAN_POINTS = 500


def _stage_done(stage: str, ms: float) -> None:
    print(f"uvd plan: {stage} done ({ms / 1e3:.1f} s)", file=sys.stderr, flush=True)


def run_plan(
    points_csv: Path, frame_dir: Path | None, cfg: UvdConfig, out_dir: Path, quiet: bool
) -> int:
    from app.perceive import OutputDir

    pts, nrm = read_points_csv(points_csv)
    if len(pts) == 0:
        raise ConfigError(f"{points_csv}: no points to plan for")
    pc = cfg.planning
    cloud = scene_cloud(frame_dir) if frame_dir is not None else None
    if cloud is None:
        surf = fitted_surface(pts)
        if surf is not None:
            pc = pc.model_copy(update={"obstacles": (*pc.obstacles, surf)})
    keep_out = surface = None
    if frame_dir is not None:
        from app.plan_process import surface_samples

        from app.select_stage import buffer_points, dose_surface_points

        keep_out = buffer_points(frame_dir)
        surface = surface_samples(
            dose_surface_points(frame_dir), pts, nrm, pc.dose.sample_spacing_m
        )
    out = OutputDir(out_dir)  # an unwritable --out is found before the planning
    try:
        result = plan(
            pts,
            nrm,
            pc,
            cloud=cloud,
            keep_out=keep_out,
            keep_out_m=cfg.selection.buffer,
            surface=surface,
            progress=None if quiet or len(pts) < LONG_PLAN_POINTS else _stage_done,
        )
        if not result.waypoints:
            why = result.unreachable[0][1] if result.unreachable else "no pose found"
            raise ConfigError(
                f"{points_csv}: none of the {len(pts)} points is reachable (first: {why}); "
                "nothing written"
            )
        out.path("trajectory.csv").write_text(trajectory_csv(result))
        out.write_json("plan.json", plan_json(result, cfg, pts))
        plan_png(result, out.path("plan.png"), pts)
        dose_png(result, out.path("dose.png"))
        out.commit()
    except BaseException:
        out.abort()
        raise
    if not quiet:
        print(
            f"{len(result.waypoints)} waypoints in {len(result.strokes)} strokes, "
            f"{len(result.unreachable)} unreachable; "
            f"trajectory {result.trajectory.duration_s:.1f} s, lamp on "
            f"{result.trajectory.lamp.sum() / pc.sample_hz:.1f} s; "
            f"planned in {sum(result.timings_ms.values()):.0f} ms"
        )
        print(dose_line(result, cfg.planning.dose.enabled))
        print(f"plan: {out_dir / 'plan.json'}")
    return 0


__all__ = ["PlanningError", "run_plan"]
