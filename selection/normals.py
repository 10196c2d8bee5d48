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
) -> NDArray[np.float64]:
    """Unit normals (len(at), 3) at ``points[at]``, oriented toward ``camera_origin``.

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
    lut = np.full(h * w, -1, np.int64)
    lut[pixel_index] = np.arange(len(pixel_index))
    p = points[at]
    view = camera_origin[None, :] - p
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    rng = np.linalg.norm(p - camera_origin, axis=1)
    r_px = np.clip(np.ceil(radius_m * focal_px / np.maximum(rng, 1e-3)).astype(int), 1, max_window_px)
    v0, u0 = np.divmod(pixel_index[at], w)
    for r in np.unique(r_px):  # one vectorised pass per window size
        sel = np.flatnonzero(r_px == r)
        # at most about 21 x 21 samples per window: PCA needs no more
        off = np.arange(-r, r + 1, max(1, int(r) // 10))
        dv, du = (a.ravel() for a in np.meshgrid(off, off, indexing="ij"))
        vv, uu = v0[sel, None] + dv[None], u0[sel, None] + du[None]
        inside = (vv >= 0) & (vv < h) & (uu >= 0) & (uu < w)
        j = lut[np.where(inside, vv * w + uu, 0)]
        ok = inside & (j >= 0)
        q = points[np.maximum(j, 0)]
        ok &= ((q - p[sel, None]) ** 2).sum(axis=2) <= radius_m * radius_m
        cnt = ok.sum(axis=1)
        wts = ok[..., None].astype(np.float64)
        mean = (q * wts).sum(axis=1) / np.maximum(cnt, 1)[:, None]
        dq = (q - mean[:, None]) * wts
        cov = np.einsum("nki,nkj->nij", dq, dq)
        _, vecs = np.linalg.eigh(cov)
        nrm = vecs[:, :, 0]
        nrm[cnt < 3] = view[sel][cnt < 3]
        out[sel] = nrm
    flip = (out * view).sum(axis=1) < 0
    out[flip] *= -1.0
    return out / np.linalg.norm(out, axis=1, keepdims=True)
