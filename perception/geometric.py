"""The embedded detector: geometry from depth, not the words of the prompt.

No open-vocabulary detector's weights can be had from a package registry, so uvd ships a
detector that needs none. It reads the scene from depth alone:

* the **support surface** (table top, floor, bed, seat) is the largest plane found by RANSAC
  (Open3D ``segment_plane``), preferring, when the camera pose is known, planes whose normal
  is within ``max_plane_tilt_deg`` of the base's z axis; its box is the target's box, and it
  carries point prompts for the segmenter: points on the plane (foreground) and on the objects
  (background), so that the segmenter keeps the surface and leaves the objects out;
* what **stands on or over it** (connected components of pixels between
  ``min_object_height_m`` and ``max_object_height_m`` above the plane, inside the surface's
  image hull) are the non-target objects; the thin and the small ones are returned for the
  fine-feature pass, standing in for the paper's 'string. accessories' detections, and all
  of them for the explicit non-target pass;
* objects **too flat for depth** (a phone lying down is 8 mm, eyeglasses' frames 4 mm, under
  the depth noise margin) are found by colour instead: pixels of the support region whose
  CIELAB colour is far from the surface's (farther than ``color_min_delta`` and than the
  surface's median distance plus ``color_mad_k`` robust deviations, so a textured surface
  raises its own threshold) join the object pixels.

The prompt's words name a **surface kind** (:mod:`perception.vocabulary`: table, rail, seat,
chair, armrest, backrest, floor, bed, wall, handle); with the camera pose, the kind's geometric
model in the base frame (:mod:`perception.surfaces`) picks the surface: the highest table-sized
plane for a table, the bars above the bed for a rail, the seat, armrests and backrest for a
chair.
Each part of the surface is then a support as above (its own plane, the objects on it). A
phrase outside the vocabulary is a ConfigError (exit 2) that lists the kinds. Without a
camera pose (a frame in the camera frame) the kinds cannot be told apart: the detector falls
back to the largest plane, and says so once per detector (once per run). An object with
neither height nor a colour unlike the surface's (white paper on a white table) is invisible
to it.
"""

from __future__ import annotations

import logging
from typing import NamedTuple
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.config import GeometricDetectorConfig
from perception.detection import Detection, DetectionRole
from perception.surfaces import armrest_top, base_points, find_surface, horizontal, near_in_plan
from perception.vocabulary import Kind, require_kind
from uvd.errors import PerceptionError
from uvd.frame import RgbdFrame

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SceneObject:
    """A connected component standing above the support plane."""

    box_xyxy: tuple[float, float, float, float]
    area_px: int
    width_px: float  # short side of its minimum-area rectangle
    height_p90_m: float
    inner_xy: tuple[float, float]  # the pixel deepest inside it (for a background prompt)
    mask: NDArray[np.bool_]
    #: False: too small or thin for a box prompt; its pixels are the non-target answer
    segment: bool = True


@dataclass(frozen=True)
class SceneGeometry:
    """What the geometric detector read from one frame."""

    plane: NDArray[np.float64]  # (a, b, c, d) in the camera frame, distance > 0 toward camera
    surface: NDArray[np.bool_]  # plane inliers of the support region, (H, W)
    height_m: NDArray[np.float32]  # signed height above the plane, NaN without depth
    objects: tuple[SceneObject, ...]
    parts: tuple[NDArray[np.bool_], ...] = ()  # the surface's parts (one box each); () = surface
    kind: Kind | None = None  # None: the largest plane (no camera pose)
    within: NDArray[np.bool_] | None = None  # where the surface can be (Surface.within)


def _fit_planes(
    points: NDArray[np.float64], cfg: GeometricDetectorConfig
) -> list[NDArray[np.float64]]:
    import open3d as o3d

    o3d.utility.random.seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    if len(points) > cfg.ransac_max_points:
        points = points[rng.choice(len(points), cfg.ransac_max_points, replace=False)]
    planes: list[NDArray[np.float64]] = []
    rest = points
    for _ in range(cfg.max_planes):
        if len(rest) < 100:
            break
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rest))
        model, inliers = pcd.segment_plane(cfg.plane_distance_m, 3, cfg.ransac_iterations)
        if len(inliers) < 50:
            break
        plane = np.asarray(model, np.float64)
        plane /= np.linalg.norm(plane[:3])
        if plane[3] < 0:  # make the camera (origin) lie on the positive side
            plane = -plane
        planes.append(plane)
        keep = np.ones(len(rest), bool)
        keep[np.asarray(inliers)] = False
        rest = rest[keep]
    return planes


def _plane_of(pts: NDArray[np.float32], mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Least-squares plane (a, b, c, d) of the camera-frame points under ``mask``, the camera
    on its positive side."""
    q = pts[mask].astype(np.float64)
    q = q[np.isfinite(q).all(axis=1)]
    c = q.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((q - c).T))
    n = vecs[:, 0]
    plane: NDArray[np.float64] = np.r_[n, -float(n @ c)].astype(np.float64)
    return -plane if plane[3] < 0 else plane


def analyse(
    frame: RgbdFrame, cfg: GeometricDetectorConfig, kind: Kind | None = None
) -> SceneGeometry:
    """Find the support surface and the objects on it: the surface ``kind`` names when the
    camera pose is known (each part its own support), else the largest plane."""
    pts = frame.points_camera()
    valid = frame.valid_depth()
    if valid.sum() < 100:
        raise PerceptionError(
            f"{frame.source or 'frame'}: fewer than 100 depth pixels; no surface can be found"
        )
    if kind is not None and frame.T_base_camera is not None:
        return _analyse_kind(frame, cfg, kind, pts, valid)
    planes = _fit_planes(pts[valid].astype(np.float64), cfg)
    if not planes:
        raise PerceptionError(f"{frame.source or 'frame'}: no plane found in the depth image")
    if frame.T_base_camera is not None:
        z_cam = np.asarray(frame.T_base_camera)[:3, :3].T @ np.array([0.0, 0.0, 1.0])
        cos_max = np.cos(np.radians(cfg.max_plane_tilt_deg))
        upright = [p for p in planes if abs(float(p[:3] @ z_cam)) >= cos_max]
        if not upright:
            raise PerceptionError(
                f"{frame.source or 'frame'}: "
                f"no plane within {cfg.max_plane_tilt_deg} deg of horizontal"
            )
        plane = upright[0]
    else:
        plane = planes[0]
    height, surface, objects = _support(frame, cfg, pts, valid, plane, None)
    return SceneGeometry(plane=plane, surface=surface, height_m=height, objects=tuple(objects))


def _analyse_kind(
    frame: RgbdFrame,
    cfg: GeometricDetectorConfig,
    kind: Kind,
    pts: NDArray[np.float32],
    valid: NDArray[np.bool_],
) -> SceneGeometry:
    found = find_surface(frame, kind, cfg)
    parts: list[NDArray[np.bool_]] = []
    objects: list[SceneObject] = []
    nan = np.full(valid.shape, np.nan, np.float32)
    for hung in found.objects:  # what the kind's model cut off the surface (hung on a rail)
        objects += _components(hung, nan, cfg)
    first: tuple[NDArray[np.float64], NDArray[np.float32]] | None = None
    base = base_points(frame) if kind == "rail" or len(found.parts) > 1 else None
    flat = horizontal(base, cfg) if base is not None and kind != "rail" else None
    for i, part in enumerate(found.parts):
        if base is not None and kind == "rail":  # bars: no plane; objects by colour, depth
            parts.append(_bar_part(frame, cfg, part, base, objects))
            continue
        if flat is not None and i > 0:  # armrests, a backrest: no plane; objects by colour
            parts.append(_side_part(frame, cfg, part, flat, objects))
            continue
        plane = _plane_of(pts, part)
        height, surface, objs = _support(frame, cfg, pts, valid, plane, part)
        parts.append(surface)
        objects += objs
        if first is None:
            first = (plane, height)
    if first is None:
        plane = _plane_of(pts, found.parts[0])
        with np.errstate(invalid="ignore"):
            hh = (pts @ plane[:3].astype(np.float32) + np.float32(plane[3])).astype(np.float32)
        first = (plane, hh)
    union = np.zeros(valid.shape, bool)
    for p in parts:
        union |= p
    # an object found twice (on the seat and on an armrest): the larger copy
    objects.sort(key=lambda o: -o.area_px)
    kept: list[SceneObject] = []
    for o in objects:
        if all((o.mask & k.mask).sum() < 0.5 * o.area_px for k in kept):
            kept.append(o)
    if found.excluded is not None and found.excluded.any():  # not the surface: its pixels
        ex = _components(found.excluded, nan, cfg, 1)
        kept += [replace(o, mask=found.excluded, segment=False) for o in ex[:1]]
    return SceneGeometry(
        plane=first[0],
        surface=union,
        height_m=first[1],
        objects=tuple(kept),
        parts=tuple(parts),
        kind=kind,
        within=found.within,
    )


def _bar_part(
    frame: RgbdFrame,
    cfg: GeometricDetectorConfig,
    part: NDArray[np.bool_],
    base: NDArray[np.float32],
    objects: list[SceneObject],
) -> NDArray[np.bool_]:
    """A rail's bar, less what lies on it; what does goes to ``objects``: what hangs on it in
    another colour (near it in plan), and what stands proud of it in its colour (a clear or
    a solid tube, :func:`proud_of_bar`)."""
    h = np.full(part.shape, np.nan, np.float32)
    if cfg.color_outliers:
        above = color_outliers(frame.color, part, _hull(part), cfg)
        if above.any():
            above &= near_in_plan(base, part, RAIL_HUNG_REACH_M)
        if above.any():
            objects += _components(above & ~part, h, cfg)
    bp = proud_of_bar(frame.depth_m, part)
    if not bp.proud.any():
        return part
    for o in _components(bp.proud, h, cfg, BAR_MIN_PIECE_PX):
        known = (o.mask & (bp.clear | bp.solid)).sum() >= 0.5 * o.area_px
        if o.area_px >= BAR_MIN_OBJECT_PX and known:
            objects.append(o)
            continue
        # the segmenter, given its box, would take the bar: its pixels alone, padded
        r = BAR_CLEAR_PAD_PX if (o.mask & bp.clear).any() else BAR_PAD_PX
        pad = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)
        grown = cv2.dilate(o.mask.astype(np.uint8), pad).astype(bool)
        objects.append(replace(o, mask=grown, segment=False))
    return part & ~bp.proud


def _side_part(
    frame: RgbdFrame,
    cfg: GeometricDetectorConfig,
    part: NDArray[np.bool_],
    flat: NDArray[np.bool_],
    objects: list[SceneObject],
) -> NDArray[np.bool_]:
    """An armrest or a backrest, less what lies on it in a colour unlike its top's (which goes
    to ``objects``)."""
    if not cfg.color_outliers:
        return part
    above = color_outliers(frame.color, armrest_top(part, flat), _hull(part), cfg)
    if not above.any():
        return part
    objects += _components(above, np.full(part.shape, np.nan, np.float32), cfg)
    return part & ~above


#: window (px) of a bar's local surface, and the density window of what stands proud of it
BAR_WINDOW_PX = 9
#: a pixel stands proud of a bar when nearer the camera than the bar's local surface by more
#: than this many of the depth's noise deviations (and 3 mm)
BAR_PROUD_SIGMA = 4.0
#: what lies on a bar survives an opening of this diameter (px); its edges' lines do not
BAR_OPEN_PX = 7
#: pixels a proud piece needs to be segmented from its box (the segmenter, given a smaller
#: piece's box, takes the bar under it): a smaller one is a non-target of its own pixels alone
#: (``Detection.segment`` False), grown by ``BAR_PAD_PX``
BAR_MIN_OBJECT_PX = 1200
BAR_PAD_PX = 3
#: a clear piece's pad: its proud pixels are the tube's rims and folds, the bar seen through
#: it lies between them (seed 0 pose 3: a 3 px pad left 15 core pixels of a clear tube lit)
BAR_CLEAR_PAD_PX = 6
#: the least pixels of such a piece (they are the bar's pixels cut from its prompts)
BAR_MIN_PIECE_PX = 30
#: share of a window's bar pixels standing proud that marks an object lying on the bar
BAR_MIN_PROUD = 0.10
#: a proud piece whose median offset from the bar's local mean lies within
#: [-BAR_EDGE_BAND_M, BAR_SOLID_M) may be the bar's own geometry (an edge of a post, a panel
#: or a junction: the large ones measured 0.1 to 2.5 mm, a few small ones up to 4.6 mm, on
#: seeds 0 and 1) and is not given to the segmenter; a clear tube measured -1.0 to -17.7 mm
#: (the bar seen through it lies behind the mean its proud pixels pulled forward), a tube in
#: the bar's colour 5.3 to 34 mm. The bound is fixed, not a multiple of the depth's noise: at
#: sigma 1.6 mm a 4 sigma bound missed a thick tube's 5.3 mm piece (seed 0, pose 0). A flat
#: thing on the bar wider than the window has a median near 0 too: its own pixels stay off
#: the target (tests/perception/test_geometric.py)
BAR_EDGE_BAND_M = 0.0005
BAR_SOLID_M = 0.003
#: what hangs on a bar in another colour is within this of the bar in plan view (a tube's
#: loop, a holder): the floor or the far side of the bed seen inside the bar's image hull is
#: not on it (its box, given to the segmenter, took the rail's tailboard: seed 1, pose 1)
RAIL_HUNG_REACH_M = 0.15


class BarProud(NamedTuple):
    """What stands proud of a bar: ``proud`` every piece; ``clear`` those whose median offset
    lies behind the bar's local mean (a clear tube: the bar seen through it), ``solid`` those
    whose median stands ``BAR_SOLID_M`` in front of it (a tube in the bar's colour seen
    across it). A piece that is neither may be the bar's own geometry (a post's or a panel's
    edge) or a flat thing on it wider than the window: its own pixels are kept off the
    target, but it is not given to the segmenter (whose mask from its box took a rail's
    tailboard: seed 1, pose 1)."""

    proud: NDArray[np.bool_]
    clear: NDArray[np.bool_]
    solid: NDArray[np.bool_]


def proud_of_bar(depth_m: NDArray[np.float32], part: NDArray[np.bool_]) -> BarProud:
    """Pixels of a bar (``part``, a rail found by its model) that lie on something in front of
    it: a tube draped over it, clear or in the bar's colour. The bar's surface model is its
    local mean depth over ``BAR_WINDOW_PX`` (a plane's mean is its centre's depth: a slanted
    face leaves no residual); the depth's noise is read off the bar itself (neighbour
    differences, robust). A clear tube gives most of its pixels the bar's depth behind it and
    the rest up to its diameter nearer, so, as for clear objects on a plane, the *share* of
    proud pixels in a window marks it (``BAR_MIN_PROUD``); the pieces left are told from the
    bar's own edges by their median offset (:class:`BarProud`)."""
    d = np.where(part, np.nan_to_num(depth_m), 0.0).astype(np.float32)
    k = (BAR_WINDOW_PX, BAR_WINDOW_PX)
    w = cv2.blur(part.astype(np.float32), k)
    mean = cv2.blur(d, k) / np.maximum(w, 1e-6)
    both = part[:, 1:] & part[:, :-1]
    if both.sum() < 100:
        none = np.zeros(part.shape, bool)
        return BarProud(none, none, none)
    sigma = 1.4826 * float(np.median(np.abs(np.diff(d, axis=1))[both])) / np.sqrt(2.0)
    proud = part & (w > 0.5) & (mean - d > max(0.003, BAR_PROUD_SIGMA * sigma))
    dens = cv2.blur(proud.astype(np.float32), (11, 11))
    out = (part & (dens >= BAR_MIN_PROUD)).astype(np.uint8)
    # a bar's convex edges stand proud of its mean too, in lines: opened away
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (BAR_OPEN_PX, BAR_OPEN_PX))
    opened = cv2.morphologyEx(out, cv2.MORPH_OPEN, ell)
    # what is left of the bar's own geometry (a post's or a panel's edge, a junction) lies on
    # the mean in its median; a solid thing on the bar stands proud by its thickness, a clear
    # one mostly shows the bar behind it, which its proud pixels pulled the mean in front of
    n, lab = cv2.connectedComponents(opened, connectivity=8)
    if n <= 1:
        none = np.zeros(part.shape, bool)
        return BarProud(none, none, none)
    off = (mean - d)[opened > 0]
    ids = lab[opened > 0]
    order = np.argsort(ids, kind="stable")
    ids, off = ids[order], off[order]
    starts = np.searchsorted(ids, np.arange(1, n))
    med = np.array([np.median(c) for c in np.split(off, starts[1:])])
    clear = np.zeros(n, bool)
    clear[1:] = med < -BAR_EDGE_BAND_M
    solid = np.zeros(n, bool)
    solid[1:] = med >= BAR_SOLID_M
    on = opened > 0
    return BarProud(on, clear[lab] & on, solid[lab] & on)


def _hull(region: NDArray[np.bool_]) -> NDArray[np.bool_]:
    contours, _ = cv2.findContours(
        region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    hull = np.zeros(region.shape, np.uint8)
    cv2.fillPoly(hull, [cv2.convexHull(np.vstack(contours))], 1)
    return hull.astype(bool)


def _support(
    frame: RgbdFrame,
    cfg: GeometricDetectorConfig,
    pts: NDArray[np.float32],
    valid: NDArray[np.bool_],
    plane: NDArray[np.float64],
    seed_region: NDArray[np.bool_] | None,
) -> tuple[NDArray[np.float32], NDArray[np.bool_], list[SceneObject]]:
    """Height above ``plane``, the support region's inliers, and the objects standing on it.
    The region: the connected patch of inliers overlapping ``seed_region`` most (the largest
    when None), holes closed."""
    with np.errstate(invalid="ignore"):
        height = (pts @ plane[:3].astype(np.float32) + np.float32(plane[3])).astype(np.float32)
        inlier = valid & (np.abs(height) < cfg.plane_distance_m)
    closed = cv2.morphologyEx(inlier.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if n < 2:
        raise PerceptionError(
            f"{frame.source or 'frame'}: the plane has no connected support region"
        )
    if seed_region is None:
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    else:
        overlap = np.bincount(lab[seed_region], minlength=n)
        overlap[0] = 0
        best = int(np.argmax(overlap)) if overlap.max() > 0 else 0
        if best == 0:
            raise PerceptionError(f"{frame.source or 'frame'}: the surface has no plane inliers")
    region = lab == best
    if seed_region is not None:  # a plane reaches beyond its patch (a seat's plane, the floor's)
        grown = cv2.dilate(seed_region.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
        region &= grown | _hull(seed_region)
    surface = region & inlier

    # the image hull of the support region: objects must stand inside it
    hull = _hull(region)
    with np.errstate(invalid="ignore"):
        above = valid & (height > cfg.min_object_height_m) & (height < cfg.max_object_height_m)
    above &= hull
    # the scatter test counts what is above the plane by more than its noise (a flat phone,
    # 8 mm, dark on a dark seat, is under min_object_height_m but far over 4 sigma)
    with np.errstate(invalid="ignore"):
        res = height[region & inlier]
        sigma = 1.4826 * float(np.median(np.abs(res - np.median(res)))) if res.size else 0.0
        low = max(CLEAR_MIN_HEIGHT_M, CLEAR_NOISE_K * sigma)
        scatter = valid & hull & (height > low) & (height < cfg.max_object_height_m)
    above |= clear_objects(scatter | above, valid, hull, cfg.min_object_area_px)
    if cfg.color_outliers:
        above |= color_outliers(frame.color, surface, hull, cfg)
    return height, surface, _components(above, height, cfg)


#: what the scatter test counts: above the plane by this much, and ``CLEAR_NOISE_K`` times
#: the plane's own noise (its inliers' robust deviation)
CLEAR_MIN_HEIGHT_M = 0.005
CLEAR_NOISE_K = 4.0
#: side of the window (px) over which depth's scatter above the surface is counted
CLEAR_WINDOW_PX = 11
#: share of a window's pixels above the surface that marks a clear object (the plane's own
#: noise is under 1%: 10 mm is 6 sigma of the D435's error at 1 m)
CLEAR_MIN_ABOVE = 0.12
#: a clear object's blob survives an opening of this diameter (px); seams do not
CLEAR_OPEN_PX = 9
#: share of a window's pixels without depth (inside the surface's hull) that marks one
CLEAR_MIN_HOLES = 0.5


def clear_objects(
    above: NDArray[np.bool_],
    valid: NDArray[np.bool_],
    hull: NDArray[np.bool_],
    min_area_px: int,
) -> NDArray[np.bool_]:
    """Transparent objects on a surface, from what a stereo camera gives on them: most of
    their pixels see through to the surface (its depth, its colour under a faint tint) or
    have no depth at all, and the rest scatter above the surface where the object's own
    texture (edges, highlights, a label) is matched. So no pixel run is solid enough for
    the object test, but the *density* of pixels above the surface, or of depth holes,
    over a window of ``CLEAR_WINDOW_PX`` is far above the plane's: a window with at least
    ``CLEAR_MIN_ABOVE`` of its pixels above, or ``CLEAR_MIN_HOLES`` without depth, inside
    the hull, is an object's."""
    k = (CLEAR_WINDOW_PX, CLEAR_WINDOW_PX)
    dens = cv2.blur(above.astype(np.float32), k)
    holes = cv2.blur((~valid & hull).astype(np.float32), k)
    out: NDArray[np.bool_] = hull & ((dens >= CLEAR_MIN_ABOVE) | (holes >= CLEAR_MIN_HOLES))
    # the window's reach around a solid object (or a solid hole) is not a clear object: the
    # density cue must not grow what the plain test finds
    # (solid: a run of at least ``min_area_px`` that survives a 3 x 3 opening)
    kk = np.ones(k, np.uint8)
    for solid in (above, ~valid & hull):
        opened = cv2.morphologyEx(solid.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
        big = np.zeros(n, bool)
        big[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_px
        core = big[lab].astype(np.uint8)
        out &= ~(cv2.dilate(core, kk).astype(bool) & ~core.astype(bool))
    # a clear object is a blob: lines of scatter (a seam, a surface's far edge where the
    # noise grows) are narrower than the window
    ell = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (CLEAR_OPEN_PX, CLEAR_OPEN_PX))
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, ell).astype(bool)


def _components(
    above: NDArray[np.bool_],
    height: NDArray[np.float32],
    cfg: GeometricDetectorConfig,
    min_area_px: int | None = None,
) -> list[SceneObject]:
    """The objects: connected components of ``above`` of at least ``min_area_px``
    (``min_object_area_px`` when None; a 3 x 3 opening first), largest first."""
    above_u8 = above.astype(np.uint8)
    if min_area_px is None:
        min_area_px = cfg.min_object_area_px
        above_u8 = np.asarray(
            cv2.morphologyEx(above_u8, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)), np.uint8
        )
    n, lab, stats, _ = cv2.connectedComponentsWithStats(above_u8, connectivity=8)
    objects: list[SceneObject] = []
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        if area < min_area_px:
            continue
        m = lab == i
        x, y, w, h = (int(v) for v in stats[i, :4])
        ys, xs = np.nonzero(m)
        (_, _), (rw, rh), _ = cv2.minAreaRect(np.stack([xs, ys], axis=1).astype(np.float32))
        dt = cv2.distanceTransform(
            np.pad(m[y : y + h, x : x + w], 1).astype(np.uint8), cv2.DIST_L2, 3
        )
        iy, ix = np.unravel_index(int(np.argmax(dt)), dt.shape)
        objects.append(
            SceneObject(
                box_xyxy=(float(x), float(y), float(x + w), float(y + h)),
                area_px=area,
                width_px=float(min(rw, rh)),
                height_p90_m=_p90(height[m]),
                inner_xy=(float(x + ix - 1), float(y + iy - 1)),
                mask=m,
            )
        )
    objects.sort(key=lambda o: -o.area_px)
    return objects


def _p90(h: NDArray[np.float32]) -> float:
    """The 90th percentile of the heights, m; an object with no height at all (found by
    colour on a bar, which has no plane) counts as 1 m (score 1)."""
    h = h[np.isfinite(h)]
    return float(np.percentile(h, 90)) if len(h) else 1.0


def color_outliers(
    color: NDArray[np.uint8],
    surface: NDArray[np.bool_],
    hull: NDArray[np.bool_],
    cfg: GeometricDetectorConfig,
) -> NDArray[np.bool_]:
    """Pixels inside ``hull`` whose colour is unlike the support surface's: CIELAB distance
    to the surface's median colour above max(color_min_delta, median + k x 1.4826 MAD)."""
    if surface.sum() < 100:
        return np.zeros(surface.shape, bool)
    lab = cv2.cvtColor(cv2.GaussianBlur(color, (3, 3), 0), cv2.COLOR_RGB2LAB).astype(np.float32)
    lab[..., 0] *= 100.0 / 255.0  # OpenCV's 8-bit Lab: L in 0-255, a and b offset by 128
    lab[..., 1:] -= 128.0
    ref = np.median(lab[surface], axis=0)
    d = np.linalg.norm(lab - ref, axis=2)
    ds = d[surface]
    med = float(np.median(ds))
    mad = float(np.median(np.abs(ds - med))) * 1.4826
    tau = max(cfg.color_min_delta, med + cfg.color_mad_k * mad)
    out = (d > tau) & hull
    return cv2.morphologyEx(out.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(
        bool
    )


def _surface_points(
    surface: NDArray[np.bool_], n: int, keep_off: NDArray[np.bool_], clearance_px: int
) -> NDArray[np.float32]:
    """About ``n`` points spread over the surface, each well inside it and at least
    ``clearance_px`` from every pixel of ``keep_off`` (the objects)."""
    if n <= 0:
        return np.zeros((0, 2), np.float32)
    inner = cv2.erode(surface.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    if keep_off.any() and clearance_px > 0:
        k = np.ones((2 * clearance_px + 1, 2 * clearance_px + 1), np.uint8)
        inner &= ~cv2.dilate(keep_off.astype(np.uint8), k).astype(bool)
    if not inner.any():
        inner = surface
    ys, xs = np.nonzero(inner)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    aspect = (x1 - x0) / max(1, y1 - y0)
    cols = max(1, int(round(np.sqrt(n * aspect))))
    rows = max(1, int(round(n / cols)))
    out: list[tuple[float, float]] = []
    for r in range(rows):
        for c in range(cols):
            cx = x0 + (c + 0.5) * (x1 - x0) / cols
            cy = y0 + (r + 0.5) * (y1 - y0) / rows
            sel = (np.abs(xs - cx) < 0.5 * (x1 - x0) / cols) & (
                np.abs(ys - cy) < 0.5 * (y1 - y0) / rows
            )
            if sel.sum() < 0.25 * ((x1 - x0) / cols) * ((y1 - y0) / rows):
                continue  # a cell mostly off the surface gives no prompt
            best = int(np.argmin((xs[sel] - cx) ** 2 + (ys[sel] - cy) ** 2))
            out.append((float(xs[sel][best]), float(ys[sel][best])))
    return np.asarray(out, np.float32).reshape(-1, 2)


#: kinds whose target detections carry the model's own pixels (``Detection.mask``, ORed into
#: the segmenter's mask): a rail's bars, which the segmenter, given their box and points,
#: keeps mostly the top faces of (the model's pixels cover 84 to 90% of a visible rail, none
#: off it). Surfaces with a plane are left to the segmenter: a clear object's see-through
#: pixels lie on the plane and would be lit.
OWN_PIXELS_KINDS: frozenset[Kind] = frozenset({"rail"})


class GeometricDetector:
    """Detector backend ``geometric`` (see the module docstring)."""

    name = "geometric"

    def __init__(self, cfg: GeometricDetectorConfig):
        self.cfg = cfg
        self._cache: tuple[int, Kind | None, SceneGeometry] | None = None
        self._kind: Kind | None = None
        self._warned = False

    def scene(self, frame: RgbdFrame, kind: Kind | None = None) -> SceneGeometry:
        """The analysis of ``frame`` for ``kind`` (the last target pass's when None),
        computed once per frame object and kind."""
        kind = kind if kind is not None else self._kind
        if frame.T_base_camera is None:
            if kind is not None and not self._warned:
                log.warning(
                    "%s: no camera pose (frame in the camera frame): the surface kinds need "
                    "the base frame, so the geometric detector takes the largest plane",
                    frame.source or "frame",
                )
                self._warned = True
            kind = None
        if self._cache is None or self._cache[:2] != (id(frame), kind):
            self._cache = (id(frame), kind, analyse(frame, self.cfg, kind))
        return self._cache[2]

    def _target(
        self,
        frame: RgbdFrame,
        g: SceneGeometry,
        part: NDArray[np.bool_],
        objects: NDArray[np.bool_],
        phrase: str,
    ) -> Detection:
        """One target box around a part of the surface, with point prompts on it (foreground)
        and on the objects inside its box (background). Score: the share of the box's depth
        pixels that are the part (1 for a bar, which has no plane of its own)."""
        ys, xs = np.nonzero(part)
        snap, w, h = self.cfg.border_snap_px, frame.width, frame.height
        bx0 = 0 if xs.min() <= snap else int(xs.min())
        by0 = 0 if ys.min() <= snap else int(ys.min())
        bx1 = w if xs.max() + 1 >= w - snap else int(xs.max() + 1)
        by1 = h if ys.max() + 1 >= h - snap else int(ys.max() + 1)
        box = (float(bx0), float(by0), float(bx1), float(by1))
        if g.kind == "rail":
            score = 1.0
        else:
            valid = np.isfinite(g.height_m[by0:by1, bx0:bx1])
            score = float(part[by0:by1, bx0:bx1].sum() / max(1, valid.sum()))
            if g.parts:  # a kind's part is found by its model: a small one in a wide box too
                score = max(score, 0.5)
        n_pts = self.cfg.surface_prompt_points
        if len(g.parts) > 1 and part is not g.parts[0]:
            n_pts = max(4, n_pts // 4)
        pos = _surface_points(part, n_pts, objects, self.cfg.object_box_pad_px)
        neg = np.asarray(
            [
                o.inner_xy
                for o in g.objects
                if o.segment
                and (not g.parts or (bx0 <= o.inner_xy[0] < bx1 and by0 <= o.inner_xy[1] < by1))
            ],
            np.float32,
        ).reshape(-1, 2)
        return Detection(
            box_xyxy=box,
            score=min(1.0, score),
            phrase=phrase,
            points_xy=np.concatenate([pos, neg]).astype(np.float32),
            point_labels=np.concatenate([np.ones(len(pos)), np.zeros(len(neg))]).astype(np.float32),
            mask=part.copy()
            if g.kind in OWN_PIXELS_KINDS or (g.kind == "chair" and part is not g.parts[0])
            else None,
            within=g.within,
        )

    def detect(
        self,
        frame: RgbdFrame,
        phrase: str,
        box_threshold: float,
        role: DetectionRole = "target",
    ) -> list[Detection]:
        if role == "target":
            self._kind = require_kind(phrase)
            g = self.scene(frame, self._kind)
            objects = np.zeros(g.surface.shape, bool)
            for o in g.objects:
                objects |= o.mask
            out = [
                self._target(frame, g, part, objects, phrase) for part in g.parts or (g.surface,)
            ]
            return [d for d in out if d.score >= box_threshold]
        g = self.scene(frame)
        # the paper's fixed phrases pick their kind; any other fine phrase gets both kinds;
        # the non-target pass gets every object
        word = phrase.strip().lower()
        every = role == "nontarget"
        want_thin = every or word != "accessories"
        want_small = every or word != "string"
        out = []
        for o in g.objects:
            thin = o.width_px <= self.cfg.thin_max_width_px
            small = o.area_px < self.cfg.small_max_area_px
            if not (every or (thin and want_thin) or (small and want_small)):
                continue
            score = float(np.clip(o.height_p90_m / (3.0 * self.cfg.min_object_height_m), 0.0, 1.0))
            if score >= box_threshold:
                pad = self.cfg.object_box_pad_px
                x0, y0, x1, y1 = o.box_xyxy
                box = (
                    max(0.0, x0 - pad),
                    max(0.0, y0 - pad),
                    min(frame.width, x1 + pad),
                    min(frame.height, y1 + pad),
                )
                out.append(Detection(box, score, phrase, mask=o.mask, segment=o.segment))
        return sorted(out, key=lambda d: -d.score)
