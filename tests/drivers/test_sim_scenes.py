"""The hospital scene library: every target and object renders, with exact ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim_camera import TARGET, SimulatedCamera, look_at
from drivers.sim_scenes import CONTEXT, OBJECT0, OBJECTS, TARGETS, place_objects

pytestmark = pytest.mark.fast


@pytest.mark.parametrize("name", list(TARGETS))
def test_every_target_renders_its_surface_and_objects_in_view(name: str) -> None:
    t = TARGETS[name]()
    assert t.objects and set(t.objects) <= set(OBJECTS)
    assert {p.label for p in t.parts} <= {TARGET, CONTEXT}
    rng = np.random.default_rng(3)
    objs = place_objects(t, list(t.objects[:3]), rng)
    assert [o.label for o in objs] == [OBJECT0, OBJECT0 + 1, OBJECT0 + 2]
    la = np.asarray(t.look_at)
    cam = SimulatedCamera(
        scene=[*t.parts, *objs],
        T_base_camera=look_at(tuple(la + [-0.45, 0.05, 0.5]), tuple(la)),
        noise=False,
    )
    cam.capture()
    inst, labels = cam.last_instances, cam.last_labels
    assert inst is not None and labels is not None
    # the instance image and the label image agree pixel for pixel
    lut = np.r_[0, [o.label for o in cam.scene]]
    assert np.array_equal(lut[inst], labels)
    assert (labels == TARGET).sum() > 5000  # the target fills a good part of the view


def test_objects_rest_on_their_support_without_overlapping() -> None:
    t = TARGETS["white tabletop"]()
    for seed in range(5):
        objs = place_objects(
            t, ["thick black book", "tissue pack", "mobile phone"], np.random.default_rng(seed)
        )
        for o in objs:
            assert abs(o.vertices[:, 2].min() - 0.0) < 1e-6  # on the table top (z = 0)
        c = [o.vertices[:, :2].mean(axis=0) for o in objs]
        r = [np.linalg.norm(o.vertices[:, :2] - m, axis=1).max() for o, m in zip(objs, c)]
        for i in range(3):
            for j in range(i):
                assert np.linalg.norm(c[i] - c[j]) > r[i] + r[j]  # footprint discs apart


def test_geriatric_chair_has_two_scored_surfaces() -> None:
    assert TARGETS["geriatric chair"]().surfaces == ("seat", "armrests")
    assert TARGETS["white tabletop"]().surfaces == ("",)


def test_a_clear_object_lets_depth_through() -> None:
    t = TARGETS["white tabletop"]()
    bottle = place_objects(t, ["water bottle"], np.random.default_rng(0))[0]
    pose = look_at((0.45, 0.0, 0.6), tuple(bottle.vertices.mean(axis=0)))
    opaque = SimulatedCamera(scene=[*t.parts], T_base_camera=pose, noise=False).capture().depth_m
    cam = SimulatedCamera(scene=[*t.parts, bottle], T_base_camera=pose, noise=False)
    clear = cam.capture().depth_m
    on_bottle = cam.last_instances == len(t.parts) + 1
    assert on_bottle.sum() > 500
    through = np.isclose(clear[on_bottle], opaque[on_bottle], atol=1e-4)
    # about its transparency (0.7) of the bottle's pixels show the table behind it
    assert 0.55 < through.mean() < 0.85
