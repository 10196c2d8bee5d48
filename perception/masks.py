"""The paper's mask algebra, as one pure function.

1. target_raw = OR of the masks of target boxes scoring >= 0.35;
2. target = erode(target_raw, 10x10 ones);
3. inverse = erode(NOT target_raw, 20x20 ones)  (the *unfiltered* target is inverted);
4. fine = OR of the fine-feature masks ('string. accessories', boxes >= 0.2) with fewer
   than 20,000 pixels, not eroded;
5. nontarget = inverse OR fine.

uvd adds one rule the paper lacks: masks of explicit non-target detections (the
``nontarget_prompt`` pass, e.g. the geometric backend's objects standing on the surface)
join the non-target mask whatever their size. An object too large for the fine-feature
pass and wrongly inside the target segment (a mug the segmenter takes for part of the
table) is still excluded. ``nontarget_prompt: ""`` gives the paper's algebra exactly.

The paper scores its results "with the non-target mask" by combining it with the target
mask; uvd does that by removing the non-target mask from the target mask
(``subtract_nontarget``, on by default; off gives the paper's "without NTM" variant).
``cv2.erode`` is called exactly as the paper does: a kernel of ones, default anchor and
default border (the border never erodes).

The filter of the inverted mask is a choice (``inverse_filter``). The paper's bare 20x20
erosion removes noise but also trims about 10 pixels off the rim of every object too large
for the fine-feature pass, 25 to 30 mm at 1.2 m: clearance the buffer of the selection step
then lacks. The default, ``opening`` (the same erosion followed by a dilation with the same
kernel), removes the same noise, islands and strips narrower than the kernel, without
shrinking what remains. ``erosion`` is the paper's filter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.config import MaskConfig

BoolMask = NDArray[np.bool_]


@dataclass(frozen=True)
class MaskSet:
    """Result of the mask algebra; every mask has the frame's shape (H, W), bool."""

    target_raw: BoolMask
    target_eroded: BoolMask
    inverse_eroded: BoolMask
    fine: BoolMask
    objects: BoolMask
    nontarget: BoolMask
    target: BoolMask
    fine_kept: tuple[int, ...]
    """Indices into the fine masks given that passed the size rule."""

    @property
    def object_mask(self) -> BoolMask:
        """What stands on or over the target by detection: the fine-feature masks kept and
        the explicit non-target detections. The rest of the non-target mask (the filtered
        inverse of the target: the surface's own rim, its sides, what lies beyond or below
        it) is context."""
        out: BoolMask = self.fine | self.objects
        return out


def erode(mask: BoolMask, k: int) -> BoolMask:
    """``mask`` eroded by a k x k kernel of ones, as the paper calls ``cv2.erode``."""
    if k <= 0:
        return mask.copy()
    out = cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8))
    return out.astype(bool)


def combine_masks(
    shape: tuple[int, int],
    target_masks: Sequence[BoolMask],
    target_scores: Sequence[float],
    fine_masks: Sequence[BoolMask],
    fine_scores: Sequence[float],
    cfg: MaskConfig,
    object_masks: Sequence[BoolMask] = (),
    object_scores: Sequence[float] = (),
) -> MaskSet:
    """Apply the paper's rules to segmenter masks; scores are their boxes' scores."""
    h, w = shape
    for m in (*target_masks, *fine_masks, *object_masks):
        if m.shape != (h, w):
            raise ValueError(f"mask of shape {m.shape} does not match the frame {shape}")
    if (
        len(target_masks) != len(target_scores)
        or len(fine_masks) != len(fine_scores)
        or len(object_masks) != len(object_scores)
    ):
        raise ValueError("each mask needs exactly one score")

    target_raw = np.zeros((h, w), bool)
    for m, s in zip(target_masks, target_scores, strict=True):
        if s >= cfg.target_box_threshold:
            target_raw |= m
    target_eroded = erode(target_raw, cfg.target_erode_px)
    inverse_eroded = erode(~target_raw, cfg.inverse_erode_px)
    if cfg.inverse_filter == "opening" and cfg.inverse_erode_px > 0:
        n = cfg.inverse_erode_px
        k = np.ones((n, n), np.uint8)
        # the reflected anchor of the erosion's default (n // 2): a true opening, no 1-px shift
        a = n - 1 - n // 2
        inverse_eroded = cv2.dilate(inverse_eroded.astype(np.uint8), k, anchor=(a, a)).astype(bool)

    fine = np.zeros((h, w), bool)
    kept: list[int] = []
    for i, (m, s) in enumerate(zip(fine_masks, fine_scores, strict=True)):
        if s >= cfg.fine_box_threshold and int(m.sum()) < cfg.fine_max_area_px:
            fine |= m
            kept.append(i)
    objects = np.zeros((h, w), bool)
    for m, s in zip(object_masks, object_scores, strict=True):
        if s >= cfg.nontarget_box_threshold:
            objects |= m
    nontarget = inverse_eroded | fine | objects
    target = target_eroded & ~nontarget if cfg.subtract_nontarget else target_eroded.copy()
    return MaskSet(
        target_raw=target_raw,
        target_eroded=target_eroded,
        inverse_eroded=inverse_eroded,
        fine=fine,
        objects=objects,
        nontarget=nontarget,
        target=target,
        fine_kept=tuple(kept),
    )


def dose_mask(
    raw: NDArray[np.bool_],
    target: NDArray[np.bool_],
    objects: NDArray[np.bool_],
    reach_px: int,
) -> NDArray[np.bool_]:
    """The pixels the dose adds to the target (``selection.dose_surface``): raw target, not an
    object's, not the target already, within ``reach_px`` of a target pixel (the erosion's
    rim; an island the erosion removed whole stays out)."""
    if reach_px <= 0 or not target.any():
        return np.zeros_like(target)
    k = np.ones((2 * reach_px + 1, 2 * reach_px + 1), np.uint8)
    near = cv2.dilate(target.astype(np.uint8), k).astype(bool)
    out: NDArray[np.bool_] = raw & ~objects & ~target & near
    return out
