"""The dose's surface: the target with the rim the mask algebra's erosion cut off.

The erosion (10x10) keeps cleaning points off a mask that runs past the rim; planned against
the eroded cloud, the rim itself (real surface) was never asked for the dose: 4.8 % of the
kiosk tray's free top unperceived, along its edges (issue 15, 21).
"""

from __future__ import annotations

import numpy as np
import pytest

from perception.masks import dose_mask
from selection.dose_surface import PLANE_BAND_M, hold_to_plane


def _square(h: int, w: int, lo: int, hi: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[lo:hi, lo:hi] = True
    return m


@pytest.mark.fast
def test_the_rim_comes_back_but_not_objects_nor_islands() -> None:
    raw = _square(100, 100, 20, 80)
    raw[2:6, 2:6] = True  # an island the erosion removed whole (the floor seen in a gap)
    target = _square(100, 100, 25, 75)  # eroded
    objects = np.zeros_like(raw)
    objects[20:30, 40:50] = True  # a phone on the rim
    added = dose_mask(raw, target, objects, reach_px=10)
    assert added[20, 30] and added[79, 79] and added[50, 22]  # the rim
    assert not added[22, 45]  # the phone
    assert not added[3, 3]  # the island
    assert not (added & target).any() and not (added & ~raw).any()
    assert not dose_mask(raw, np.zeros_like(raw), objects, 10).any()


@pytest.mark.fast
def test_on_a_plane_only_points_on_it_are_added() -> None:
    rng = np.random.default_rng(1)
    top = np.c_[rng.uniform(0, 0.5, (4000, 2)), np.full(4000, 0.75)]
    top[:, 2] += rng.normal(0, 0.001, len(top))  # depth noise
    rim = np.array([[0.51, 0.2, 0.752], [0.2, 0.51, 0.748]])  # on the top, past the cloud
    side = np.array([[0.52, 0.2, 0.75 - 3 * PLANE_BAND_M]])  # the tray's side face
    floor = np.array([[0.55, 0.2, 0.0], [np.nan, 0.0, 0.0]])
    keep = hold_to_plane(np.vstack([rim, side, floor]), top)
    assert keep.tolist() == [True, True, False, False, False]


@pytest.mark.fast
def test_a_target_that_is_not_a_plane_gets_no_rim() -> None:
    rng = np.random.default_rng(2)
    x, t = rng.uniform(0, 1, 2000), rng.uniform(0, np.pi, 2000)
    bar = np.c_[x, 0.03 * np.cos(t), 0.03 * np.sin(t) + 0.6]  # a rail's upper half
    added = np.array([[0.5, 0.031, 0.6], [0.2, -0.03, 0.6]])
    assert not hold_to_plane(added, bar).any()  # measured: a rail's rim is leak, not dose
    assert not hold_to_plane(added, bar[:2]).any()  # too few target points to hold to


@pytest.mark.slow
def test_a_kiosk_dry_runs_stages_perceive_the_tray_to_its_edges_and_dose_no_less() -> None:
    """The in-process stages of a kiosk dry run (app.coverage.scene_case), the eroded
    surface beside the segmented one: more of the true top perceived and dosed, no more
    than 1 % of the surface asked for lying off the true top."""
    from app.config import PROJECT_HOME, load_config
    from app.coverage import scene_case

    base = load_config(str(PROJECT_HOME / "config" / "kiosk.yaml"))
    out = {}
    for surface in ("eroded", "segmented"):
        dose = base.planning.dose.model_copy(update={"surface": surface})
        cfg = base.model_copy(update={"planning": base.planning.model_copy(update={"dose": dose})})
        out[surface] = scene_case(cfg, views=1)
    e, s = out["eroded"], out["segmented"]
    assert s["perceived_share"] > e["perceived_share"] + 0.02, (e, s)
    assert s["leak_share"] <= 0.01
    assert s["dosed_share"] >= e["dosed_share"]
    assert s["by_edge_distance"][0]["dosed_share"] > e["by_edge_distance"][0]["dosed_share"]
