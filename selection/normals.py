"""Surface normals at chosen pixels, from the full-resolution cloud around each (PCA)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def normals_at(
    points: NDArray[np.float64],
    pixel_index: NDArray[np.int64],
    shape: tuple[int, int],
    at: NDArray[np.int64],
    radius_m: float,
    focal_px: float,
    camera_origin: NDArray[np.float64],
    max_window_px: int = 40,
    mask: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Unit normals (len(at), 3) at ``points[at]``, oriented toward ``camera_origin``.

    With ``mask``, only the masked points count as neighbours (the cloud after outlier
    removal, without copying it).

    The neighbours of a point are the cloud's points within ``radius_m`` of it among the
    pixels of a window around its pixel (sized from the radius and the range; the cloud comes
    from an image, so its 3-D neighbours are near in pixels). The normal is the direction of
    least variance of those neighbours. A point with fewer than 3 neighbours gets the
    direction toward the camera.
    """
    h, w = shape
    out = np.zeros((len(at), 3))
    if len(at) == 0:
        return out
    from selection.kernels import pixel_lut, window_normals

    m = np.ones(len(points), bool) if mask is None else np.ascontiguousarray(mask, np.bool_)
    lut = pixel_lut(np.ascontiguousarray(pixel_index, np.int64), m, h * w)
    p = points[at]
    view = camera_origin[None, :] - p
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    rng = np.linalg.norm(p - camera_origin, axis=1)
    r_px = np.clip(
        np.ceil(radius_m * focal_px / np.maximum(rng, 1e-3)).astype(int), 1, max_window_px
    )
    out = window_normals(
        np.ascontiguousarray(points, np.float64),
        lut,
        h,
        w,
        np.asarray(at, np.int64),
        np.asarray(pixel_index[at], np.int64),
        r_px.astype(np.int64),
        float(radius_m),
        np.ascontiguousarray(view),
    )
    flip = (out * view).sum(axis=1) < 0
    out[flip] *= -1.0
    length = np.asarray(np.linalg.norm(out, axis=1, keepdims=True), np.float64)
    return out / length
