"""The paper's Algorithm 1 as one call, fast path; and the same steps with Open3D's calls.

Steps: reach filter on both clouds (the non-target one out to reach + buffer); statistical
outlier removal on the target only; voxel grids keeping the real point nearest each centroid
(v_t on the target, v_nt on the non-target); removal of every target candidate closer than
the buffer (v_t) to any down-sampled non-target point; a normal at each kept point from the
full-resolution target cloud, oriented toward the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from selection.config import SelectionConfig
from selection.normals import normals_at
from selection.outliers import sor_decide, sor_exact_means, sor_image
from selection.kernels import take_within
from selection.voxels import outside_buffer, voxel_anchor, voxel_nearest_to_centroid
from uvd.errors import SelectionError


@dataclass(frozen=True)
class CloudIn:
    """A cloud as perception gives it: points (N, 3) metres and their pixel indices (N,)."""

    points: NDArray[np.float64]
    pixel_index: NDArray[np.int64]

    def __post_init__(self) -> None:
        p, i = np.asarray(self.points), np.asarray(self.pixel_index)
        if p.ndim != 2 or p.shape[1] != 3:
            raise SelectionError(f"a cloud must be N x 3, got shape {p.shape}")
        if i.shape != (p.shape[0],):
            raise SelectionError(
                f"pixel_index must have one entry per point, got {i.shape} for {p.shape[0]} points"
            )
        object.__setattr__(self, "points", p.astype(np.float64, copy=False))
        object.__setattr__(self, "pixel_index", i.astype(np.int64, copy=False))


@dataclass(frozen=True)
class Selection:
    """Cleaning points and what led to them.

    Attributes:
        points: (M, 3) cleaning points, a subset of the input target points.
        normals: (M, 3) unit normals toward the camera.
        target_index: (M,) indices of the cleaning points into the input target cloud.
        pixel_index: (M,) their pixels.
        nontarget_down: (K, 3) the down-sampled non-target points the buffer was taken from.
        removed_by_buffer: (B, 3) target voxel points the buffer removed.
        removed_pixel_index: (B,) their pixels.
        counts: points after each step.
    """

    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    target_index: NDArray[np.int64]
    pixel_index: NDArray[np.int64]
    nontarget_down: NDArray[np.float64]
    removed_by_buffer: NDArray[np.float64]
    removed_pixel_index: NDArray[np.int64]
    counts: dict[str, int] = field(default_factory=dict)
    #: the corner of the target's voxel grid (voxel_cells(points, v_t, lo) are its voxels)
    target_grid_lo: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    #: the surface the dose is computed over (selection/dose_surface.py), None: the target
    #: cloud the points were chosen from
    dose_points: NDArray[np.float64] | None = None


def _empty(nt_down: NDArray[np.float64], counts: dict[str, int]) -> Selection:
    z3, zi = np.zeros((0, 3)), np.zeros(0, np.int64)
    return Selection(z3, z3.copy(), zi, zi.copy(), nt_down, z3.copy(), zi.copy(), counts)


def select_cleaning_points(
    target: CloudIn,
    nontarget: CloudIn,
    shape: tuple[int, int],
    camera_origin: NDArray[np.float64],
    focal_px: float,
    cfg: SelectionConfig,
    nontarget_is_object: NDArray[np.bool_] | None = None,
) -> Selection:
    """Algorithm 1 by the fast path (``cfg.sor_method``: 'image' or 'exact').

    ``nontarget_is_object`` (one flag per non-target point): with ``cfg.buffer_from``
    'objects', the buffer (and ``Selection.nontarget_down``) is taken from the flagged points
    only, the rest being context; None, or 'nontarget-mask', takes it from every point."""
    h, w = shape
    if cfg.buffer_from == "objects" and nontarget_is_object is not None:
        flags = np.asarray(nontarget_is_object, bool)
        if flags.shape != (len(nontarget.points),):
            raise SelectionError(
                f"nontarget_is_object must have one flag per non-target point, got "
                f"{flags.shape} for {len(nontarget.points)} points"
            )
        nontarget = CloudIn(nontarget.points[flags], nontarget.pixel_index[flags])
    for name, c in (("target", target), ("nontarget", nontarget)):
        if len(c.pixel_index) and (c.pixel_index.min() < 0 or c.pixel_index.max() >= h * w):
            raise SelectionError(
                f"{name} pixel_index out of the {w}x{h} frame (allowed 0 to {h * w - 1})"
            )
    origin = np.asarray(cfg.reach_origin_m, np.float64)
    # finite and within reach; non-target points count up to reach + buffer: an object just
    # out of reach still keeps cleaning points a buffer away (the paper's reach filter on
    # both clouds would drop it)
    t_idx, tp, tpix = take_within(target.points, target.pixel_index, origin, cfg.max_reach_m)
    _, nt_pts, _ = take_within(
        nontarget.points, nontarget.pixel_index, origin, cfg.max_reach_m + cfg.buffer
    )
    counts = {
        "target_in": len(target.points),
        "nontarget_in": len(nontarget.points),
        "target_in_reach": len(t_idx),
        "nontarget_in_reach": len(nt_pts),
    }
    nt_down = (
        nt_pts[voxel_nearest_to_centroid(nt_pts, cfg.voxel_nontarget_m)]
        if len(nt_pts)
        else np.zeros((0, 3))
    )
    counts["nontarget_down"] = len(nt_down)
    if len(t_idx) == 0:
        counts.update(target_inliers=0, target_down=0, cleaning_points=0)
        return _empty(nt_down, counts)

    grid_lo = voxel_anchor(
        tp, cfg.voxel_target_m
    )  # before outlier removal: one grid for both paths
    if cfg.sor_method == "exact":
        inl = sor_decide(sor_exact_means(tp, cfg.sor_nb_neighbors), cfg.sor_std_ratio)
    else:
        inl = sor_image(
            tp,
            tpix,
            shape,
            cfg.sor_nb_neighbors,
            cfg.sor_std_ratio,
            camera_origin,
            radius_px=cfg.sor_window_px,
            refine_band=cfg.sor_refine_band,
            calib_samples=cfg.sor_calib_samples,
            seed=cfg.seed,
        )
    counts["target_inliers"] = int(np.count_nonzero(inl))
    if counts["target_inliers"] == 0:
        counts.update(target_down=0, cleaning_points=0)
        return _empty(nt_down, counts)
    down = voxel_nearest_to_centroid(tp, cfg.voxel_target_m, grid_lo, mask=inl)  # indices into tp
    counts["target_down"] = len(down)
    ok = outside_buffer(tp[down], nt_down, cfg.buffer)
    removed = np.setdiff1d(np.arange(len(down)), ok)
    chosen = down[ok]
    counts["cleaning_points"] = len(chosen)
    normals = normals_at(
        tp,
        tpix,
        shape,
        chosen,
        cfg.normal_radius_m,
        focal_px,
        np.asarray(camera_origin, np.float64),
        cfg.normal_max_window_px,
        mask=inl,
    )
    return Selection(
        points=tp[chosen],
        normals=normals,
        target_index=t_idx[chosen],
        pixel_index=tpix[chosen],
        nontarget_down=nt_down,
        removed_by_buffer=tp[down[removed]],
        removed_pixel_index=tpix[down[removed]],
        counts=counts,
        target_grid_lo=grid_lo,
    )


def select_open3d(
    target: CloudIn, nontarget: CloudIn, camera_origin: NDArray[np.float64], cfg: SelectionConfig
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The same steps written as a user would with Open3D's own calls, doing uvd's work:
    the reference of ``uvd bench selection`` and of the exact path's tests.

    Reach filter, Open3D's ``remove_statistical_outlier``, its voxel grid (with uvd's grid
    corner; each voxel keeps the real point nearest its centroid), the buffer by
    ``compute_point_cloud_distance``; then, as uvd does, normals at the chosen points only
    (not ``estimate_normals`` over every inlier, which is far more work than uvd does).

    Returns the indices of the cleaning points into the input target cloud and their normals.
    """
    import open3d as o3d

    origin = np.asarray(cfg.reach_origin_m, np.float64)

    def reach(c: CloudIn, margin: float) -> NDArray[np.int64]:
        r = np.linalg.norm(c.points - origin, axis=1)
        ok = np.isfinite(c.points).all(axis=1) & (r <= cfg.max_reach_m + margin)
        return np.flatnonzero(ok)

    def down_nearest(
        pcd: o3d.geometry.PointCloud, v: float, lo: NDArray[np.float64]
    ) -> NDArray[np.int64]:
        # uvd's grid corner (see selection.voxels), given to Open3D's own call
        _, _, traces = pcd.voxel_down_sample_and_trace(
            v, lo, np.asarray(pcd.get_max_bound()) + v, False
        )
        pts = np.asarray(pcd.points)
        members = [np.asarray(t) for t in traces]
        flat = np.concatenate(members)
        owner = np.repeat(np.arange(len(members)), [len(m) for m in members])
        cent = (
            np.stack([np.bincount(owner, pts[flat, c]) for c in range(3)], 1)
            / np.bincount(owner)[:, None]
        )
        d = ((pts[flat] - cent[owner]) ** 2).sum(axis=1)
        order = np.lexsort((flat, d, owner))
        first = np.r_[True, owner[order][1:] != owner[order][:-1]]
        return np.sort(flat[order][first])  # select_by_index keeps the cloud's order

    t_idx, nt_idx = reach(target, 0.0), reach(nontarget, cfg.buffer)
    if len(t_idx) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    tp = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target.points[t_idx]))
    _, inl_list = tp.remove_statistical_outlier(
        nb_neighbors=cfg.sor_nb_neighbors, std_ratio=cfg.sor_std_ratio
    )
    inl = np.asarray(inl_list, np.int64)
    # open3d's stub says Sequence[SupportsInt]; its binding takes an int64 array as well
    tin = tp.select_by_index(inl)  # type: ignore[arg-type]  # open3d stub: no ndarray
    down = down_nearest(
        tin, cfg.voxel_target_m, voxel_anchor(target.points[t_idx], cfg.voxel_target_m)
    )
    tdown = tin.select_by_index(down)  # type: ignore[arg-type]  # open3d stub: no ndarray
    if len(nt_idx):
        ntp = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(nontarget.points[nt_idx]))
        ntdown = ntp.select_by_index(
            down_nearest(  # type: ignore[arg-type]  # open3d stub: no ndarray
                ntp,
                cfg.voxel_nontarget_m,
                voxel_anchor(nontarget.points[nt_idx], cfg.voxel_nontarget_m),
            )
        )
        dist = np.asarray(tdown.compute_point_cloud_distance(ntdown))
        ok = np.flatnonzero(dist >= cfg.buffer)
    else:
        ok = np.arange(len(down))
    chosen = down[ok]
    # the normals at the chosen points only, as uvd computes them (its pixel window samples
    # the same ball): every inlier within normal_radius_m by an Open3D KD-tree, the
    # covariance's least-variance direction, turned toward the camera; the direction toward
    # the camera where fewer than 3 neighbours are found
    cam = np.asarray(camera_origin, np.float64)
    pts = np.asarray(tin.points)
    tree = o3d.geometry.KDTreeFlann(tin)
    normals = np.empty((len(chosen), 3))
    for i, j in enumerate(chosen):
        view = cam - pts[j]
        view /= max(float(np.linalg.norm(view)), 1e-12)
        n, nb, _ = tree.search_radius_vector_3d(pts[j], cfg.normal_radius_m)
        if n < 3:
            normals[i] = view
            continue
        _, vecs = np.linalg.eigh(np.cov(pts[np.asarray(nb)].T, bias=True))
        normals[i] = vecs[:, 0] if vecs[:, 0] @ view >= 0 else -vecs[:, 0]
    return t_idx[inl[chosen]], normals
