"""Pictures of a perception result in the look of the paper's Fig. 5."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.detection import Detection

GREEN = (0, 200, 0)  # BGR
RED = (0, 0, 230)
ORANGE = (0, 140, 255)


def _tint(
    img: NDArray[np.uint8], mask: NDArray[np.bool_], bgr: tuple[int, int, int], alpha: float
) -> None:
    if mask.any():
        img[mask] = (img[mask] * (1 - alpha) + np.array(bgr, np.float32) * alpha).astype(np.uint8)


def _box(img: NDArray[np.uint8], d: Detection, bgr: tuple[int, int, int]) -> None:
    x0, y0, x1, y1 = (int(round(v)) for v in d.box_xyxy)
    cv2.rectangle(img, (x0, y0), (max(x0, x1 - 1), max(y0, y1 - 1)), bgr, 2)
    label = f"{d.phrase} {d.score:.2f}"
    (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    ty = max(th + base, y0)
    cv2.rectangle(img, (x0, ty - th - base), (x0 + tw + 4, ty), bgr, -1)
    cv2.putText(
        img,
        label,
        (x0 + 2, ty - base),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.45,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )


def perception_overlay(
    color_rgb: NDArray[np.uint8],
    target: NDArray[np.bool_],
    nontarget: NDArray[np.bool_],
    target_dets: tuple[Detection, ...],
    fine_dets: tuple[Detection, ...],
) -> NDArray[np.uint8]:
    """BGR image: target tinted green, non-target red, boxes with labels and scores."""
    img = np.asarray(cv2.cvtColor(color_rgb, cv2.COLOR_RGB2BGR), np.uint8)  # already uint8
    _tint(img, target, GREEN, 0.45)
    _tint(img, nontarget, RED, 0.45)
    for d in target_dets:
        _box(img, d, GREEN)
    for d in fine_dets:
        _box(img, d, ORANGE)
    return img
