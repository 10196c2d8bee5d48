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
    if cfg.planning.dose.surface == "segmented":
        sel = dataclasses.replace(sel, dose_points=dose_points(result, cfg))
    return sel, (time.perf_counter() - t0) * 1e3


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
