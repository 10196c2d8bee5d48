"""The detection interface: an image and one phrase in, scored boxes out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from uvd.frame import RgbdFrame

#: which detection pass asks (see :meth:`Detector.detect`)
DetectionRole = Literal["target", "fine", "nontarget"]


@dataclass(frozen=True)
class Detection:
    """One detected box.

    Attributes:
        box_xyxy: (x0, y0, x1, y1), pixels of the frame, corners inclusive-exclusive.
        score: Confidence in [0, 1].
        phrase: The phrase of the prompt this box answers.
        points_xy: Optional extra segmenter prompts, shape (N, 2), pixels. Grounding DINO
            never sets them; the geometric backend adds points it knows lie on the target
            surface (label 1) and on objects standing on it (label 0).
        point_labels: Shape (N,): 1 foreground, 0 background (SAM's point labels).
        mask: Optional pixels the detector itself knows belong to what the box answers,
            shape (H, W) of the frame, bool. Perception ORs them into the segmenter's mask
            for the box: a thin bar the segmenter keeps only the top faces of stays whole,
            an object the detector found by depth is excluded whatever the segmenter gives.
            Grounding DINO never sets it; the geometric backend sets it on a rail's bars
            and on every object it finds.
        segment: False when ``mask`` is the whole answer and the segmenter is not asked: a
            piece too small or too thin for a box prompt (a tube across a bar, whose box the
            segmenter answers with the bar under it). Needs ``mask``.
        within: Optional pixels the segmenter's mask for the box may cover, shape (H, W),
            bool: the rest of it is dropped before ``mask`` is ORed in (a rail's box spans
            the bed behind it; its segmenter mask is kept to the rail's height band).
    """

    box_xyxy: tuple[float, float, float, float]
    score: float
    phrase: str
    points_xy: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 2), np.float32))
    point_labels: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0,), np.float32))
    mask: NDArray[np.bool_] | None = None
    segment: bool = True
    within: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        if self.mask is not None and (self.mask.ndim != 2 or self.mask.dtype != np.bool_):
            raise ValueError(
                f"Detection.mask must be a 2-D bool array, got {self.mask.dtype} {self.mask.shape}"
            )
        if self.within is not None and (self.within.ndim != 2 or self.within.dtype != np.bool_):
            raise ValueError(
                f"Detection.within must be a 2-D bool array, got {self.within.dtype}"
                f" {self.within.shape}"
            )
        if not self.segment and self.mask is None:
            raise ValueError("a Detection with segment=False needs its mask")

    @property
    def area_px(self) -> float:
        x0, y0, x1, y1 = self.box_xyxy
        return max(0.0, x1 - x0) * max(0.0, y1 - y0)


class Detector(Protocol):
    """Text-prompted detection backend."""

    name: str

    def detect(
        self,
        frame: RgbdFrame,
        phrase: str,
        box_threshold: float,
        role: DetectionRole = "target",
    ) -> list[Detection]:
        """Boxes for one phrase with score >= ``box_threshold``, best first.

        ``role`` says which pass asks: the target pass, the fine-feature pass or the
        explicit non-target pass. Text detectors ignore it; the geometric backend, which
        ignores the words, needs it.
        """
        ...


def split_phrases(prompt: str) -> list[str]:
    """'string. accessories' -> ['string', 'accessories'] (one phrase per detector pass)."""
    return [p.strip() for p in prompt.replace("\n", " ").split(".") if p.strip()]


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Intersection over union of two xyxy boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def dedupe(detections: list[Detection], iou: float = 0.9) -> list[Detection]:
    """Drop boxes that repeat a better-scored one (IoU above ``iou``): each is decoded once."""
    kept: list[Detection] = []
    for d in sorted(detections, key=lambda d: -d.score):
        if all(box_iou(d.box_xyxy, k.box_xyxy) <= iou for k in kept):
            kept.append(d)
    return kept
