"""Cleaning points on a rail's top (a bed's side rail, a handrail, a grab bar).

Algorithm 1 treats its target as a surface: 70 mm voxels' centroids with normals from the
points around them. On a 30 to 40 mm bar that surface is the bar's front face as the camera
sees it, the normals blend across the bar's upper edge, and the lamp faces the front
(measured on the bed-rail scene: 14 % of the bars' tops at D, docs/multiview.md). What hands
hold and what a lamp above can reach is the top. So for a rail-like target the cleaning
points are laid along the bar's top instead:

* the bar's axis: the principal direction of the target's points in the horizontal plane;
* along it, bins of ``spacing_m`` (the paper's v_t); in each, the top is the 98th
  percentile of the points' heights, and the top face the points within ``band_m`` under it;
* only the highest bar: a bin whose top lies more than ``drop_m`` under the median of the
  bins' tops is a lower bar or a post seen past the top bar's end; a lamp does not fit
  between two bars of a rail (170 mm apart on the simulated bed), so they are not planned;
* each bin's cleaning point is the top-face point nearest the face's centroid (a real point,
  as Algorithm 1's), its normal straight up: a rail is level, and a normal estimated across
  a 30 mm face is mostly the edge's blend.

Object points on the bar's own faces (:meth:`RailTops.on_bar`: within ``ON_BAR_M`` of its
cross-section) are the bar: an object box a view drew over the bar (a low view along the
rail drew them over most of it: 237 of the front face's points in one view of the dry run
of 2026-12-25) marks the bar's pixels non-target, and with them as the buffer's points 18
of the 26 points along the bar went. A tube draped over the bar stands proud of its faces by
its thickness and keeps its buffer; something flush with the bar (within ``ON_BAR_M``) is
not told from the bar, as the geometric detector's own bar rule does not either.

The top faces' points are also the dose's surface (what the planner doses to D). The bar's
sides get only grazing light from a lamp above; a rail whose sides must be dosed needs a
pass along each side, not made here. Pure computation: numpy arrays in the base frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

#: a bin's top: this percentile of its points' heights (stray points above do not set it)
TOP_PERCENTILE = 98.0
#: object points this near the top bar's cross-section are the bar's own faces (m)
ON_BAR_M = 0.004


@dataclass(frozen=True)
class RailTops:
    """Where the cleaning points of a rail go (indices into the points given)."""

    chosen: NDArray[np.int64]  # (M,) one point per bin of the top bar, along its axis
    normals: NDArray[np.float64]  # (M, 3) straight up
    top_face: NDArray[np.int64]  # (K,) every point of the bins' top faces
    axis: NDArray[np.float64]  # (3,) the bar's horizontal direction (unit)
    bins: int  # bins with points, before the lower ones were dropped
    #: the top bar's cross-section: its top's height, its centre across the axis (the
    #: horizontal offset along ``across``) and its half-width, m (:meth:`on_bar`)
    level: float = 0.0
    across: NDArray[np.float64] = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    centre: float = 0.0
    half_width: float = 0.0
    span: tuple[float, float] = (0.0, 0.0)  # along the axis (offsets along ``axis``)

    def on_bar(self, pts: NDArray[np.float64], margin_m: float) -> NDArray[np.bool_]:
        """Which of ``pts`` lie on the top bar's own faces: within ``margin_m`` of its
        cross-section (across its axis, and not above its top), along its span. A thing
        draped over the bar stands proud of those faces by its thickness."""
        p = np.asarray(pts, np.float64).reshape(-1, 3)
        if not len(self.chosen):
            return np.zeros(len(p), bool)
        t = p[:, :2] @ self.across[:2] - self.centre
        s = p[:, :2] @ self.axis[:2]
        return (
            (np.abs(t) <= self.half_width + margin_m)
            & (p[:, 2] <= self.level + margin_m)
            & (s >= self.span[0] - margin_m)
            & (s <= self.span[1] + margin_m)
        )


def rail_tops(
    points: NDArray[np.float64],
    spacing_m: float,
    band_m: float = 0.012,
    drop_m: float = 0.03,
    min_points: int = 20,
) -> RailTops:
    """The top bar's cleaning points of a rail's target ``points`` (N, 3), one per
    ``spacing_m`` along its axis (module docstring); bins of fewer than ``min_points`` points
    are skipped (a stray patch is no bar)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    none = np.zeros(0, np.int64)
    ok = np.flatnonzero(np.isfinite(p).all(axis=1))
    if len(ok) < min_points:
        return RailTops(none, np.zeros((0, 3)), none, np.array([0.0, 1.0, 0.0]), 0)
    q = p[ok]
    xy = q[:, :2] - q[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy[:: max(1, len(xy) // 20000)], full_matrices=False)
    a = vt[0] / np.linalg.norm(vt[0])
    s = xy @ a
    cell = np.floor((s - s.min()) / spacing_m).astype(np.int64)
    order = np.argsort(cell, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(cell[order]) != 0])
    ends = np.r_[starts[1:], len(order)]
    tops, faces = [], []
    for b0, b1 in zip(starts, ends, strict=True):
        members = order[b0:b1]
        if len(members) < min_points:
            continue
        z = q[members, 2]
        top = float(np.percentile(z, TOP_PERCENTILE))
        face = members[(z >= top - band_m) & (z <= top + band_m)]
        if len(face):
            tops.append(top)
            faces.append(face)
    bins = len(faces)
    if not bins:
        return RailTops(none, np.zeros((0, 3)), none, np.array([a[0], a[1], 0.0]), 0)
    level = float(np.median(tops))
    chosen, top_face = [], []
    for top, face in zip(tops, faces, strict=True):
        if top < level - drop_m:
            continue
        c = q[face].mean(axis=0)
        chosen.append(face[int(np.argmin(np.linalg.norm(q[face] - c, axis=1)))])
        top_face.append(face)
    idx = ok[np.array(chosen, np.int64)]
    normals = np.tile([0.0, 0.0, 1.0], (len(idx), 1))
    face_all = np.concatenate(top_face)
    b = np.array([-a[1], a[0]])
    tf = q[face_all, :2] @ b
    lo, hi = np.percentile(tf, [2.0, 98.0])
    sq = q[face_all, :2] @ a
    return RailTops(
        idx,
        normals,
        ok[face_all],
        np.array([a[0], a[1], 0.0]),
        bins,
        level,
        np.array([b[0], b[1], 0.0]),
        float(lo + hi) / 2,
        float(hi - lo) / 2,
        (float(sq.min()), float(sq.max())),
    )
