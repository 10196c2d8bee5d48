"""selection.buffer_from: the buffer is taken from objects; the surface's rim, sides and what
lies beyond it are context (perception.clouds.object_flags labels them)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perception.clouds import Cloud, object_flags
from selection.config import SelectionConfig
from selection.pipeline import CloudIn, select_cleaning_points

pytestmark = pytest.mark.fast

H, W = 60, 80


def _grid(x0: float, x1: float, y0: float, y1: float, z: float, step: float) -> np.ndarray:
    x, y = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def scene() -> tuple[Cloud, Cloud, np.ndarray, np.ndarray]:
    """A 0.4 x 0.4 m table top at z = 0 (target); non-target: the table's rim at its own
    height just past the target's edge, the floor 0.7 m below, a wall 0.5 m beyond the edge,
    a 40 mm tall box on the table (undetected), and a flat 'phone' (detected, at z = 0.004)."""
    top = _grid(0.6, 1.0, -0.2, 0.2, 0.0, 0.005)
    box = _grid(0.78, 0.82, -0.02, 0.02, 0.04, 0.005)
    phone = _grid(0.65, 0.69, 0.1, 0.15, 0.004, 0.005)
    keep = ~(
        (np.abs(top[:, 0] - 0.8) < 0.03) & (np.abs(top[:, 1]) < 0.03)
        | (top[:, 0] > 0.64) & (top[:, 0] < 0.70) & (top[:, 1] > 0.09) & (top[:, 1] < 0.16)
    )
    top = top[keep]
    rim = _grid(1.0, 1.02, -0.2, 0.2, 0.0, 0.005)
    floor = _grid(0.4, 1.4, -0.5, 0.5, -0.7, 0.02)
    wall = np.stack(
        [np.full(200, 1.5), np.linspace(-0.3, 0.3, 200), np.linspace(-0.2, 0.6, 200)], axis=1
    )
    nt = np.vstack([rim, floor, wall, box, phone])
    pix = np.arange(len(nt)) % (H * W)
    detected = np.zeros((H, W), bool)
    # the phone's pixels are detected: give them pixel indices of their own
    n_phone = len(phone)
    pix[-n_phone:] = np.arange(n_phone)
    pix[:-n_phone] = n_phone + (np.arange(len(nt) - n_phone) % (H * W - n_phone))
    detected.reshape(-1)[:n_phone] = True
    target = Cloud(top, np.arange(len(top)) % (H * W), "base")
    nontarget = Cloud(nt, pix.astype(np.int64), "base")
    is_object = np.r_[
        np.zeros(len(rim) + len(floor) + len(wall), bool), np.ones(len(box) + n_phone, bool)
    ]
    return target, nontarget, detected, is_object


def test_object_flags_objects_are_detections_and_what_stands_above() -> None:
    target, nontarget, detected, truth = scene()
    flags = object_flags(nontarget, target, detected, 0.01, 0.07)
    assert np.array_equal(flags, truth)


def test_buffer_from_objects_keeps_cleaning_points_at_the_edges() -> None:
    target, nontarget, detected, truth = scene()
    flags = object_flags(nontarget, target, detected, 0.01, 0.07)
    t = CloudIn(target.points, target.pixel_index)
    nt = CloudIn(nontarget.points, nontarget.pixel_index)
    cfg = SelectionConfig(sor_method="exact")
    paper = select_cleaning_points(
        t,
        nt,
        (H, W),
        np.array([0.5, 0.0, 0.8]),
        600.0,
        cfg.model_copy(update={"buffer_from": "nontarget-mask"}),
        flags,
    )
    ours = select_cleaning_points(t, nt, (H, W), np.array([0.5, 0.0, 0.8]), 600.0, cfg, flags)
    # the paper's rule: the rim at x = 1.0 removes every point within 70 mm of it
    assert (paper.points[:, 0] < 1.0 - cfg.buffer).all()
    assert (ours.points[:, 0] > 1.0 - cfg.buffer).any()
    assert len(ours.points) > len(paper.points)
    # and the buffer still holds from every object point
    d, _ = cKDTree(nontarget.points[truth]).query(ours.points)
    assert d.min() >= cfg.buffer
    # the buffer points are the objects' only
    assert len(ours.nontarget_down) < len(paper.nontarget_down)
    d2, _ = cKDTree(nontarget.points[truth]).query(ours.nontarget_down)
    assert d2.max() == 0.0


def test_flags_of_the_wrong_length_are_an_error() -> None:
    from uvd.errors import SelectionError

    target, nontarget, _, _ = scene()
    t = CloudIn(target.points, target.pixel_index)
    nt = CloudIn(nontarget.points, nontarget.pixel_index)
    with pytest.raises(SelectionError, match="one flag per non-target point"):
        select_cleaning_points(
            t, nt, (H, W), np.zeros(3), 600.0, SelectionConfig(), np.ones(3, bool)
        )
