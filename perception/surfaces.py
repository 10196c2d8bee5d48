"""Surface kinds as geometric models over the organised cloud in the arm's base frame.

:func:`find_surface` reads one frame with a known camera pose and returns the pixels of the
surface a :data:`perception.vocabulary.Kind` names, as one or more parts (a chair: its seat
and each armrest). It works on per-pixel normals of the organised cloud (central differences
of a smoothed cloud, base frame, z up) and on *patches*: connected pixels of like orientation
without a depth step between neighbours, each with its height (median base z), its area in
m^2 and its plan-view extent (the long and short side of its xy footprint, 2nd to 98th
percentile along its principal axes).

* table: the highest horizontal patch at least ``table_min_side_m`` on its short side
  (objects on it, armrests and bars are narrower); when the floor is in view (a horizontal
  patch 0.3 m or more below with at least 0.25 m^2) the table band (0.45 to 1.2 m above it) is
  preferred;
* seat: as table, with the seat band (0.35 to 0.65 m above the floor) preferred;
* chair: the seat, its armrests and its backrest; armrest: pieces 0.08 to 0.40 m above the
  seat and beside it, long (0.2 m) and narrow (``armrest_width_m``) in plan view, at most
  0.2 m tall;
* backrest: the largest near-vertical patch within 0.6 m of the seat's centre reaching above
  it;
* floor: the lowest horizontal patch of at least 0.25 m^2 (the largest horizontal one when
  none is that large);
* bed: the highest large horizontal patch (0.05 m^2, 0.2 m on its short side);
* rail: above the bed by 2 to 60 cm, the connected pieces long in plan view
  (``rail_min_length_m``) and thin (:func:`plan_thickness` at most ``rail_max_width_m``: bars,
  and bars meeting at posts or a corner, seen from any side above); the mattress and the
  frame below are left out by height;
* wall: the largest vertical patch; handle: what stands 1.5 to 12 cm out of it in
  pieces smaller than 0.05 m^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.config import GeometricDetectorConfig
from perception.vocabulary import Kind
from uvd.errors import PerceptionError
from uvd.frame import RgbdFrame

#: band of a table top above the floor, m (over-bed and bedside tables 0.7 to 1.1, desks
#: about 0.73, counters 0.9; nightstands from 0.5: with margin)
TABLE_BAND_M = (0.45, 1.2)
#: band of a chair seat above the floor, m (office chairs adjust over about 0.38 to 0.53,
#: geriatric and bariatric chairs to 0.6; issue 20's band)
SEAT_BAND_M = (0.35, 0.65)
FLOOR_MIN_AREA_M2 = 0.25
#: the least of a mattress seen beside its rail: a wrist camera looking along the rail sees
#: a strip of it (seed 0, pose 17: 0.095 m^2, 0.29 m wide, and the floor was taken for the
#: bed, its band then holding the mattress; 0.1 and 0.3 before). A multi-view run's low
#: views along the bed rail (camera 0.44 m up, 0.31 m in front) see a strip 0.145 m wide
#: (0.09 m^2): with 0.2 the floor was the bed, the mattress an object hung on the rail and
#: the top bar missed (2026-12-25; 0.12 since)
BED_MIN_AREA_M2 = 0.05
BED_MIN_SIDE_M = 0.12
#: a thin piece this long joins a rail found (a bar is seen in pieces where something hangs
#: on it or stands in front of it)
RAIL_PIECE_MIN_M = 0.05
#: what is thicker in plan view than this many times a bar's own width (and 1 cm more) hangs
#: on it (a disinfectant holder in the bar's colour): cut off the rail, an object of its own;
#: a bar's posts and corners stay under it
RAIL_BLOB_K = 1.3
#: and at least this thick: a rail's panel (a 40 mm tailboard) beside its 20 mm bar is the
#: rail, not something hung on it (seed 1, pose 1 cut 16.7k px of tailboard as a blob)
RAIL_BLOB_MIN_M = 0.05
#: a rail's band starts this far above the bed (the mattress, the frame below: not the rail)
RAIL_ABOVE_BED_M = 0.02
#: closing (px) of what is seen below the band: a clear tube's solid pixels across a gap
#: (a tube 6 to 8 px wide hanging between the bars, a third of its pixels at its own depth:
#: 5 px left its pixels lit in 10 of 14 appearances on seed 0's full set)
RAIL_CLOSE_PX = 11


@dataclass(frozen=True)
class Patch:
    mask: NDArray[np.bool_]
    z_m: float  # median base z
    area_m2: float
    long_m: float
    short_m: float
    center_xy: tuple[float, float]


@dataclass(frozen=True)
class Surface:
    """The parts of one surface kind, each a pixel mask of the frame."""

    kind: Kind
    parts: tuple[NDArray[np.bool_], ...]
    #: pixels the model found to be *on* the surface, not of it (a box hung on a rail, in the
    #: bar's colour and at its height): the detector's non-target objects
    objects: tuple[NDArray[np.bool_], ...] = ()
    #: pixels the model knows are not the surface, though a segmenter may take them for it
    #: (what is seen below a rail's band, through a clear tube across the gap between bars)
    excluded: NDArray[np.bool_] | None = None
    #: where the surface can be at all (a rail: its height band, near its bars in the image);
    #: a segmenter's mask is kept to it. None: anywhere
    within: NDArray[np.bool_] | None = None

    @property
    def mask(self) -> NDArray[np.bool_]:
        out = np.zeros(self.parts[0].shape, bool)
        for p in self.parts:
            out |= p
        return out


def base_points(frame: RgbdFrame) -> NDArray[np.float32]:
    """(H, W, 3) points in the base frame, NaN without depth."""
    if frame.T_base_camera is None:
        raise PerceptionError("a surface kind needs the camera pose (T_base_camera)")
    T = np.asarray(frame.T_base_camera, np.float32)
    p = frame.points_camera().astype(np.float32)
    out: NDArray[np.float32] = (p @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    out[~frame.valid_depth()] = np.nan
    return out


def _smooth(p: NDArray[np.float32], k: int) -> NDArray[np.float32]:
    ok = np.isfinite(p[..., 2])
    w = cv2.blur(ok.astype(np.float32), (k, k))
    q = np.where(ok[..., None], p, 0.0).astype(np.float32)
    s = cv2.blur(q, (k, k))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (s / w[..., None]).astype(np.float32)
    out[~ok | (w < 0.5)] = np.nan
    return out


def pixel_normals(p: NDArray[np.float32], step: int = 3) -> NDArray[np.float32]:
    """Unit normals (H, W, 3) of an organised cloud, z of the normal >= 0; NaN at edges."""
    ps = _smooth(p, 5)
    n = np.full(p.shape, np.nan, np.float32)
    dx = ps[step:-step, 2 * step :] - ps[step:-step, : -2 * step]
    dy = ps[2 * step :, step:-step] - ps[: -2 * step, step:-step]
    c = np.cross(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        c /= np.linalg.norm(c, axis=2, keepdims=True)
    c *= np.where(c[..., 2:3] < 0, -1.0, 1.0).astype(np.float32)
    n[step:-step, step:-step] = c
    return n


def _footprint(xy: NDArray[np.float32]) -> tuple[float, float]:
    if len(xy) < 5:
        return 0.0, 0.0
    c = xy - xy.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov(c.T))
    r = c @ vecs
    ext = np.percentile(r, 98, axis=0) - np.percentile(r, 2, axis=0)
    return float(ext.max()), float(ext.min())


def plan_thickness(xy: NDArray[np.float32], cell_m: float = 0.005) -> float:
    """How thick a piece is seen from above, m: twice the largest distance from its plan-view
    footprint's edge (rasterised at ``cell_m``, gaps of a cell closed). A bar, or bars meeting
    at a corner, is its bar's width; a box on the bar is its own width."""
    if len(xy) < 5:
        return 0.0
    _, occ = _plan_raster(xy, cell_m)
    dt = cv2.distanceTransform(occ, cv2.DIST_L2, 3)
    # a high percentile, not the maximum: mixed pixels at a bar's edges scatter into blobs
    return float(2.0 * np.percentile(dt[occ > 0], 98) * cell_m)


def _plan_raster(
    xy: NDArray[np.float32], cell_m: float
) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
    """The plan-view footprint of points: their cells (row, col into the raster, a 3-cell
    empty margin) and the occupancy raster, gaps of a cell closed."""
    ij = np.floor((xy - xy.min(axis=0)) / cell_m).astype(np.int64) + 3
    occ = np.zeros((int(ij[:, 1].max()) + 4, int(ij[:, 0].max()) + 4), np.uint8)
    occ[ij[:, 1], ij[:, 0]] = 1
    occ = np.asarray(cv2.morphologyEx(occ, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), np.uint8)
    occ[[0, -1], :] = 0  # the closing's border rule fills the frame: the outside is empty
    occ[:, [0, -1]] = 0
    return ij, occ


def near_in_plan(
    p: NDArray[np.float32], part: NDArray[np.bool_], reach_m: float, cell_m: float = 0.01
) -> NDArray[np.bool_]:
    """Which pixels of the base-frame cloud ``p`` (H, W, 3) lie within about ``reach_m`` of
    ``part``'s plan-view footprint (rasterised at ``cell_m``): what can hang on a bar is near
    it; the floor or a wall seen past it inside its image hull is not."""
    out = np.zeros(part.shape, bool)
    xy = p[part][:, :2]
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if len(xy) < 5:
        return out
    lo = xy.min(axis=0) - reach_m - cell_m
    ij = np.floor((xy - lo) / cell_m).astype(np.int64)
    occ = np.zeros(
        (
            int(ij[:, 1].max()) + int(reach_m / cell_m) + 3,
            int(ij[:, 0].max()) + int(reach_m / cell_m) + 3,
        ),
        np.uint8,
    )
    occ[ij[:, 1], ij[:, 0]] = 1
    d = 2 * int(np.ceil(reach_m / cell_m)) + 1
    grown = cv2.dilate(occ, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d)))
    with np.errstate(invalid="ignore"):
        q = np.floor((p[..., :2] - lo) / cell_m)
        ok = np.all(np.isfinite(q), axis=2)
        ok &= (q[..., 0] >= 0) & (q[..., 1] >= 0)
        ok &= (q[..., 0] < occ.shape[1]) & (q[..., 1] < occ.shape[0])
    qi = q[ok].astype(np.int64)
    out[ok] = grown[qi[:, 1], qi[:, 0]] > 0
    return out


def bar_width(xy: NDArray[np.float32], cell_m: float = 0.005) -> float:
    """A bar's own width in plan view, m: twice the median distance to the footprint's edge
    along its ridge (the cells farthest from the edge among their neighbours). Unlike
    :func:`plan_thickness`, what hangs on a stretch of the bar does not move it."""
    if len(xy) < 5:
        return 0.0
    _, occ = _plan_raster(xy, cell_m)
    dt = cv2.distanceTransform(occ, cv2.DIST_L2, 5)
    ridge = (occ > 0) & (dt >= cv2.dilate(dt, np.ones((3, 3), np.uint8))) & (dt > 1.0)
    return float(2.0 * np.median(dt[ridge]) * cell_m) if ridge.any() else 0.0


def thicker_than(
    xy: NDArray[np.float32], width_m: float, cell_m: float = 0.005
) -> NDArray[np.bool_]:
    """Which points of a piece lie where it is thicker than ``width_m`` in plan view: the
    plan-view footprint (rasterised at ``cell_m``, gaps of a cell closed) opened with a disk
    of that diameter keeps what a bar of that width cannot hold (a box hung on the bar, in
    its colour); a bar, or bars meeting at a post or a corner, leave nothing."""
    if len(xy) < 5:
        return np.zeros(len(xy), bool)
    ij, occ = _plan_raster(xy, cell_m)
    d = max(3, int(np.ceil(width_m / cell_m)) | 1)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))
    thick = cv2.morphologyEx(occ, cv2.MORPH_OPEN, disk)
    out: NDArray[np.bool_] = thick[ij[:, 1], ij[:, 0]] > 0
    return out


def patches(
    p: NDArray[np.float32],
    normals: NDArray[np.float32],
    frame: RgbdFrame,
    orientation: str,
    cfg: GeometricDetectorConfig,
    rng: np.random.Generator,
) -> list[Patch]:
    """Connected patches of horizontal (or vertical) pixels, largest first."""
    nz = np.abs(normals[..., 2])
    cos_t = np.cos(np.radians(cfg.surface_tilt_deg))
    with np.errstate(invalid="ignore"):
        ori = nz >= cos_t if orientation == "horizontal" else nz <= np.sin(np.radians(20.0))
    z = _smooth(p, 3)
    # no patch across a depth step: neighbours farther apart than ``patch_step_m``
    step = np.zeros(nz.shape, bool)
    for a in (0, 1):
        d = np.linalg.norm(np.diff(z, axis=a), axis=2)
        with np.errstate(invalid="ignore"):
            big = ~(d <= cfg.patch_step_m)
        if a == 0:
            step[1:] |= big
            step[:-1] |= big
        else:
            step[:, 1:] |= big
            step[:, :-1] |= big
    m = (ori & ~step).astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=4)
    k = frame.intrinsics
    zc = frame.depth_m.astype(np.float32)
    with np.errstate(invalid="ignore"):
        px_area = (
            (zc / k.fx) * (zc / k.fy) / np.maximum(nz if orientation == "horizontal" else 1.0, 0.3)
        )
    out: list[Patch] = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < cfg.min_patch_px:
            continue
        mk = lab == i
        pts = p[mk]
        if len(pts) > 3000:
            pts = pts[rng.choice(len(pts), 3000, replace=False)]
        long_m, short_m = _footprint(pts[:, :2])
        out.append(
            Patch(
                mask=mk,
                z_m=float(np.median(pts[:, 2])),
                area_m2=float(np.nansum(px_area[mk])),
                long_m=long_m,
                short_m=short_m,
                center_xy=(float(np.median(pts[:, 0])), float(np.median(pts[:, 1]))),
            )
        )
    out.sort(key=lambda q: -q.area_m2)
    return out


def _floor(hs: list[Patch]) -> Patch | None:
    big = [q for q in hs if q.area_m2 >= FLOOR_MIN_AREA_M2]
    return min(big, key=lambda q: q.z_m) if big else None


def _bed(hs: list[Patch]) -> Patch | None:
    """The mattress: the highest large horizontal patch (at least ``BED_MIN_AREA_M2`` and
    ``BED_MIN_SIDE_M`` on its short side: a mattress is 0.9 m wide, and lies above the
    floor), else the largest."""
    big = [q for q in hs if q.area_m2 >= BED_MIN_AREA_M2 and q.short_m >= BED_MIN_SIDE_M]
    if big:
        return max(big, key=lambda q: q.z_m)
    return hs[0] if hs else None


def _top(hs: list[Patch], band: tuple[float, float], cfg: GeometricDetectorConfig) -> Patch | None:
    """The highest patch wide enough for a table or a seat; within ``band`` above the floor
    preferred when the floor is in view and well below it."""
    wide = [q for q in hs if q.short_m >= cfg.table_min_side_m and q.area_m2 >= 0.03]
    if not wide:
        return None
    fl = _floor(hs)
    if fl is not None:
        above = [q for q in wide if q.z_m - fl.z_m >= 0.3]
        inband = [q for q in above if band[0] <= q.z_m - fl.z_m <= band[1]]
        if inband:
            return max(inband, key=lambda q: q.z_m)
    return max(wide, key=lambda q: q.z_m)


def _armrests(
    p: NDArray[np.float32], seat: Patch, cfg: GeometricDetectorConfig
) -> list[NDArray[np.bool_]]:
    """Pieces 8 to 40 cm above the seat, outside its image hull, within 0.6 m of its centre,
    long (0.2 m) and narrow (``armrest_width_m``) in plan view and at most 0.2 m tall (the
    backrest, as tall as the band, is not one)."""
    with np.errstate(invalid="ignore"):
        band = (p[..., 2] > seat.z_m + 0.08) & (p[..., 2] < seat.z_m + 0.40)
    cs, _ = cv2.findContours(seat.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = np.zeros(band.shape, np.uint8)
    cv2.fillPoly(hull, [cv2.convexHull(np.vstack(cs))], 1)
    band_u8 = cv2.morphologyEx(band.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(band_u8, connectivity=8)
    lo, hi = cfg.armrest_width_m
    out = []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < cfg.min_patch_px:
            continue
        mk = lab == i
        if hull[mk].mean() > 0.5:
            continue
        q = p[mk]
        c = np.median(q[:, :2], axis=0)
        if np.hypot(c[0] - seat.center_xy[0], c[1] - seat.center_xy[1]) > 0.6:
            continue
        long_m, _ = _footprint(q[:, :2])
        tall = float(np.percentile(q[:, 2], 97) - np.percentile(q[:, 2], 3))
        if long_m >= 0.2 and lo <= plan_thickness(q[:, :2]) <= hi and tall <= 0.2:
            out.append(mk)
    return out


def horizontal(p: NDArray[np.float32], cfg: GeometricDetectorConfig) -> NDArray[np.bool_]:
    """The pixels of the base-frame cloud ``p`` whose normal is within ``surface_tilt_deg``
    of vertical."""
    with np.errstate(invalid="ignore"):
        out: NDArray[np.bool_] = np.abs(pixel_normals(p)[..., 2]) >= np.cos(
            np.radians(cfg.surface_tilt_deg)
        )
    return out


def armrest_top(part: NDArray[np.bool_], flat: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The near-horizontal pixels (``flat``, :func:`horizontal`) of an armrest ``part``
    (its top): the colour the armrest is, where the whole part also holds the panel under it
    (whose colour spread hid a dark thing lying on the top from the colour test); the whole
    part when under 100 px."""
    top = part & flat
    return top if top.sum() >= 100 else part


def _unlike(
    color: NDArray[np.uint8], mask: NDArray[np.bool_], cfg: GeometricDetectorConfig
) -> NDArray[np.bool_]:
    """Pixels of ``mask`` whose CIELAB colour is far from the mask's median colour (by
    ``color_min_delta``): what hangs on a bar in another colour."""
    lab = cv2.cvtColor(color, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0
    lab[..., 1:] -= 128.0
    ref = np.median(lab[mask], axis=0)
    d = np.linalg.norm(lab - ref, axis=2)
    out: NDArray[np.bool_] = mask & (d > cfg.color_min_delta)
    return out


def _rails(
    p: NDArray[np.float32],
    hs: list[Patch],
    color: NDArray[np.uint8],
    cfg: GeometricDetectorConfig,
) -> tuple[
    list[NDArray[np.bool_]],
    list[NDArray[np.bool_]],
    NDArray[np.bool_] | None,
    NDArray[np.bool_] | None,
]:
    """The rail's pieces, what hangs on them in the bars' colour (cut off by
    :func:`thicker_than`: a piece too thick for a bar loses its thick blobs and is judged
    again), what is seen below the rail's band inside its image hull, and where the rail can
    be (its band inside that hull)."""
    bed = _bed(hs)
    ref = bed.z_m if bed is not None else float(np.nanpercentile(p[..., 2], 10))
    with np.errstate(invalid="ignore"):
        up = (p[..., 2] > ref + RAIL_ABOVE_BED_M) & (p[..., 2] < ref + 0.6)
    band = up.copy()  # every pixel at the rail's height, a clear tube's scattered ones too
    up_u8 = cv2.morphologyEx(up.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    up = up_u8.astype(bool)
    if cfg.color_outliers and up.sum() > 100:  # tubes, a jacket hung on the bar: not the bar
        n, lab, stats, _ = cv2.connectedComponentsWithStats(up_u8, connectivity=8)
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] >= cfg.min_patch_px:
                up &= ~_unlike(color, lab == i, cfg)
        opened = cv2.morphologyEx(up.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        up = opened.astype(bool)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(up.astype(np.uint8), connectivity=8)
    pieces, hung = [], []
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] < cfg.min_patch_px:
            continue
        mk = lab == i
        xy = p[mk][:, :2]
        w = bar_width(xy)
        blob = np.zeros(mk.shape, bool)
        blob[mk] = thicker_than(
            xy, min(cfg.rail_max_width_m, max(RAIL_BLOB_K * w, w + 0.01, RAIL_BLOB_MIN_M))
        )
        if not blob.any():
            pieces.append(mk)
            continue
        rest = cv2.morphologyEx(
            (mk & ~blob).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)
        )
        m2, lab2, stats2, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
        kept = [lab2 == j for j in range(1, m2) if stats2[j, cv2.CC_STAT_AREA] >= cfg.min_patch_px]
        if kept and blob.any():
            hung.append(blob)
        pieces += kept
    out, short = [], []
    for mk in pieces:
        xy = p[mk][:, :2]
        if plan_thickness(xy) > cfg.rail_max_width_m:
            continue
        long_m, _ = _footprint(xy)
        if long_m >= cfg.rail_min_length_m:
            out.append(mk)
        elif long_m >= RAIL_PIECE_MIN_M:
            short.append(mk)
    # a bar that something hangs on is seen in pieces: shorter thin pieces join a rail found
    if not out:
        out, short = _joined(p, short, cfg)
    if not out:
        return [], [], None, None
    # below the band, inside the rail's image hull: the mattress, seen between the bars and
    # through what hangs on them (closed: a clear tube's solid pixels across the gap)
    hull = np.zeros(up.shape, np.uint8)
    cs, _ = cv2.findContours(
        np.any(out, axis=0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    cv2.fillPoly(hull, [cv2.convexHull(np.vstack(cs))], 1)
    with np.errstate(invalid="ignore"):
        below = (p[..., 2] <= ref + RAIL_ABOVE_BED_M).astype(np.uint8) & hull
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (RAIL_CLOSE_PX, RAIL_CLOSE_PX))
    closed = cv2.morphologyEx(below, cv2.MORPH_CLOSE, ell).astype(bool)
    bars = np.any(out + short, axis=0)
    closed |= _seen_in_gap(band, bars, hull.astype(bool))
    closed &= ~bars  # the closing reaches over a thin bar: the bar stays the rail's
    reach = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * RAIL_WITHIN_PX + 1,) * 2)
    within = cv2.dilate((band & hull.astype(bool)).astype(np.uint8), reach).astype(bool)
    return out + short, hung, closed, within


#: the segmenter's mask of a rail is kept to the rail's height band inside its image hull,
#: grown by this (px): the bed's side and the floor below it are not the rail (a clear tube
#: hanging in front of them was lit with them: seed 0's full set)
RAIL_WITHIN_PX = 3
#: a clear tube hanging between the bars: a third of its pixels at its own depth (the rail's
#: height), the rest the mattress behind, so no solid piece; a window of ``GAP_WINDOW_PX``
#: with ``GAP_MIN_SHARE`` of its pixels at the rail's height, farther than ``GAP_BAR_PX``
#: from every bar, is it (seed 0: its pixels in the gap were lit in 10 of 14 appearances)
GAP_WINDOW_PX = 11
GAP_MIN_SHARE = 0.12
GAP_BAR_PX = 3


def _seen_in_gap(
    band: NDArray[np.bool_], bars: NDArray[np.bool_], hull: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """What scatters at the rail's height inside its image hull, away from its bars."""
    near = cv2.dilate(
        bars.astype(np.uint8), np.ones((2 * GAP_BAR_PX + 1, 2 * GAP_BAR_PX + 1), np.uint8)
    ).astype(bool)
    speck = band & hull & ~near
    dens = cv2.blur(speck.astype(np.float32), (GAP_WINDOW_PX, GAP_WINDOW_PX))
    out = (dens >= GAP_MIN_SHARE) & hull & ~near
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, ell).astype(bool)


def _joined(
    p: NDArray[np.float32], short: list[NDArray[np.bool_]], cfg: GeometricDetectorConfig
) -> tuple[list[NDArray[np.bool_]], list[NDArray[np.bool_]]]:
    """A rail cut into short pieces (a holder in its colour across a bar, seen from the
    side: seed 1, pose 0 left five pieces of 8 to 20 cm): the largest short piece and those
    that keep it thin in plan view when joined (one bar, or bars above one another, seen
    apart) make a rail when together they are ``rail_min_length_m`` long. ([], short) when
    they do not."""
    if not short:
        return [], short
    order = sorted(range(len(short)), key=lambda i: -int(short[i].sum()))
    group = [order[0]]
    xy = p[short[order[0]]][:, :2]
    for i in order[1:]:
        cand = np.vstack([xy, p[short[i]][:, :2]])
        if plan_thickness(cand) <= cfg.rail_max_width_m:
            group.append(i)
            xy = cand
    if _footprint(xy)[0] < cfg.rail_min_length_m:
        return [], short
    return [short[i] for i in group], [short[i] for i in order if i not in group]


def find_surface(frame: RgbdFrame, kind: Kind, cfg: GeometricDetectorConfig) -> Surface:
    """The parts of ``kind`` in ``frame`` (see the module docstring); PerceptionError when the
    frame holds none."""
    rng = np.random.default_rng(cfg.seed)
    p = base_points(frame)
    normals = pixel_normals(p)
    hs = patches(p, normals, frame, "horizontal", cfg, rng)
    where = frame.source or "frame"
    parts: list[NDArray[np.bool_]] = []
    objects: list[NDArray[np.bool_]] = []
    excluded: NDArray[np.bool_] | None = None
    within: NDArray[np.bool_] | None = None
    if kind in ("table", "seat", "chair", "armrest", "backrest"):
        top = _top(hs, TABLE_BAND_M if kind == "table" else SEAT_BAND_M, cfg)
        if top is None:
            raise PerceptionError(f"{where}: no horizontal surface of a {kind}'s size in view")
        if kind in ("table", "seat", "chair"):
            parts.append(top.mask)
        if kind in ("chair", "armrest"):
            parts += _armrests(p, top, cfg)
        if kind in ("backrest", "chair"):
            vs = patches(p, normals, frame, "vertical", cfg, rng)
            near = []
            for q in vs:
                d = np.hypot(q.center_xy[0] - top.center_xy[0], q.center_xy[1] - top.center_xy[1])
                if d <= 0.6 and q.z_m > top.z_m:
                    near.append(q)
            parts += [q.mask for q in near[:1]]
    elif kind == "floor":
        fl = _floor(hs) or (hs[0] if hs else None)
        if fl is not None:
            parts.append(fl.mask)
    elif kind == "bed":
        b = _bed(hs)
        if b is not None:
            parts.append(b.mask)
    elif kind == "rail":
        bars, hung, excluded, within = _rails(p, hs, frame.color, cfg)
        parts += bars
        objects += hung
    elif kind in ("wall", "handle"):
        vs = patches(p, normals, frame, "vertical", cfg, rng)
        if vs and kind == "wall":
            parts.append(vs[0].mask)
        elif vs:
            parts += _handles(p, vs[0], frame, cfg)
    if not parts:
        raise PerceptionError(f"{where}: no {kind} found in view")
    return Surface(kind, tuple(parts), tuple(objects), excluded, within)


def _handles(
    p: NDArray[np.float32], wall: Patch, frame: RgbdFrame, cfg: GeometricDetectorConfig
) -> list[NDArray[np.bool_]]:
    pts = p[wall.mask]
    c = pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((pts - c).T))
    nrm = vecs[:, 0]
    cam = np.asarray(frame.T_base_camera, np.float32)[:3, 3]
    if (cam - c) @ nrm < 0:
        nrm = -nrm
    with np.errstate(invalid="ignore"):
        off = (p - c) @ nrm
        m = (off > 0.015) & (off < 0.12)
    hull = np.zeros(m.shape, np.uint8)
    cs, _ = cv2.findContours(wall.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.fillPoly(hull, [cv2.convexHull(np.vstack(cs))], 1)
    m &= hull.astype(bool)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    k = frame.intrinsics
    out = []
    for i in range(1, n):
        mk = lab == i
        if stats[i, cv2.CC_STAT_AREA] < cfg.min_object_area_px // 3:
            continue
        z = float(np.nanmedian(frame.depth_m[mk]))
        if stats[i, cv2.CC_STAT_AREA] * (z / k.fx) * (z / k.fy) < 0.05:
            out.append(mk)
    return out
