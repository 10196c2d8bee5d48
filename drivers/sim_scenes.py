"""The hospital scene library of the simulated camera: the paper's five targets and its objects.

Every builder works in the arm's base frame (metres, z up; the arm base at the origin, the
target in front of it along +x, its nearest point 0.45 to 0.6 m away, as the paper's 40 to
70 cm). A :class:`Target` is the furniture: its parts to be cleaned (label ``TARGET``; the
geriatric chair's seat and armrests as two scored ``surface`` names), the parts that are not
(legs, mattress, floor: label ``CONTEXT``), and the places objects are put on
(:class:`Support`). Objects are built at the origin, resting on z = 0, and are placed by
:func:`place_objects`. Sizes and colours follow the real things (a phone 150 x 72 x 8 mm, a
pulse oximeter 60 x 35 x 30 mm, 7 mm oxygen tubing, ...); the water bottle and the clear
oxygen tube are transparent (see ``SceneObject.transparency``): the hard cases, with the
eyeglasses' 3 mm frames and the thin tubes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.meshes import TARGET, SceneObject, box, cylinder, place, scene_object, tube

#: label of furniture parts that are neither target nor object (legs, mattress, floor)
CONTEXT = 9
#: first label of placed objects (each object in a scene gets its own, in order)
OBJECT0 = 10


@dataclass(frozen=True)
class Support:
    """A rectangle objects rest on: centre (x, y, z top), size (along x, along y), in the base
    frame; ``drape``: the support is a bar (a rail) that long objects hang over."""

    center: tuple[float, float, float]
    size: tuple[float, float]
    drape: bool = False


@dataclass(frozen=True)
class Target:
    name: str
    prompt: str
    parts: tuple[SceneObject, ...]
    supports: tuple[Support, ...]
    objects: tuple[str, ...]  # names in OBJECTS that the paper put on this target
    look_at: tuple[float, float, float]

    @property
    def surfaces(self) -> tuple[str, ...]:
        """The names of the separately scored target surfaces ('' when there is one)."""
        return tuple(dict.fromkeys(p.surface for p in self.parts if p.label == TARGET))


def _floor(z: float) -> SceneObject:
    return scene_object(
        "floor", [box((4.0, 4.0, 0.02), (0.8, 0.0, z - 0.01))], (120, 118, 112), CONTEXT
    )


# ----------------------------------------------------------------------------- targets
def white_table() -> Target:
    top = scene_object(
        "white tabletop", [box((0.6, 0.9, 0.03), (0.85, 0.0, -0.015))], (236, 236, 230), TARGET
    )
    legs = scene_object(
        "table legs",
        [
            box((0.04, 0.04, 0.72), (0.85 + sx * 0.26, sy * 0.41, -0.39))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ],
        (160, 160, 165),
        CONTEXT,
    )
    return Target(
        "white tabletop",
        "white table",
        (top, legs, _floor(-0.75)),
        (Support((0.85, 0.0, 0.0), (0.5, 0.8)),),
        TABLE_OBJECTS,
        (0.85, 0.0, 0.0),
    )


def wooden_table() -> Target:
    top = scene_object(
        "wooden tabletop",
        [box((0.6, 0.9, 0.03), (0.85, 0.0, -0.015))],
        (150, 104, 62),
        TARGET,
        texture="wood",
    )
    legs = scene_object(
        "table legs",
        [
            box((0.05, 0.05, 0.72), (0.85 + sx * 0.25, sy * 0.4, -0.39))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ],
        (90, 62, 40),
        CONTEXT,
    )
    return Target(
        "wooden tabletop",
        "wooden table",
        (top, legs, _floor(-0.75)),
        (Support((0.85, 0.0, 0.0), (0.5, 0.8)),),
        TABLE_OBJECTS,
        (0.85, 0.0, 0.0),
    )


def bed_railing() -> Target:
    # a hospital bed's side rail along the near side (two 30 x 40 mm bars on posts) and its
    # tailboard at the foot; the mattress behind them
    x0, z_top = 0.62, 0.05
    bars = [
        box((0.03, 1.1, 0.04), (x0, 0.05, z_top - 0.02)),
        box((0.03, 1.1, 0.03), (x0, 0.05, z_top - 0.2)),
    ]
    posts = [box((0.03, 0.03, 0.25), (x0, y, z_top - 0.14)) for y in (-0.45, 0.05, 0.55)]
    tail = [box((0.5, 0.04, 0.35), (x0 + 0.28, -0.62, z_top - 0.12))]
    rail = scene_object("bed railing", bars + posts + tail, (225, 228, 232), TARGET)
    mattress = scene_object(
        "mattress",
        [box((0.9, 2.0, 0.18), (x0 + 0.47, 0.4, z_top - 0.3))],
        (150, 185, 215),
        CONTEXT,
    )
    frame = scene_object(
        "bed frame",
        [box((0.95, 2.05, 0.1), (x0 + 0.47, 0.4, z_top - 0.44))],
        (110, 110, 115),
        CONTEXT,
    )
    return Target(
        "bed railing with tailboard",
        "railing",
        (rail, mattress, frame, _floor(-0.55)),
        (
            Support((x0, 0.05, z_top), (0.03, 0.9), drape=True),
            Support((x0 + 0.28, -0.62, z_top + 0.055), (0.42, 0.04), drape=True),
        ),
        BED_OBJECTS,
        (x0 + 0.05, 0.0, z_top - 0.1),
    )


def black_chair() -> Target:
    cx, z_seat = 0.85, -0.25
    seat = [
        box((0.45, 0.45, 0.05), (cx, 0.0, z_seat - 0.025)),
        box((0.05, 0.45, 0.5), (cx + 0.22, 0.0, z_seat + 0.25)),
    ]
    chair = scene_object("black high chair", seat, (32, 32, 35), TARGET)
    legs = scene_object(
        "chair legs",
        [
            box((0.03, 0.03, 0.45), (cx + sx * 0.2, sy * 0.2, z_seat - 0.27))
            for sx in (-1, 1)
            for sy in (-1, 1)
        ],
        (60, 60, 62),
        CONTEXT,
    )
    return Target(
        "black high chair",
        "black chair",
        (chair, legs, _floor(-0.5)),
        (Support((cx - 0.03, 0.0, z_seat), (0.36, 0.38)),),
        CHAIR_OBJECTS,
        (cx, 0.0, z_seat + 0.1),
    )


def geriatric_chair() -> Target:
    cx, z_seat = 0.85, -0.2
    seat = scene_object(
        "geriatric chair seat",
        [box((0.5, 0.5, 0.1), (cx, 0.0, z_seat - 0.05))],
        (85, 110, 140),
        TARGET,
        surface="seat",
    )
    arms = scene_object(
        "geriatric chair armrests",
        [box((0.5, 0.1, 0.06), (cx, sy * 0.31, z_seat + 0.2)) for sy in (-1, 1)],
        (85, 110, 140),
        TARGET,
        surface="armrests",
    )
    rest = [box((0.1, 0.72, 0.7), (cx + 0.3, 0.0, z_seat + 0.25))]
    rest += [box((0.45, 0.06, 0.2), (cx, sy * 0.31, z_seat + 0.07)) for sy in (-1, 1)]  # arm panels
    rest += [box((0.6, 0.7, 0.15), (cx + 0.02, 0.0, z_seat - 0.25))]  # base
    body = scene_object("geriatric chair back and base", rest, (70, 72, 78), CONTEXT)
    return Target(
        "geriatric chair",
        "geriatric chair",
        (seat, arms, body, _floor(-0.45)),
        (
            Support((cx - 0.04, 0.0, z_seat), (0.38, 0.4)),
            Support((cx - 0.04, 0.31, z_seat + 0.23), (0.38, 0.06)),
            Support((cx - 0.04, -0.31, z_seat + 0.23), (0.38, 0.06)),
        ),
        CHAIR_OBJECTS,
        (cx, 0.0, z_seat + 0.05),
    )


# ----------------------------------------------------------------------------- objects
def ear_thermometer() -> SceneObject:
    return scene_object(
        "ear thermometer",
        [
            cylinder(0.018, 0.13, (0.0, 0.0, 0.018), axis="x"),
            cylinder(0.008, 0.025, (0.075, 0.0, 0.018), axis="x"),
        ],
        (245, 245, 250),
        0,
    )


def oximeter() -> SceneObject:
    return scene_object(
        "oximeter",
        [
            box((0.06, 0.035, 0.03), (0.0, 0.0, 0.015)),
            box((0.025, 0.02, 0.003), (0.0, 0.0, 0.0315)),
        ],
        (40, 90, 170),
        0,
    )


def eyeglasses() -> SceneObject:
    rims = []
    for sx in (-0.032, 0.032):
        for w, h, dx, dy in (
            (0.05, 0.003, 0, 0.02),
            (0.05, 0.003, 0, -0.02),
            (0.003, 0.04, 0.025, 0),
            (0.003, 0.04, -0.025, 0),
        ):
            rims.append(box((w, h, 0.004), (sx + dx, dy, 0.002)))
    rims.append(box((0.014, 0.003, 0.004), (0.0, 0.01, 0.002)))
    rims.append(box((0.13, 0.003, 0.004), (0.0, -0.03, 0.008)))
    return scene_object("eyeglasses", rims, (40, 30, 25), 0)


def mobile_phone() -> SceneObject:
    return scene_object(
        "mobile phone", [box((0.150, 0.072, 0.008), (0.0, 0.0, 0.004))], (25, 25, 30), 0
    )


def water_bottle() -> SceneObject:
    # a 0.5 l bottle lying on its side: clear plastic, a blue cap
    body = cylinder(0.033, 0.2, (0.0, 0.0, 0.033), axis="x")
    cap = cylinder(0.015, 0.02, (0.11, 0.0, 0.033), axis="x")
    return scene_object("water bottle", [body, cap], (200, 215, 230), 0, transparency=0.7)


def thin_orange_book() -> SceneObject:
    return scene_object(
        "thin orange book", [box((0.23, 0.16, 0.01), (0.0, 0.0, 0.005))], (235, 120, 30), 0
    )


def thick_black_book() -> SceneObject:
    return scene_object(
        "thick black book", [box((0.24, 0.17, 0.05), (0.0, 0.0, 0.025))], (28, 28, 30), 0
    )


def tissue_pack() -> SceneObject:
    return scene_object(
        "tissue pack", [box((0.11, 0.055, 0.03), (0.0, 0.0, 0.015))], (250, 250, 248), 0
    )


def disinfectant() -> SceneObject:
    # a 0.5 l bottle in a wire holder hooked over the rail: hangs on the far... near side
    bottle = cylinder(0.035, 0.2, (-0.06, 0.0, -0.14), axis="z")
    pump = cylinder(0.01, 0.04, (-0.06, 0.0, -0.02), axis="z")
    holder = tube([(-0.02, 0.0, 0.01), (0.02, 0.0, 0.01), (0.02, 0.0, -0.03)], 0.003)
    holder += tube([(-0.02, 0.0, 0.01), (-0.02, 0.0, -0.06), (-0.1, 0.0, -0.06)], 0.003)
    return scene_object("disinfectant with holder", [bottle, pump, *holder], (230, 235, 240), 0)


def _draped(
    name: str, r: float, rgb: tuple[int, int, int], drop: float, **kw: float
) -> SceneObject:
    # over a 30 mm bar: down both sides by ``drop``, a loop on the near side
    pts = [
        (-0.02 - 0.04, 0.03, -drop),
        (-0.02, 0.0, -drop / 3),
        (-0.02, 0.0, r),
        (0.02, 0.0, r),
        (0.02, 0.0, -drop / 2),
        (0.05, -0.02, -drop),
    ]
    return scene_object(name, tube(pts, r), rgb, 0, **kw)


def oxygen_tube_thick() -> SceneObject:
    return _draped("thick oxygen tube", 0.011, (200, 220, 235), 0.2, transparency=0.3)


def oxygen_tube_clear() -> SceneObject:
    return _draped("clear oxygen tube", 0.0035, (215, 230, 235), 0.22, transparency=0.7)


def oxygen_tube_green() -> SceneObject:
    return _draped("green oxygen tube", 0.0035, (80, 190, 110), 0.18)


def drainage_tube() -> SceneObject:
    return _draped("orange drainage tube", 0.006, (240, 130, 40), 0.25)


def jacket() -> SceneObject:
    # a folded jacket: a body with a collar roll and a sleeve lying across it
    parts = [
        box((0.32, 0.28, 0.04), (0.0, 0.0, 0.02)),
        cylinder(0.025, 0.28, (-0.15, 0.0, 0.045), axis="x", yaw=np.pi / 2),
        cylinder(0.03, 0.3, (0.03, 0.02, 0.05), axis="x", yaw=0.5),
    ]
    return scene_object("jacket", parts, (60, 80, 120), 0)


OBJECTS: dict[str, Callable[[], SceneObject]] = {
    "ear thermometer": ear_thermometer,
    "oximeter": oximeter,
    "eyeglasses": eyeglasses,
    "mobile phone": mobile_phone,
    "water bottle": water_bottle,
    "thin orange book": thin_orange_book,
    "thick black book": thick_black_book,
    "tissue pack": tissue_pack,
    "disinfectant with holder": disinfectant,
    "thick oxygen tube": oxygen_tube_thick,
    "clear oxygen tube": oxygen_tube_clear,
    "green oxygen tube": oxygen_tube_green,
    "orange drainage tube": drainage_tube,
    "jacket": jacket,
}
TABLE_OBJECTS = (
    "ear thermometer",
    "oximeter",
    "eyeglasses",
    "mobile phone",
    "water bottle",
    "thin orange book",
    "thick black book",
    "tissue pack",
)
BED_OBJECTS = (
    "disinfectant with holder",
    "thick oxygen tube",
    "clear oxygen tube",
    "green oxygen tube",
    "orange drainage tube",
)
CHAIR_OBJECTS = (
    "jacket",
    "eyeglasses",
    "mobile phone",
    "water bottle",
    "thin orange book",
    "thick black book",
)
DRAPED = {
    "disinfectant with holder",
    "thick oxygen tube",
    "clear oxygen tube",
    "green oxygen tube",
    "orange drainage tube",
}

TARGETS: dict[str, Callable[[], Target]] = {
    "white tabletop": white_table,
    "wooden tabletop": wooden_table,
    "bed railing": bed_railing,
    "black high chair": black_chair,
    "geriatric chair": geriatric_chair,
}


def _footprint(o: SceneObject) -> float:
    xy = o.vertices[:, :2]
    return float(np.linalg.norm(xy - xy.mean(axis=0), axis=1).max())


def place_objects(
    target: Target,
    names: list[str],
    rng: np.random.Generator,
    accept: Callable[[NDArray[np.float64]], bool] | None = None,
) -> list[SceneObject]:
    """``names`` placed at random on the target's supports without overlapping (rejection
    sampling of position and yaw, footprints as circles; draped ones across a rail), each with
    its own label from ``OBJECT0`` on; ``accept(centre)`` may narrow where (e.g. in view)."""
    placed: list[tuple[NDArray[np.float64], float]] = []
    out = []
    for i, name in enumerate(names):
        o = OBJECTS[name]()
        mid = o.vertices[:, :2].mean(axis=0)  # placed by its footprint's centre
        o = dataclasses.replace(o, vertices=o.vertices - np.r_[mid, 0.0])
        r = _footprint(o)
        for attempt in range(200):
            s = target.supports[int(rng.integers(len(target.supports)))]
            c, size = np.asarray(s.center), np.asarray(s.size)
            if s.drape:
                # across the bar: the object's x axis across it, any place along it
                along = 0 if size[0] > size[1] else 1
                at = c.copy()
                at[along] += rng.uniform(-size[along] / 2, size[along] / 2)
                yaw = 0.0 if along == 1 else np.pi / 2
                yaw += rng.uniform(-0.15, 0.15)
                r_eff = 0.06
            else:
                at = c + np.r_[rng.uniform(-1, 1, 2) * np.maximum(size / 2 - r * 0.6, 0.0), 0.0]
                yaw, r_eff = rng.uniform(-np.pi, np.pi), r
            free = all(np.linalg.norm(at[:2] - p[:2]) > r_eff + q for p, q in placed)
            if (free and (accept is None or accept(at))) or attempt == 199:
                break
        placed.append((at, r_eff))
        out.append(dataclasses.replace(place(o, tuple(at), yaw), label=OBJECT0 + i))
    return out


# ----------------------------------------------------------------------------- wide scenes
# Targets larger than one frame (issue 21: multi-view). A D435-like wrist camera sees about
# 0.8 x 0.45 m at 0.6 m; these need more than one view. Fixed layouts (no random placement):
# the coverage benchmark compares view counts on the same scene.

#: the wide table's top: 0.6 deep (x) x 1.2 wide (y), near edge 0.5 m in front of the arm
WIDE_TABLE_CENTER, WIDE_TABLE_SIZE = (0.8, 0.0), (0.6, 1.2)


def wide_table_scene(top_z: float = 0.0) -> list[SceneObject]:
    """A 1.2 x 0.6 m white over-bed table, its top at ``top_z``, with objects spread to both
    ends (a phone and a book beyond what one frame from the middle shows, a thermometer and
    glasses in the middle); as :func:`drivers.sim_camera.hospital_table_scene`, nothing else
    (the room behind). Labels: the top TARGET, the objects 2, 3, ... in order."""
    (cx, cy), (sx, sy) = WIDE_TABLE_CENTER, WIDE_TABLE_SIZE
    top = scene_object(
        "wide white table", [box((sx, sy, 0.03), (cx, cy, top_z - 0.015))], (236, 236, 230), TARGET
    )
    layout = (
        ("mobile phone", (cx + 0.05, cy + 0.47), 0.3),
        ("thin orange book", (cx - 0.05, cy - 0.44), -0.2),
        ("ear thermometer", (cx - 0.12, cy + 0.12), 0.4),
        ("eyeglasses", (cx + 0.1, cy - 0.1), 0.9),
    )
    objs = [
        dataclasses.replace(place(OBJECTS[n](), (x, y, top_z), yaw), label=2 + i)
        for i, (n, (x, y), yaw) in enumerate(layout)
    ]
    return [top, *objs]


#: the bed's side rail: along y, 2 m long, its top bar's top 50 mm above the base's plane
RAIL_X, RAIL_TOP_Z, RAIL_LENGTH = 0.62, 0.05, 2.0


def bed_side_rail_scene() -> list[SceneObject]:
    """A hospital bed's side rail, 2 m long along y in front of the arm (x = 0.62 m): a
    30 x 40 mm top bar and a lower bar on posts (the target), the mattress and bed frame
    behind it and the floor (context), a green oxygen tube draped over the bar near one end
    and a drainage tube near the other (objects, labels 2 and 3)."""
    x0, zt, L = RAIL_X, RAIL_TOP_Z, RAIL_LENGTH
    bars = [
        box((0.03, L, 0.04), (x0, 0.0, zt - 0.02)),
        box((0.03, L, 0.03), (x0, 0.0, zt - 0.2)),
    ]
    posts = [box((0.03, 0.03, 0.25), (x0, y, zt - 0.14)) for y in (-0.9, -0.3, 0.3, 0.9)]
    rail = scene_object("bed side rail", bars + posts, (225, 228, 232), TARGET)
    mattress = scene_object(
        "mattress",
        [box((0.9, L + 0.1, 0.18), (x0 + 0.47, 0.0, zt - 0.3))],
        (150, 185, 215),
        CONTEXT,
    )
    frame = scene_object(
        "bed frame",
        [box((0.95, L + 0.15, 0.1), (x0 + 0.47, 0.0, zt - 0.44))],
        (110, 110, 115),
        CONTEXT,
    )
    tubes = [
        dataclasses.replace(place(OBJECTS[n](), (x0, y, zt), 0.0), label=2 + i)
        for i, (n, y) in enumerate((("green oxygen tube", 0.7), ("orange drainage tube", -0.65)))
    ]
    return [rail, *tubes, mattress, frame, _floor(zt - 0.6)]


#: the simulated scenes a config can name (``sim.scene.kind``); 'table' is
#: :func:`drivers.sim_camera.hospital_table_scene` with ``sim.scene``'s size and place
SCENES: dict[str, Callable[[], list[SceneObject]]] = {
    "wide table": wide_table_scene,
    "bed side rail": bed_side_rail_scene,
}
