"""The surface the dose programme must dose: the target as the segmenter gave it.

The paper's mask algebra erodes the target mask (10x10 ones) before cleaning points are chosen,
so that a mask running a little past the surface's rim never puts a lamp pose over the floor.
That margin is right for the *cleaning points*; it is wrong for the *dose*: the rim it cuts
off (5 px: 5 to 8 mm on a table at 0.6 to 1 m) is real surface, and planned against the
eroded cloud it is never asked to get the dose (the kiosk dry run's stages: 4.8 % of the tray's
free top unperceived, 0.5 % with the rim). The lamp may overhang an edge (its light then falls on
context), so the dose programme can be asked for the rim without a cleaning point there.

What is added back is held to the perceived target: pixels of the raw target mask, not in a
detection of what stands on it, within the erosion's reach of a target pixel (an island the
erosion removed whole is not added: ``perception.masks.dose_mask``) and, on a planar target,
within ``PLANE_BAND_M`` of its plane (:func:`hold_to_plane`: a mask that ran onto the tray's
side or the floor beyond it adds nothing); a target that is not a plane gets no rim. What
lies near an object is still left to the dose programme's own rule
(``planning.dose.required_margin_m``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: a target whose plane fit leaves 95 % of its points within this is planar (m)
PLANAR_P95_M = 0.006
#: the band around a planar target's plane that added points must lie in (m)
PLANE_BAND_M = 0.01


def plane_of(points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A least-squares plane: (a point on it, its unit normal)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[2]


def hold_to_plane(
    added: NDArray[np.float64], target: NDArray[np.float64], band_m: float = PLANE_BAND_M
) -> NDArray[np.bool_]:
    """Which ``added`` points to keep: on a planar ``target`` those within ``band_m`` of its
    plane; on any other target (a rail, a chair) none. Measured on the bed rail's dry-run
    stages: its rim added nothing dosed and 0.9 % of leak (the mattress behind the bars);
    tables gained 1.5 to 2.2 points of their free top at D (docs/benchmarks.md)."""
    t = np.asarray(target, np.float64)
    t = t[np.isfinite(t).all(axis=1)]
    ok = np.asarray(np.isfinite(added).all(axis=1), bool)
    if len(t) < 3:
        return np.zeros(len(added), bool)
    thin = t[:: max(1, len(t) // 50_000)]
    c, n = plane_of(thin)
    if np.quantile(np.abs((thin - c) @ n), 0.95) > PLANAR_P95_M:
        return np.zeros(len(added), bool)
    with np.errstate(invalid="ignore"):
        out: NDArray[np.bool_] = ok & (np.abs((added - c) @ n) <= band_m)
    return out
