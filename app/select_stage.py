"""The selection stage of a run: perception's clouds -> cleaning points, timed and drawn."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig
from app.perceive import PerceptionResult
from perception.clouds import object_flags
from perception.vocabulary import kind_of
from selection.config import SelectionConfig
from selection.pipeline import CloudIn, Selection, select_cleaning_points

CSV_HEADER = "x,y,z,nx,ny,nz"


def camera_origin(result: PerceptionResult) -> NDArray[np.float64]:
    """The camera centre in the clouds' frame."""
    t = result.frame.T_base_camera
    return np.zeros(3) if t is None else np.asarray(t)[:3, 3].copy()


def select(result: PerceptionResult, cfg: UvdConfig) -> tuple[Selection, float]:
    """Cleaning points of a perception result, and the milliseconds it took."""
    f = result.frame
    t0 = time.perf_counter()
    sc = cfg.selection
    flags = (
        object_flags(
            result.nontarget_cloud,
            result.target_cloud,
            result.masks.object_mask,
            sc.object_min_height_m,
            sc.buffer,
        )
        if sc.buffer_from == "objects"
        else None
    )
    sel = select_cleaning_points(
        CloudIn(result.target_cloud.points, result.target_cloud.pixel_index),
        CloudIn(result.nontarget_cloud.points, result.nontarget_cloud.pixel_index),
        (f.height, f.width),
        camera_origin(result),
        f.intrinsics.fx,
        sc,
        flags,
    )
    if sc.rail_tops and kind_of(cfg.run.prompt) == "rail":
        sel = rail_selection(sel, result, sc)
    elif cfg.planning.dose.surface == "segmented":
        sel = dataclasses.replace(sel, dose_points=dose_points(result, cfg))
    return sel, (time.perf_counter() - t0) * 1e3


def rail_selection(sel: Selection, result: PerceptionResult, sc: SelectionConfig) -> Selection:
    """``sel`` (Algorithm 1's, for its non-target points and buffer) with the cleaning
    points laid along the rail's top bar instead (selection/rail.py), the buffer applied to
    them from the object points less those on the bar's own faces (``nontarget_down``
    without them: the planner's lamp-off rule keeps to the same points); the dose's surface
    is the bar's top face."""
    from selection.kernels import take_within
    from selection.rail import ON_BAR_M, rail_tops
    from selection.voxels import outside_buffer

    tc = result.target_cloud
    origin = np.asarray(sc.reach_origin_m, np.float64)
    t_idx, tp, tpix = take_within(
        np.asarray(tc.points, np.float64), np.asarray(tc.pixel_index), origin, sc.max_reach_m
    )
    rt = rail_tops(tp, sc.voxel_target_m)
    cand = tp[rt.chosen]
    nt = np.asarray(sel.nontarget_down, np.float64).reshape(-1, 3)
    own = rt.on_bar(nt, ON_BAR_M)  # the bar's own faces, marked by an object box over it
    ok = outside_buffer(cand, nt[~own], sc.buffer)
    off = np.setdiff1d(np.arange(len(cand)), ok)
    counts = dict(
        sel.counts,
        rail_bins=rt.bins,
        rail_tops=len(cand),
        rail_own_faces=int(own.sum()),
        cleaning_points=len(ok),
    )
    return dataclasses.replace(
        sel,
        nontarget_down=nt[~own],
        points=cand[ok],
        normals=rt.normals[ok],
        target_index=t_idx[rt.chosen[ok]],
        pixel_index=tpix[rt.chosen[ok]],
        removed_by_buffer=cand[off],
        removed_pixel_index=tpix[rt.chosen[off]],
        counts=counts,
        dose_points=tp[rt.top_face] if len(rt.top_face) else None,
    )


def dose_points(result: PerceptionResult, cfg: UvdConfig) -> NDArray[np.float64] | None:
    """The target cloud and the rim the mask algebra's erosion cut off, held to the target's
    plane (selection/dose_surface.py); None when there is no rim to add (a target that is
    not a plane, or a result without one)."""
    from selection.dose_surface import hold_to_plane

    rim = result.rim_points
    if rim is None or not len(rim):
        return None
    target = np.asarray(result.target_cloud.points, np.float64)
    keep = hold_to_plane(np.asarray(rim, np.float64), target)
    return np.vstack([target, rim[keep]]) if keep.any() else None


def write_selection(out: Any, sel: Selection) -> None:
    """``cleaning_points.csv`` and ``buffer_points.npy`` (the down-sampled points the buffer
    was taken from: with ``selection.buffer_from: objects`` the objects only; the lamp is off
    near them and their dose is the spill) into ``out`` (an OutputDir)."""
    out.path("cleaning_points.csv").write_text(cleaning_points_csv(sel))
    np.save(out.path("buffer_points.npy"), np.asarray(sel.nontarget_down, np.float64))
    if sel.dose_points is not None:  # the dose's surface (planning.dose.surface: segmented)
        np.save(out.path("dose_points.npy"), np.asarray(sel.dose_points, np.float64))


def dose_surface_points(folder: Path) -> NDArray[np.float64]:
    """The surface a perception folder's plan doses: ``dose_points.npy`` (the target with the
    rim its erosion cut off), or the target cloud where there is none (planning.dose.surface:
    eroded, a fused result, or a folder written before it existed)."""
    f = folder / "dose_points.npy"
    tc = np.load(f if f.is_file() else folder / "target_points.npy")
    out: NDArray[np.float64] = np.asarray(tc, np.float64)[np.isfinite(tc).all(axis=1)]
    return out


def buffer_points(folder: Path) -> NDArray[np.float64]:
    """The buffer's points of a perception folder: ``buffer_points.npy``, or for a folder
    written before it existed every non-target point (the paper's rule)."""
    f = folder / "buffer_points.npy"
    nt = np.load(f if f.is_file() else folder / "nontarget_points.npy")
    out: NDArray[np.float64] = np.asarray(nt, np.float64)[np.isfinite(nt).all(axis=1)]
    return out


def cleaning_points_csv(sel: Selection) -> str:
    rows = [CSV_HEADER]
    for p, n in zip(sel.points, sel.normals, strict=True):
        rows.append(",".join(f"{v:.6f}" for v in (*p, *n)))
    return "\n".join(rows) + "\n"


def draw_selection(
    overlay_bgr: NDArray[np.uint8], result: PerceptionResult, sel: Selection, buffer_m: float
) -> NDArray[np.uint8]:
    """The paper's Fig. 6 look: the buffer zone on the target (yellow), cleaning points (green
    dots, ringed), candidates the buffer removed (small red crosses)."""
    img = overlay_bgr.copy()
    f = result.frame
    tc = result.target_cloud
    if len(tc) and len(sel.nontarget_down):
        from scipy.spatial import cKDTree

        d, _ = cKDTree(sel.nontarget_down).query(tc.points, k=1, distance_upper_bound=buffer_m)
        near = tc.pixel_index[d < buffer_m]
        flat = np.zeros(f.height * f.width, bool)
        flat[near] = True
        zone = flat.reshape(f.height, f.width)
        img[zone] = (img[zone] * 0.45 + np.array([0, 220, 255]) * 0.55).astype(np.uint8)
    w = f.width
    for pix in sel.removed_pixel_index:
        v, u = divmod(int(pix), w)
        cv2.drawMarker(img, (u, v), (0, 0, 230), cv2.MARKER_TILTED_CROSS, 8, 2, cv2.LINE_AA)
    for pix in sel.pixel_index:
        v, u = divmod(int(pix), w)
        cv2.circle(img, (u, v), 5, (255, 255, 255), -1, cv2.LINE_AA)
        cv2.circle(img, (u, v), 4, (0, 170, 0), -1, cv2.LINE_AA)
    return img
