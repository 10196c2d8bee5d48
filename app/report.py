"""``report.html``: one self-contained page per run (images inlined as base64).

Overlay (masks, cleaning points, buffer), the plan's figure (joints and speeds against their
limits, lamp-on spans, the lamp's path), a progress figure of the executed trajectory, the
transitions with their reasons, per-stage times, faults, and every attempt of a resumed run.
A multi-view run (issue 21) adds its views (a table: pose, gain, points, times, left out and
why) and a figure from above: the fused cloud with each view's frustum on the target's
plane, and the coverage map (``coverage_map.npz``: each dose sample's dose, x D).
"""

from __future__ import annotations

import base64
import html
import json
import time
from pathlib import Path
from typing import Any

from app.rundir import RunDir, atomic_write


def _img(path: Path, alt: str) -> str:
    if not path.is_file():
        return f"<p class='missing'>({alt}: not produced in this run)</p>"
    data = base64.b64encode(path.read_bytes()).decode()
    a = html.escape(alt)
    return (
        f"<figure><img alt='{a}' src='data:image/png;base64,{data}'>"
        f"<figcaption>{a}</figcaption></figure>"
    )


def _table(rows: list[list[Any]], head: list[str]) -> str:
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _when(t: float | None) -> str:
    return "-" if not t else time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t))


def progress_png(rd: RunDir, out: Path) -> bool:
    """Where the lamp went and which cleaning points were done (green) or not (red)."""
    import numpy as np

    per, prog = rd.path / "perception" / "cleaning_points.csv", rd.path / "progress.json"
    if not per.is_file() or not prog.is_file():
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from app.plan_cmd import read_points_csv

    pts, _ = read_points_csv(per)
    p = json.loads(prog.read_text())
    done = np.zeros(len(pts), bool)
    done[[i for i in p.get("done", []) if i < len(pts)]] = True
    unreach = np.zeros(len(pts), bool)
    unreach[[int(k) for k in p.get("unreachable", {}) if int(k) < len(pts)]] = True
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(pts[done, 0], pts[done, 1], "o", color="#1a9850", label=f"done ({done.sum()})")
    todo = ~done & ~unreach
    ax.plot(
        pts[todo, 0],
        pts[todo, 1],
        "o",
        mfc="none",
        color="#d73027",
        label=f"not done ({todo.sum()})",
    )
    ax.plot(
        pts[unreach, 0], pts[unreach, 1], "x", color="0.3", label=f"unreachable ({unreach.sum()})"
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, base frame)")
    ax.set_ylabel("y (m)")
    ax.set_title("cleaning points")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


#: the coverage map's bands (x D) and their colours: under D/2, D/2 to D, at least D
DOSE_BANDS = (
    (0.0, 0.5, "#d73027", "under D/2"),
    (0.5, 1.0, "#fdae61", "D/2 to D"),
    (1.0, float("inf"), "#1a9850", "at least D"),
)
#: points of a cloud drawn at most (the figure stays small)
MAX_DRAWN = 20000


def _frame_size(capture: Path) -> tuple[int, int] | None:
    """(width, height) of a saved frame folder's colour image."""
    import cv2

    im = cv2.imread(str(capture / "color.png"), cv2.IMREAD_UNCHANGED)
    return None if im is None else (int(im.shape[1]), int(im.shape[0]))


def frustum_footprint(
    T_base_camera: Any, fx: float, fy: float, cx: float, cy: float, size: tuple[int, int], z: float
) -> Any:
    """The corners (4, 2) of a view's frame where its rays meet the plane at height ``z``
    (base frame, m), x and y; a ray that never meets it (looking up or level) ends 2 m out."""
    import numpy as np

    T = np.asarray(T_base_camera, np.float64)
    w, h = size
    px = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
    rays = np.stack([(px[:, 0] - cx) / fx, (px[:, 1] - cy) / fy, np.ones(4)], axis=1)
    d = rays @ T[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z - o[2]) / d[:, 2]
    s = np.where(np.isfinite(s) & (s > 0), np.minimum(s, 2.0), 2.0)
    return (o + s[:, None] * d)[:, :2]


def views_png(rd: RunDir, out: Path) -> bool:
    """The figure of a multi-view run (``views.json``) or of a run with a coverage map: from
    above, the (fused) cloud with each view's frustum on the target's plane (left out: dashed),
    and the coverage map, each dose sample coloured by its band of :data:`DOSE_BANDS`."""
    import numpy as np

    per = rd.path / "perception"
    vj, cm = rd.path / "views.json", rd.path / "coverage_map.npz"
    if not (per / "target_points.npy").is_file() or not (vj.is_file() or cm.is_file()):
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def cloud(name: str) -> Any:
        f = per / name
        if not f.is_file():
            return np.zeros((0, 3))
        p = np.asarray(np.load(f), np.float64).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        return p[:: max(1, len(p) // MAX_DRAWN)]

    tgt, nt, buf = (
        cloud("target_points.npy"),
        cloud("nontarget_points.npy"),
        cloud("buffer_points.npy"),
    )
    z = float(np.median(tgt[:, 2])) if len(tgt) else 0.0
    views = json.loads(vj.read_text())["views"] if vj.is_file() else [{"index": 1, "used": True}]
    frusta = []
    for v in views:
        cap = rd.path / ("capture" if v["index"] == 1 else f"capture-{v['index']}")
        kj = cap / "intrinsics.json"
        if not kj.is_file():
            continue
        k = json.loads(kj.read_text())
        T = v.get("T_base_camera") or k.get("T_base_camera")
        size = _frame_size(cap)
        if T is None or size is None:
            continue
        corners = frustum_footprint(T, k["fx"], k["fy"], k["cx"], k["cy"], size, z)
        frusta.append((v["index"], bool(v.get("used", True)), corners))
    has_map = cm.is_file()
    fig, axes = plt.subplots(1, 2 if has_map else 1, figsize=(12 if has_map else 6.5, 5.5))
    axs = list(np.atleast_1d(axes))

    def draw_frusta(ax: Any) -> None:
        for i, used, c in frusta:
            ring = np.vstack([c, c[:1]])
            ax.plot(ring[:, 0], ring[:, 1], "-" if used else "--", color="#2c7bb6", lw=1.2)
            ax.annotate(
                str(i),
                c.mean(axis=0),
                color="#2c7bb6",
                fontsize=10,
                ha="center",
                va="center",
                zorder=5,
                bbox={"boxstyle": "circle", "fc": "white", "ec": "#2c7bb6", "alpha": 0.85},
            )

    ax = axs[0]
    ax.plot(nt[:, 0], nt[:, 1], ",", color="0.6", label=f"non-target ({len(nt)} drawn)")
    ax.plot(tgt[:, 0], tgt[:, 1], ",", color="#1a9850", label=f"target ({len(tgt)} drawn)")
    if len(buf):
        ax.plot(buf[:, 0], buf[:, 1], ".", ms=1.5, color="#d73027", label="objects (buffer)")
    draw_frusta(ax)
    ax.set_title(f"fused cloud, {len(frusta)} views' frusta at z = {z:.3f} m")
    if has_map:
        m = np.load(cm)
        p, f, free = m["points"], m["dose_fraction"], m["free"].astype(bool)
        ax2 = axs[1]
        ax2.plot(p[~free, 0], p[~free, 1], ".", ms=2, color="0.75", label="not free (objects)")
        for lo, hi, col, name in DOSE_BANDS:
            sel = free & (f >= lo) & (f < hi)
            share = 100.0 * sel.sum() / max(1, free.sum())
            ax2.plot(p[sel, 0], p[sel, 1], ".", ms=2, color=col, label=f"{name}: {share:.1f}%")
        draw_frusta(ax2)
        ax2.set_title("coverage map: dose of the free surface (x D)")
    for a in axs:
        a.set_aspect("equal")
        a.set_xlabel("x (m, base frame)")
        a.set_ylabel("y (m)")
        a.legend(fontsize=7, loc="lower left", markerscale=4)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return True


def views_rows(rd: RunDir) -> list[list[Any]]:
    """views.json's views as the report's table rows."""
    vj = rd.path / "views.json"
    if not vj.is_file():
        return []
    rows = []
    for v in json.loads(vj.read_text())["views"]:
        T = v.get("T_base_camera")
        eye = "-" if T is None else ", ".join(f"{T[i][3]:.3f}" for i in range(3))
        rows.append(
            [
                v["index"],
                "used" if v["used"] else f"left out: {v['reason']}",
                eye,
                "-" if v.get("planned_gain_m2") is None else v["planned_gain_m2"],
                v["target_points"],
                v["nontarget_points"],
                v["perceive_ms"],
                v["fuse_ms"],
                "-" if v.get("scout_ms") is None else v["scout_ms"],
                v.get("exposed_ms", "-"),
            ]
        )
    return rows


def write_report(rd: RunDir, meta: dict[str, Any]) -> Path:
    tmp_png = rd.path / ".progress.png"
    has_progress = progress_png(rd, tmp_png)
    parts = [f"<h1>uvd run {html.escape(rd.run_id)}</h1>"]
    outcome = meta.get("outcome", "?")
    parts.append(f"<p class='outcome {html.escape(outcome.lower())}'>{html.escape(outcome)}</p>")
    parts.append(
        _table(
            [
                ["mode", meta.get("mode")],
                ["prompt", meta.get("prompt")],
                ["site / robot", f"{meta.get('site')} / {meta.get('robot')}"],
                ["config hash", meta.get("config_hash")],
                ["started", _when(meta.get("started"))],
                ["ended", _when(meta.get("ended"))],
                ["attempts", meta.get("attempts")],
                [
                    "cleaning points done",
                    f"{meta.get('points_done', 0)} of {meta.get('points_planned', 0)}",
                ],
                ["injected faults", ", ".join(meta.get("inject") or []) or "none"],
            ],
            ["", ""],
        )
    )
    faults = meta.get("faults") or []
    parts.append("<h2>Faults</h2>")
    parts.append(
        _table(
            [
                [
                    _when(f["time"]),
                    f["state"],
                    f["kind"],
                    f["detail"],
                    "-" if f.get("t_reached_s") is None else f"{f['t_reached_s']:.2f} s",
                ]
                for f in faults
            ],
            ["time", "state", "kind", "detail", "trajectory time"],
        )
        if faults
        else "<p>none</p>"
    )
    parts.append("<h2>Perception and cleaning points</h2>")
    parts.append(
        _img(
            rd.path / "perception" / "overlay.png",
            "target (green tint), non-target (red), buffer zone (yellow), "
            "cleaning points (green dots), removed by the buffer (red crosses)",
        )
    )
    if has_progress:
        parts.append(_img(tmp_png, "cleaning points done, not done, unreachable"))
    rows = views_rows(rd)
    if rows:
        vs = json.loads((rd.path / "views.json").read_text())
        parts.append("<h2>Views</h2>")
        parts.append(
            _table(
                rows,
                [
                    "view",
                    "",
                    "camera at (m)",
                    "planned gain (m^2)",
                    "target points",
                    "non-target points",
                    "perception (ms)",
                    "fusion (ms)",
                    "scout (ms)",
                    "waited in PERCEIVE (ms)",
                ],
            )
        )
        fu = vs.get("fusion") or {}
        parts.append(
            f"<p>fused: {fu.get('voxels', '-')} voxels of {vs.get('voxel_m', '-')} m, "
            f"{fu.get('target', '-')} target, {fu.get('nontarget', '-')} non-target "
            f"({fu.get('object', '-')} objects); unseen estimate "
            f"{vs.get('unseen_estimate_m2', '-')} m^2"
            + (
                f"; each view's perception during the move to the next (pipelined): "
                f"{vs['overhead_s_per_extra_view']} s per further view on top of its "
                "capture and move"
                if vs.get("pipelined") and vs.get("overhead_s_per_extra_view") is not None
                else ""
            )
            + "</p>"
        )
    tmp_views = rd.path / ".views.png"
    if views_png(rd, tmp_views):
        parts.append(
            _img(
                tmp_views,
                "from above: the fused cloud (target green, non-target grey, objects red) "
                "with each view's frustum on the target's plane (left out: dashed); the "
                "coverage map (each dose sample: under D/2 red, D/2 to D orange, "
                "at least D green, objects grey)",
            )
        )
    plans = sorted(p for p in rd.path.glob("plan*") if p.is_dir())
    for p in plans:
        parts.append(f"<h2>Plan: {html.escape(p.name)}</h2>")
        pj = p / "plan.json"
        if pj.is_file():
            d = json.loads(pj.read_text())
            parts.append(
                _table(
                    [
                        [
                            len(d["waypoints"]),
                            len(d["unreachable"]),
                            d["strokes"],
                            d["ordering"]["method"],
                            d["duration_s"],
                            d["lamp_on_s"],
                        ]
                    ],
                    [
                        "waypoints",
                        "unreachable",
                        "strokes",
                        "ordering",
                        "duration (s)",
                        "lamp on (s)",
                    ],
                )
            )
            if d["unreachable"]:
                parts.append(
                    _table(
                        [[u["point_index"], u["reason"]] for u in d["unreachable"]],
                        ["point", "why unreachable"],
                    )
                )
            if d.get("dose"):
                dz = d["dose"]
                parts.append("<h3>UV dose</h3>")
                parts.append(
                    _table(
                        [
                            [
                                dz["required_mJ_cm2"],
                                dz["target_area_m2"],
                                f"{100 * dz['covered_fraction']:.1f}%",
                                dz["overdose_mean"],
                                dz["overdose_max"],
                                dz["nontarget_max_mJ_cm2"],
                                dz["lamp_on_s"],
                                dz["lower_bound_s"],
                                dz["lamp_on_over_lower_bound"],
                            ]
                        ],
                        [
                            "required (mJ/cm^2)",
                            "target area (m^2)",
                            "area at >= required",
                            "overdose mean (x D)",
                            "overdose max (x D)",
                            "non-target max (mJ/cm^2)",
                            "lamp on (s)",
                            "lower bound (s)",
                            "lamp on / bound",
                        ],
                    )
                )
                parts.append(
                    _img(
                        p / "dose.png",
                        "dose over the target surface as a multiple of the required dose",
                    )
                )
            parts.append(
                _table([[k, v] for k, v in d["timings_ms"].items()], ["planning step", "ms"])
            )
        parts.append(
            _img(
                p / "plan.png",
                "joints and speeds against their limits (lamp on shaded), lamp path from above",
            )
        )
    cj = rd.path / "coverage.json"
    if cj.is_file():  # coverage against the free surface (app/coverage.py)
        from app.coverage import report_tables

        parts.append("<h2>Coverage of the free surface</h2>")
        for head, rows in report_tables(json.loads(cj.read_text())):
            parts.append(_table(rows, head))
    for h in meta.get("history", []):
        parts.append(
            f"<h2>Attempt {h['attempt']}: {html.escape(h['outcome'])} in {h['wall_s']} s</h2>"
        )
        parts.append(
            _table(
                [[k, v] for k, v in h.get("stages_s", {}).items()], ["state", "time in state (s)"]
            )
        )
        if h.get("stage_ms"):
            parts.append(_table([[k, v] for k, v in h["stage_ms"].items()], ["stage", "ms"]))
        if h.get("stream"):
            s = h["stream"]
            parts.append(
                _table(
                    [
                        [
                            s["cycles"],
                            s["late_cycles"],
                            round(s["period_ms_p50"], 3),
                            round(s["period_ms_p99"], 3),
                            round(s["period_ms_max"], 3),
                        ]
                    ],
                    ["servo cycles", "late (> 4 ms)", "period p50 (ms)", "p99", "max"],
                )
            )
        if h.get("lamp_output_off_after") is not None:
            lamp = "off" if h["lamp_output_off_after"] else "ON"
            parts.append(f"<p>lamp output at the end (read from the controller): {lamp}</p>")
        if "lamp_off_rtde" in h:
            rb = h["lamp_off_rtde"]
            lamp = "not readable" if rb is None else ("off" if rb else "ON")
            parts.append(f"<p>lamp output read back over RTDE at the end: {lamp}</p>")
            rows = [
                [r.get("where", ""), {True: "off", False: "ON", None: "not read"}[r.get("off")]]
                for r in h.get("lamp_readback", [])
            ]
            if rows:
                parts.append(_table(rows, ["lamp read-back", "output"]))
        if h.get("preflight") and h["preflight"].get("problems"):
            parts.append(
                _table([[p] for p in h["preflight"]["problems"]], ["preflight: failed item"])
            )
        parts.append(
            _table(
                [
                    [_when(t["time"]), t["src"], t["dst"], t["reason"]]
                    for t in h.get("transitions", [])
                ],
                ["time", "from", "to", "reason"],
            )
        )
    log = rd.path / "log.txt"
    if log.is_file():
        parts.append("<h2>Log</h2><pre>" + html.escape(log.read_text()[-20000:]) + "</pre>")
    style = (
        "body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:.5em 0}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:left;font-size:90%}"
        "img{max-width:100%}"
        ".outcome{font-size:150%;font-weight:bold}.done{color:#1a9850}.fault,.aborted{color:#d73027}"
        "pre{background:#f6f6f6;padding:8px;font-size:80%;overflow-x:auto}.missing{color:#888}"
    )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>uvd run {html.escape(rd.run_id)}</title>"
        f"<style>{style}</style></head><body>{''.join(parts)}</body></html>\n"
    )
    out = rd.path / "report.html"
    atomic_write(out, page)
    tmp_png.unlink(missing_ok=True)
    tmp_views.unlink(missing_ok=True)
    return out
