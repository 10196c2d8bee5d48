"""Hand annotations of the shared frames (tests/data/annotations) and the scores on them."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

ANNOTATIONS = Path(__file__).parent / "data" / "annotations"
#: Pixels around each object that count as its neighbourhood (the rim the erosions trim).
NEIGHBOURHOOD_PX = 20
#: Pixels inside the surface polygon's edge left out of the surface score (the 10x10 erosion).
EDGE_PX = 10


@dataclass(frozen=True)
class Annotation:
    frame: str
    prompt: str
    surface: NDArray[np.bool_]
    objects: dict[str, NDArray[np.bool_]]


def _poly(points: list[list[int]], shape: tuple[int, int]) -> NDArray[np.bool_]:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.asarray(points, np.int32)], 1)
    return m.astype(bool)


def load(name: str, shape: tuple[int, int] = (480, 640)) -> Annotation:
    a = json.loads((ANNOTATIONS / f"{name}.json").read_text())
    return Annotation(
        frame=a["frame"],
        prompt=a["prompt"],
        surface=_poly(a["surface"], shape),
        objects={o["name"]: _poly(o["polygon"], shape) for o in a["objects"]},
    )


def scores(
    ann: Annotation, target: NDArray[np.bool_], nontarget: NDArray[np.bool_]
) -> dict[str, float]:
    """Per object: share outside the target and share inside the non-target mask; and the
    share of the visible surface (outside object neighbourhoods, off its edge) in the target."""
    out: dict[str, float] = {}
    k = np.ones((2 * NEIGHBOURHOOD_PX + 1, 2 * NEIGHBOURHOOD_PX + 1), np.uint8)
    near = np.zeros(target.shape, bool)
    for name, m in ann.objects.items():
        n = max(1, int(m.sum()))
        out[f"{name}: outside target"] = float((m & ~target).sum() / n)
        out[f"{name}: inside non-target"] = float((m & nontarget).sum() / n)
        near |= cv2.dilate(m.astype(np.uint8), k).astype(bool)
    inner = cv2.erode(
        ann.surface.astype(np.uint8), np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)
    ).astype(bool)
    free = inner & ~near
    out["surface in target"] = float((free & target).sum() / max(1, free.sum()))
    return out


#: An object's points stand more than this off the annotated surface's plane; pixels inside
#: an outline whose depth is the surface's (seen past a silhouette) are surface, not object.
OBJECT_MIN_HEIGHT_M = 0.005


def object_points(
    ann: Annotation, points_hw3: NDArray[np.float32], valid: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """3-D points of the annotated objects, in the frame of ``points_hw3`` (H, W, 3)."""
    objs = np.zeros(valid.shape, bool)
    for m in ann.objects.values():
        objs |= m
    surf = ann.surface & ~objs & valid
    s = points_hw3[surf].astype(np.float64)
    c = s.mean(axis=0)
    n = np.linalg.svd(s - c, full_matrices=False)[2][2]
    if n @ (-c) < 0:  # toward the camera (the origin of the camera frame)
        n = -n
    with np.errstate(invalid="ignore"):
        h = (points_hw3.astype(np.float64) - c) @ n
        sel = objs & valid & (h > OBJECT_MIN_HEIGHT_M)
    return points_hw3[sel].astype(np.float64)
