"""Several views' masks fused into one base-frame voxel map (issue 21).

Each view adds its target and non-target points (base frame). At :meth:`VoxelMap.fuse`
every voxel that any view put a point in gets three votes, counted over the views:

* **target** and **non-target**: the views with at least one target (non-target) point in it;
* **seen-free**: the views that looked through it: its centre projects into that view's depth
  image, and the depth measured there is farther than the voxel by more than
  ``free_margin_m`` (the view saw what lies behind it, so nothing stands there for it).

The rule: a voxel any view saw as non-target stays **non-target** (an object seen in one view
only keeps its buffer: the other views may have seen it from where it was hidden or cut off);
otherwise it is **target** where its target votes outnumber its seen-free votes (the target
votes win among the views that saw it); else it is dropped (a stray depth pixel another view
saw through). A voxel's point is the mean of the points that fell in it; its colour the mean
of theirs; ``object``: a view's object mask (a detection) held one of its non-target points.

A compiled map was not needed: the votes are a sort (``np.unique``) over every view's points
and one projection of the voxel centres per view; docs/multiview.md has the measurement
against Open3D's tensor VoxelBlockGrid.

Selection works on clouds that come from an image (their pixels give neighbours and range);
:func:`virtual_view` renders the fused voxels into one pinhole image from the first view's
direction, a pixel about half a voxel at the target's range, each pixel holding the
nearest voxel, so the fused clouds go through selection as one frame's do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from perception.clouds import Cloud
from perception.masks import MaskSet
from uvd.frame import CameraIntrinsics, RgbdFrame

#: voxel labels in :class:`Fused`
DROPPED, TARGET, NONTARGET = 0, 1, 2
#: the virtual image's pixel, as a share of a voxel at the target's range
PIXEL_PER_VOXEL = 0.5
#: the virtual image's largest side (px): a larger extent gets larger pixels
MAX_SIDE_PX = 2000


@dataclass(frozen=True)
class Observation:
    """One view's perception in the base frame. target (N, 3) and nontarget (M, 3) points,
    m; their colours (N, 3) / (M, 3) uint8; nontarget_object (M,) bool: in the view's object
    mask; depth_m (H, W) float32 with NaN where invalid, taken at ``T_base_camera`` (4, 4)
    through ``intrinsics``."""

    target: NDArray[np.float64]
    target_rgb: NDArray[np.uint8]
    nontarget: NDArray[np.float64]
    nontarget_rgb: NDArray[np.uint8]
    nontarget_object: NDArray[np.bool_]
    depth_m: NDArray[np.float32]
    T_base_camera: NDArray[np.float64]
    intrinsics: CameraIntrinsics


@dataclass(frozen=True)
class Fused:
    """The fused map, one row per voxel: points (V, 3) m, rgb (V, 3) uint8, label (V,) int8
    (DROPPED / TARGET / NONTARGET), votes_target / votes_nontarget / votes_free (V,) int16,
    object (V,) bool, voxel_m."""

    points: NDArray[np.float64]
    rgb: NDArray[np.uint8]
    label: NDArray[np.int8]
    votes_target: NDArray[np.int16]
    votes_nontarget: NDArray[np.int16]
    votes_free: NDArray[np.int16]
    object: NDArray[np.bool_]
    voxel_m: float
    views: int

    def counts(self) -> dict[str, int]:
        return {
            "voxels": len(self.label),
            "target": int(np.count_nonzero(self.label == TARGET)),
            "nontarget": int(np.count_nonzero(self.label == NONTARGET)),
            "dropped": int(np.count_nonzero(self.label == DROPPED)),
            "object": int(np.count_nonzero(self.object & (self.label == NONTARGET))),
            "views": self.views,
        }


@dataclass
class VoxelMap:
    """Views added one at a time (:meth:`add`), voted once (:meth:`fuse`)."""

    voxel_m: float
    free_margin_m: float = 0.01
    observations: list[Observation] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.voxel_m > 0:
            raise ValueError(f"voxel_m must be > 0, got {self.voxel_m}")

    def add(self, obs: Observation) -> int:
        """Add one view; returns its index."""
        self.observations.append(obs)
        return len(self.observations) - 1

    def fuse(self) -> Fused:
        obs = self.observations
        v = self.voxel_m
        pts, rgb, view, kind, objf = [], [], [], [], []
        for i, o in enumerate(obs):
            for p, c, k, f in (
                (o.target, o.target_rgb, TARGET, np.zeros(len(o.target), bool)),
                (o.nontarget, o.nontarget_rgb, NONTARGET, np.asarray(o.nontarget_object, bool)),
            ):
                p = np.asarray(p, np.float64)
                ok = np.isfinite(p).all(axis=1)
                pts.append(p[ok])
                rgb.append(np.asarray(c, np.uint8)[ok])
                view.append(np.full(int(ok.sum()), i, np.int64))
                kind.append(np.full(int(ok.sum()), k, np.int8))
                objf.append(f[ok])
        if not obs or not sum(len(p) for p in pts):
            z = np.zeros(0, np.int16)
            return Fused(
                np.zeros((0, 3)),
                np.zeros((0, 3), np.uint8),
                np.zeros(0, np.int8),
                z,
                z.copy(),
                z.copy(),
                np.zeros(0, bool),
                v,
                len(obs),
            )
        P = np.concatenate(pts)
        C = np.concatenate(rgb).astype(np.float64)
        W = np.concatenate(view)
        K = np.concatenate(kind)
        F = np.concatenate(objf)
        ijk = np.floor(P / v).astype(np.int64)
        ijk -= ijk.min(axis=0)
        span = ijk.max(axis=0) + 1
        if float(np.prod(span.astype(np.float64))) < 2.0**62:  # one int64 key: a 1-D sort
            key = (ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]
            _, inv = np.unique(key, return_inverse=True)
        else:
            _, inv = np.unique(ijk, axis=0, return_inverse=True)
        inv = inv.ravel()
        nv = int(inv.max()) + 1
        cnt = np.bincount(inv, minlength=nv).astype(np.float64)
        mean = np.stack([np.bincount(inv, P[:, d], nv) for d in range(3)], axis=1) / cnt[:, None]
        col = np.stack([np.bincount(inv, C[:, d], nv) for d in range(3)], axis=1) / cnt[:, None]

        def views_voting(sel: NDArray[np.bool_]) -> NDArray[np.int16]:
            pair = np.unique(inv[sel] * len(obs) + W[sel])  # one vote per (voxel, view)
            return np.bincount(pair // len(obs), minlength=nv).astype(np.int16)

        vt = views_voting(K == TARGET)
        vn = views_voting(K == NONTARGET)
        obj = np.bincount(inv[F], minlength=nv) > 0
        had = np.zeros((nv, len(obs)), bool)
        had[inv, W] = True
        vf = np.zeros(nv, np.int16)
        for i, o in enumerate(obs):
            vf += (self._seen_through(mean, o) & ~had[:, i]).astype(np.int16)
        label = np.full(nv, DROPPED, np.int8)
        label[vn > 0] = NONTARGET
        label[(vn == 0) & (vt > vf)] = TARGET
        return Fused(
            mean, np.clip(col, 0, 255).astype(np.uint8), label, vt, vn, vf, obj, v, len(obs)
        )

    def _seen_through(self, centres: NDArray[np.float64], o: Observation) -> NDArray[np.bool_]:
        """Which voxels ``o`` looked through: measured depth beyond the voxel's by more than
        the margin (and a voxel, for the voxel's own extent)."""
        T = np.asarray(o.T_base_camera, np.float64)
        k = o.intrinsics
        p = (centres - T[:3, 3]) @ T[:3, :3]
        z = p[:, 2]
        front = z > 1e-3
        zs = np.where(front, z, 1.0)
        u = np.rint(k.fx * p[:, 0] / zs + k.cx).astype(np.int64)
        vv = np.rint(k.fy * p[:, 1] / zs + k.cy).astype(np.int64)
        inside = front & (u >= 0) & (u < k.width) & (vv >= 0) & (vv < k.height)
        out = np.zeros(len(centres), bool)
        idx = np.flatnonzero(inside)
        d = np.asarray(o.depth_m, np.float64)[vv[idx], u[idx]]
        with np.errstate(invalid="ignore"):
            out[idx] = np.isfinite(d) & (d > z[idx] + self.free_margin_m + self.voxel_m)
        return out


@dataclass(frozen=True)
class VirtualView:
    """The fused voxels as one frame: the frame (colour, depth, a pinhole, its pose), its
    masks, the two clouds (their pixels in this frame), and how many voxels another voxel
    hid in it (a pixel holds the nearest)."""

    frame: RgbdFrame
    masks: MaskSet
    target_cloud: Cloud
    nontarget_cloud: Cloud
    hidden: int


def virtual_view(fused: Fused, T_first: NDArray[np.float64]) -> VirtualView:
    """Render ``fused``'s kept voxels (target, non-target) into one image looking along the
    first view's optical axis (``T_first``: its T_base_camera) from its distance to the
    voxels' centroid, pixels :data:`PIXEL_PER_VOXEL` of a voxel there (foreshortened and
    farther parts of the surface put several voxels in one pixel: the nearest is kept)."""
    keep = np.flatnonzero(fused.label != DROPPED)
    T0 = np.asarray(T_first, np.float64)
    pts = fused.points[keep]
    R = T0[:3, :3]
    if len(pts):
        c = pts.mean(axis=0)
        dist = max(float((c - T0[:3, 3]) @ R[:, 2]), 0.3)
        eye = c - dist * R[:, 2]
    else:
        dist, eye = 1.0, T0[:3, 3].copy()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, eye
    p = (pts - eye) @ R
    z = p[:, 2]
    front = z > 0.05
    f = dist / (PIXEL_PER_VOXEL * fused.voxel_m)
    if front.any():
        x, y = p[front, 0] / z[front], p[front, 1] / z[front]
        span = max(float(x.max() - x.min()), float(y.max() - y.min()), 1e-6)
        f = min(f, (MAX_SIDE_PX - 4) / span)
        x0, y0 = float(x.min()), float(y.min())
        w = int(np.ceil((float(x.max()) - x0) * f)) + 3
        h = int(np.ceil((float(y.max()) - y0) * f)) + 3
    else:
        x0 = y0 = 0.0
        w = h = 8
    k = CameraIntrinsics(f, f, 1.0 - x0 * f, 1.0 - y0 * f, w, h)
    zs = np.where(front, z, 1.0)
    u = np.rint(k.fx * p[:, 0] / zs + k.cx).astype(np.int64)
    v = np.rint(k.fy * p[:, 1] / zs + k.cy).astype(np.int64)
    ok = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    pix = v * w + u
    # the nearest voxel per pixel: sort by depth, keep each pixel's first
    order = np.flatnonzero(ok)[np.argsort(z[ok], kind="stable")]
    _, first = np.unique(pix[order], return_index=True)
    win = order[first]
    hidden = int(ok.sum()) - len(win)
    depth = np.full((h, w), np.nan, np.float32)
    color = np.full((h, w, 3), (70, 75, 80), np.uint8)
    depth.reshape(-1)[pix[win]] = z[win]
    color.reshape(-1, 3)[pix[win]] = fused.rgb[keep][win]
    lab = fused.label[keep][win]
    objv = fused.object[keep][win]
    tmask = np.zeros(h * w, bool)
    nmask = np.zeros(h * w, bool)
    omask = np.zeros(h * w, bool)
    tmask[pix[win[lab == TARGET]]] = True
    nmask[pix[win[lab == NONTARGET]]] = True
    omask[pix[win[(lab == NONTARGET) & objv]]] = True
    shape = (h, w)
    masks = MaskSet(
        target_raw=tmask.reshape(shape),
        target_eroded=tmask.reshape(shape),
        inverse_eroded=nmask.reshape(shape),
        fine=np.zeros(shape, bool),
        objects=omask.reshape(shape),
        nontarget=nmask.reshape(shape),
        target=tmask.reshape(shape),
        fine_kept=(),
    )
    wt, wn = win[lab == TARGET], win[lab == NONTARGET]
    frame = RgbdFrame(
        color=color,
        depth_m=depth,
        intrinsics=k,
        T_base_camera=T,
        source=f"fused ({fused.views} views, {fused.voxel_m * 1000:.0f} mm voxels)",
    )
    return VirtualView(
        frame,
        masks,
        Cloud(pts[wt], pix[wt].astype(np.int64), "base"),
        Cloud(pts[wn], pix[wn].astype(np.int64), "base"),
        hidden,
    )
