"""The surface vocabulary: phrases to kinds, and each kind's model on ray-cast box scenes."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from perception.config import GeometricDetectorConfig
from perception.geometric import GeometricDetector
from perception.vocabulary import VOCABULARY, kind_of, require_kind
from uvd.errors import ConfigError
from uvd.frame import CameraIntrinsics, RgbdFrame
from uvd.geometry import look_at

pytestmark = pytest.mark.fast

Box = tuple[tuple[float, float, float], tuple[float, float, float]]  # min corner, max corner


@pytest.mark.parametrize(
    ("phrase", "kind"),
    [
        ("white table", "table"),
        ("Wooden TABLES", "table"),
        ("over-bed table", "table"),
        ("bedside tables", "table"),
        ("nightstand", "table"),
        ("railing", "rail"),
        ("bed railing", "rail"),
        ("the bed rails", "rail"),
        ("grab bars", "rail"),
        ("black chair", "chair"),
        ("geriatric chair", "chair"),
        ("chair seat", "seat"),
        ("stools", "seat"),
        ("armrests", "armrest"),
        ("backrest", "backrest"),
        ("floor", "floor"),
        ("mattress", "bed"),
        ("cabinet doors", "wall"),
        ("door handle", "handle"),
        ("knobs", "handle"),
    ],
)
def test_phrases_name_their_kind(phrase: str, kind: str) -> None:
    assert kind_of(phrase) == kind


def test_every_synonym_names_its_own_kind() -> None:
    for kind, syns in VOCABULARY.items():
        for s in syns:
            assert kind_of(s) == kind, s


@pytest.mark.parametrize("phrase", ["window", "string", "accessories", "patient", "tablet"])
def test_an_unknown_phrase_is_one_line_listing_kinds_and_grounding_dino(phrase: str) -> None:
    with pytest.raises(ConfigError) as e:
        require_kind(phrase)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and repr(phrase) in msg and "grounding-dino" in msg
    assert all(k in msg for k in VOCABULARY)


def _render(
    boxes: list[tuple[Box, tuple[int, int, int]]],
    eye: tuple[float, float, float],
    aim: tuple[float, float, float],
) -> RgbdFrame:
    """Ray-cast axis-aligned boxes (base frame) into a 320 x 240 frame with a known pose."""
    h, w = 240, 320
    k = CameraIntrinsics(280.0, 280.0, 160.0, 120.0, w, h)
    T = look_at(eye, aim)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays_c = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=2)
    rays = rays_c @ T[:3, :3].T
    o = T[:3, 3]
    best = np.full((h, w), np.inf)
    color = np.zeros((h, w, 3), np.uint8)
    for (lo, hi), rgb in boxes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (np.asarray(lo) - o) / rays
            t2 = (np.asarray(hi) - o) / rays
        tn = np.nanmax(np.minimum(t1, t2), axis=2)
        tf = np.nanmin(np.maximum(t1, t2), axis=2)
        hit = (tn <= tf) & (tn > 0) & (tn < best)
        best[hit] = tn[hit]
        color[hit] = rgb
    depth = np.where(np.isfinite(best), best, np.nan).astype(np.float32)  # z of a ray = t
    rng = np.random.default_rng(0)
    depth += rng.normal(0.0, 0.001, depth.shape).astype(np.float32)
    return RgbdFrame(color, depth, k, T_base_camera=T, source="boxes")


def _mask_of(frame: RgbdFrame, lo: tuple[float, ...], hi: tuple[float, ...]) -> np.ndarray:
    T = np.asarray(frame.T_base_camera)
    p = frame.points_camera() @ T[:3, :3].T + T[:3, 3]
    m = np.ones(frame.depth_m.shape, bool)
    for a in range(3):
        m &= (p[..., a] >= lo[a] - 0.004) & (p[..., a] <= hi[a] + 0.004)
    return m


FLOOR: Box = ((-0.5, -1.5, -0.77), (2.5, 1.5, -0.75))
TABLE: Box = ((0.6, -0.45, -0.03), (1.2, 0.45, 0.0))
BOOK: Box = ((0.8, -0.1, 0.0), (0.95, 0.1, 0.04))


def test_table_and_floor_are_told_apart_in_the_base_frame() -> None:
    f = _render(
        [(FLOOR, (120, 118, 112)), (TABLE, (230, 230, 225)), (BOOK, (200, 60, 40))],
        (0.2, 0.0, 0.55),
        (0.9, 0.0, -0.3),
    )
    det = GeometricDetector(GeometricDetectorConfig())
    top = _mask_of(f, (0.6, -0.45, -0.004), (1.2, 0.45, 0.0))
    (t,) = det.detect(f, "white tables", 0.35)
    g = det.scene(f)
    assert g.kind == "table"
    assert (g.surface & top).sum() >= 0.9 * g.surface.sum()  # the table top, not the floor
    book = _mask_of(f, BOOK[0], BOOK[1]) & ~top
    assert any((o.mask & book).sum() > 0.5 * book.sum() for o in g.objects)
    det.detect(f, "floor", 0.35)
    gf = det.scene(f)
    floor = _mask_of(f, (-0.5, -1.5, -0.754), (2.5, 1.5, -0.75))
    assert gf.kind == "floor" and (gf.surface & floor).sum() >= 0.9 * gf.surface.sum()
    assert t.box_xyxy != det.detect(f, "floor", 0.35)[0].box_xyxy


MATTRESS: Box = ((0.65, -1.0, -0.35), (1.55, 1.0, -0.16))


def _bed_rail(grey_boxes: list[Box]) -> RgbdFrame:
    """The floor, a mattress, and ``grey_boxes`` (bars, posts, holders) in the rails' grey,
    seen from the robot's side of the bed."""
    return _render(
        [(FLOOR, (120, 118, 112)), (MATTRESS, (150, 185, 215))]
        + [(b, (225, 228, 232)) for b in grey_boxes],
        (0.15, 0.0, 0.45),
        (0.75, 0.0, -0.1),
    )


def test_rail_is_the_thin_bar_above_the_bed_not_the_mattress() -> None:
    bar: Box = ((0.6, -0.5, 0.01), (0.63, 0.6, 0.05))
    posts = [((0.6, y - 0.015, -0.16), (0.63, y + 0.015, 0.01)) for y in (-0.45, 0.05, 0.55)]
    f = _bed_rail([bar, *posts])
    det = GeometricDetector(GeometricDetectorConfig())
    boxes = det.detect(f, "bed rail", 0.35)
    g = det.scene(f)
    assert g.kind == "rail" and boxes
    rail = _mask_of(f, bar[0], bar[1])
    top = _mask_of(f, MATTRESS[0], MATTRESS[1])
    assert (g.surface & rail).sum() >= 0.8 * rail.sum()
    assert (g.surface & top).sum() <= 0.02 * g.surface.sum()
    # the segmenter's mask is kept to the rail's band: the mattress below it is left out
    within = boxes[0].within
    assert within is not None and within[rail].mean() >= 0.95
    assert (within & top).sum() <= 0.05 * top.sum()
    # the bed itself is the mattress
    det.detect(f, "mattress", 0.35)
    gb = det.scene(f)
    assert (gb.surface & top).sum() >= 0.9 * gb.surface.sum()


def test_a_low_view_along_the_rail_takes_the_mattress_strip_for_the_bed() -> None:
    """A multi-view run's low view along a bed rail (camera 0.44 m up, 0.31 m in front of
    the bars) sees the mattress as a strip under 0.2 m wide: the floor was then taken for
    the bed, the mattress for the rail's band, and the top bar was not found ("no rail found
    in view"; the bench's views on 2026-12-25). The strip is the bed, and the top bar the
    rail."""
    floor: Box = ((-0.5, -1.5, -0.57), (2.5, 1.5, -0.55))
    bar: Box = ((0.605, -1.0, 0.01), (0.635, 1.0, 0.05))
    low: Box = ((0.605, -1.0, -0.215), (0.635, 1.0, -0.185))
    posts = [((0.605, y - 0.015, -0.215), (0.635, y + 0.015, 0.01)) for y in (-0.3, 0.3)]
    grey = [(b, (225, 228, 232)) for b in (bar, low, *posts)]
    f = _render(
        [(floor, (120, 118, 112)), (MATTRESS, (150, 185, 215)), *grey],
        (0.31, 0.6, 0.44),
        (0.62, 0.6, -0.17),
    )
    g = GeometricDetector(GeometricDetectorConfig()).scene(f, "rail")
    rail = _mask_of(f, bar[0], bar[1])
    found = np.any(np.stack(g.parts), axis=0)
    assert (found & rail).sum() >= 0.9 * rail.sum()
    top = _mask_of(f, MATTRESS[0], MATTRESS[1])
    assert (found & top).sum() <= 0.02 * top.sum()  # the mattress is not the rail


def test_a_box_hung_on_the_rail_in_its_colour_is_cut_off_and_the_bars_are_the_detection() -> None:
    bar: Box = ((0.6, -0.5, 0.01), (0.63, 0.6, 0.05))
    posts = [((0.6, y - 0.015, -0.16), (0.63, y + 0.015, 0.01)) for y in (-0.45, 0.55)]
    holder: Box = ((0.56, 0.1, -0.08), (0.66, 0.2, 0.055))  # 100 mm, over the 30 mm bar
    f = _bed_rail([bar, holder, *posts])
    det = GeometricDetector(GeometricDetectorConfig())
    boxes = det.detect(f, "bed rail", 0.35)
    g = det.scene(f)
    box_px = _mask_of(f, holder[0], holder[1])
    rail = _mask_of(f, bar[0], bar[1]) & ~box_px
    assert boxes and all(d.mask is not None for d in boxes)  # the bars' own pixels
    own = np.zeros(rail.shape, bool)
    for d in boxes:
        assert d.mask is not None
        own |= d.mask
    assert (own & rail).sum() >= 0.8 * rail.sum()
    assert (own & box_px).sum() <= 0.1 * box_px.sum()  # the box is not the rail
    objs = det.detect(f, "objects", 0.0, role="nontarget")
    found = np.zeros(rail.shape, bool)
    for d in objs:
        assert d.mask is not None
        found |= d.mask
    assert (found & box_px).sum() >= 0.6 * box_px.sum()  # it is an object, by its own pixels
    assert g.kind == "rail"


def test_a_rail_cut_short_by_two_holders_in_its_colour_is_still_the_rail() -> None:
    # 0.6 m of bar, two 80 mm holders across it: no piece left is 0.3 m long, together they
    # are the rail (seed 1, pose 0 of the protocol found none before the pieces were joined)
    bar: Box = ((0.6, -0.3, 0.01), (0.63, 0.3, 0.05))
    posts = [((0.6, y - 0.015, -0.16), (0.63, y + 0.015, 0.01)) for y in (-0.28, 0.28)]
    holders: list[Box] = [
        ((0.56, -0.12, -0.08), (0.66, -0.04, 0.055)),
        ((0.56, 0.08, -0.08), (0.66, 0.16, 0.055)),
    ]
    f = _bed_rail([bar, *holders, *posts])
    det = GeometricDetector(GeometricDetectorConfig())
    boxes = det.detect(f, "bed rail", 0.35)
    g = det.scene(f)
    held = np.zeros(f.depth_m.shape, bool)
    for h in holders:
        held |= _mask_of(f, h[0], h[1])
    rail = _mask_of(f, bar[0], bar[1]) & ~held
    assert g.kind == "rail" and len(g.parts) >= 3 and boxes
    assert (g.surface & rail).sum() >= 0.8 * rail.sum()
    assert (g.surface & held).sum() <= 0.1 * held.sum()


#: a geriatric chair: blue seat and armrests, dark panels under the armrests and backrest
SEAT: Box = ((0.6, -0.25, -0.3), (1.1, 0.25, -0.2))
ARMS: list[Box] = [((0.6, y - 0.05, 0.0), (1.1, y + 0.05, 0.06)) for y in (-0.31, 0.31)]
PANELS: list[Box] = [((0.62, y - 0.03, -0.2), (1.08, y + 0.03, 0.0)) for y in (-0.31, 0.31)]
BACK: Box = ((1.1, -0.36, -0.3), (1.2, 0.36, 0.45))


def _chair(extra: list[tuple[Box, tuple[int, int, int]]]) -> RgbdFrame:
    blue, dark = (85, 110, 140), (70, 72, 78)
    return _render(
        [(FLOOR, (120, 118, 112)), (SEAT, blue), (BACK, dark), *extra]
        + [(a, blue) for a in ARMS]
        + [(p, dark) for p in PANELS],
        (0.25, 0.0, 0.45),
        (0.85, 0.0, -0.2),
    )


def test_chair_is_its_seat_armrests_and_backrest_seat_is_the_seat_alone() -> None:
    f = _chair([])
    det = GeometricDetector(GeometricDetectorConfig())
    chair = det.detect(f, "geriatric chair", 0.35)
    assert len(chair) >= 2  # the seat, and the armrests (one piece here: the back joins them)
    g = det.scene(f)
    arm_px = _mask_of(f, (0.6, -0.36, 0.0), (1.1, -0.26, 0.06)) | _mask_of(
        f, (0.6, 0.26, 0.0), (1.1, 0.36, 0.06)
    )
    assert (g.surface & arm_px).sum() >= 0.5 * arm_px.sum()
    # and the backrest: the near-vertical face behind the seat, above it
    back_px = _mask_of(f, (1.09, -0.36, -0.15), (1.11, 0.36, 0.45))
    assert back_px.sum() > 1000
    assert (g.surface & back_px).sum() >= 0.5 * back_px.sum()
    assert len(det.detect(f, "seat", 0.35)) == 1
    gs = det.scene(f)
    seat_px = _mask_of(f, (0.6, -0.25, -0.204), (1.1, 0.25, -0.2))
    assert (gs.surface & seat_px).sum() >= 0.9 * gs.surface.sum()
    assert not (gs.surface & back_px).any()


def test_a_dark_thing_on_an_armrest_is_an_object_though_the_panel_under_it_is_dark_too() -> None:
    # the armrest's part holds its blue top and the dark panel under it; the colour test's
    # reference is the top's, so a dark case lying on the top is an object (it was part of
    # the armrest, and lit, when the reference was the whole part's colour spread)
    case: Box = ((0.75, 0.28, 0.06), (0.9, 0.34, 0.075))  # glasses' case, 15 mm, on the top
    f = _chair([(case, (40, 30, 25))])
    det = GeometricDetector(GeometricDetectorConfig())
    targets = det.detect(f, "geriatric chair", 0.35)
    case_px = _mask_of(f, case[0], case[1]) & ~_mask_of(f, ARMS[1][0], ARMS[1][1])
    assert case_px.sum() > 200
    objs = det.detect(f, "objects", 0.0, role="nontarget")
    found = np.zeros(case_px.shape, bool)
    for d in objs:
        assert d.mask is not None
        found |= d.mask
    assert (found & case_px).sum() >= 0.6 * case_px.sum()
    own = np.zeros(case_px.shape, bool)
    for d in targets[1:]:  # the armrests' own pixels leave the case out
        assert d.mask is not None
        own |= d.mask
    assert own.any() and (own & case_px).sum() <= 0.1 * case_px.sum()


def test_without_a_camera_pose_the_largest_plane_and_one_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    f = _render(
        [(FLOOR, (120, 118, 112)), (TABLE, (230, 230, 225))], (0.2, 0.0, 0.55), (0.9, 0.0, -0.3)
    )
    bare = RgbdFrame(f.color, f.depth_m, f.intrinsics, source="no pose")
    det = GeometricDetector(GeometricDetectorConfig())
    with caplog.at_level(logging.WARNING, logger="perception.geometric"):
        a = det.detect(bare, "table", 0.0)
        b = det.detect(bare, "floor", 0.0)
    assert a and b and a[0].box_xyxy == b[0].box_xyxy  # the same plane whatever the kind
    warned = [r for r in caplog.records if "largest plane" in r.getMessage()]
    assert len(warned) == 1
    with pytest.raises(ConfigError, match="grounding-dino"):
        det.detect(bare, "window", 0.35)  # the words are still checked
