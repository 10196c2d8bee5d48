"""The paper's mask rules, one by one, on hand-made masks."""

from __future__ import annotations

import numpy as np
import pytest

from perception.config import MaskConfig
from perception.masks import combine_masks

pytestmark = pytest.mark.fast

H, W = 120, 160
CFG = MaskConfig()


def rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_target_threshold_and_union() -> None:
    a, b, c = rect(0, 0, 50, 50), rect(60, 0, 110, 50), rect(0, 60, 50, 110)
    ms = combine_masks((H, W), [a, b, c], [0.9, 0.35, 0.349], [], [], CFG)
    assert np.array_equal(ms.target_raw, a | b)  # 0.35 is kept, 0.349 is not


def test_target_eroded_by_10x10_ones() -> None:
    a = rect(20, 20, 80, 80)
    ms = combine_masks((H, W), [a], [1.0], [], [], CFG)
    # a 10x10 kernel with the centre anchor (5, 5) trims 5 pixels at top/left, 4 at bottom/right
    assert np.array_equal(ms.target_eroded, rect(25, 25, 76, 76))


PAPER = MaskConfig(inverse_filter="erosion")


def test_inverse_of_unfiltered_target_eroded_by_20x20() -> None:
    a = rect(40, 40, 100, 100)
    ms = combine_masks((H, W), [a], [1.0], [], [], PAPER)
    inv = ~a
    # the inverted mask loses 10 px / 9 px around the hole; the image border never erodes
    grown = rect(40 - 9, 40 - 9, 100 + 10, 100 + 10)
    assert np.array_equal(ms.inverse_eroded, inv & ~grown)
    assert ms.inverse_eroded[0, 0] and ms.inverse_eroded[H - 1, W - 1]


def test_opening_removes_noise_but_keeps_object_size() -> None:
    table = rect(0, 30, W, H) & ~rect(60, 60, 100, 90)  # a 40 x 30 px object cut out of the table
    table[100, 20:23] = False  # 3 px of segmentation noise inside the table
    ms = combine_masks((H, W), [table], [0.9], [], [], CFG)
    obj = rect(60, 60, 100, 90)
    assert ms.inverse_eroded[obj].all()  # the object keeps every pixel
    assert not ms.inverse_eroded[100, 20:23].any()  # the noise is gone
    assert not (ms.inverse_eroded & table).any()
    paper = combine_masks((H, W), [table], [0.9], [], [], PAPER)
    assert paper.inverse_eroded[obj].sum() < 0.3 * obj.sum()  # erosion trims 10 px off each side


def test_fine_masks_below_20000_px_not_eroded() -> None:
    big_shape = (200, 200)
    small = np.zeros(big_shape, bool)
    small[10:20, 10:20] = True  # 100 px
    thin = np.zeros(big_shape, bool)
    thin[50, 0:200] = True  # a 1-px line: survives, since fine masks are not eroded
    huge = np.zeros(big_shape, bool)
    huge[0:100, 0:200] = True  # 20,000 px: not fewer than 20,000, dropped
    low = np.zeros(big_shape, bool)
    low[150:160, 150:160] = True
    ms = combine_masks(big_shape, [], [], [small, thin, huge, low], [0.5, 0.2, 0.9, 0.19], CFG)
    assert ms.fine_kept == (0, 1)
    assert np.array_equal(ms.fine, small | thin)


def test_nontarget_is_inverse_or_fine_and_target_excludes_it() -> None:
    table = rect(0, 30, W, H)
    cup = rect(70, 60, 78, 68)  # a small object inside the table segment
    ms = combine_masks((H, W), [table], [0.9], [cup], [0.5], CFG)
    assert np.array_equal(ms.nontarget, ms.inverse_eroded | cup)
    assert not (ms.target & cup).any()
    assert np.array_equal(ms.target, ms.target_eroded & ~ms.nontarget)
    paper = combine_masks(
        (H, W), [table], [0.9], [cup], [0.5], MaskConfig(subtract_nontarget=False)
    )
    assert np.array_equal(paper.target, paper.target_eroded)  # "without NTM"


def test_object_masks_join_at_any_size() -> None:
    shape = (300, 300)
    table = np.ones(shape, bool)
    box = np.zeros(shape, bool)
    box[0:150, 0:200] = True  # 30,000 px: too large for the fine rule
    ms = combine_masks(shape, [table], [0.9], [box], [0.9], CFG, [box], [0.9])
    assert ms.fine_kept == ()
    assert (ms.objects == box).all() and not (ms.target & box).any()
    off = combine_masks(shape, [table], [0.9], [], [], CFG, [box], [0.29])  # below 0.3
    assert not off.objects.any()


def test_empty_inputs() -> None:
    ms = combine_masks((H, W), [], [], [], [], CFG)
    assert not ms.target.any() and ms.nontarget.all()
