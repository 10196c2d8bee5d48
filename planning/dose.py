"""UV dose: a Lambertian disc lamp, irradiance at surface points, dose over a trajectory.

**Lamp.** A flat disc of radius R (``lamp_diameter_m / 2``) emitting as a Lambertian surface
of uniform radiance L toward +z of the lamp frame. L comes from the irradiance the lamp's
datasheet gives on its axis at a reference distance: on the axis, facing the disc, at
distance h, a Lambertian disc gives E = pi L R^2 / (h^2 + R^2) (the configuration factor of
a coaxial disc), so L = E_ref (h_ref^2 + R^2) / (pi R^2).

**Irradiance** at a point P with unit normal n (pointing out of the surface, toward the
lamp): E = L * integral over the disc of cos(t_s) cos(t_r) / d^2 dA, with d the distance from
the disc element to P, t_s the emission angle (to the disc's axis) and t_r the incidence
angle (to n); elements behind either surface contribute nothing. At 1 to 2 inches from a
125 mm disc this differs from inverse-square by far (at 38 mm on axis the point-source
formula overestimates 3.7x). The integral is a fixed quadrature: equal-area rings x sectors
(accurate to < 0.5% against the closed forms at 25 mm and beyond; tested).

**Dose** (mJ/cm^2) is irradiance (mW/cm^2) integrated over the lamp-on time (s).

**Power on a plane.** A Lambertian emitter facing a plane puts all its power on it:
P = pi L * pi R^2 (mW/cm^2 x m^2), whatever the distance: the dose lower bound of a surface of
area A needing dose D is T_lb = D A / P.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: quadrature of the disc: Gauss-Legendre in r^2 x uniform sectors
RINGS, SECTORS = 10, 24
#: contributions from farther than this (m) are left out: under 0.3% of the peak each, and
#: 1.6% of a point's dose on a whole table swept at 70 mm (an underestimate: conservative)
CUTOFF_M = 0.3


@dataclass(frozen=True)
class LampModel:
    radius_m: float
    radiance: float  # L, mW/cm^2 per steradian

    @classmethod
    def from_reference(
        cls, diameter_m: float, irradiance_mw_cm2: float, distance_m: float
    ) -> LampModel:
        r = diameter_m / 2
        return cls(r, irradiance_mw_cm2 * (distance_m**2 + r**2) / (np.pi * r**2))

    @property
    def power_on_plane(self) -> float:
        """All the lamp's power, landing on a plane it faces (mW/cm^2 x m^2)."""
        return float(np.pi * self.radiance * np.pi * self.radius_m**2)

    def on_axis(self, h: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Closed form, on the axis facing the disc."""
        h = np.asarray(h, np.float64)
        return np.pi * self.radiance * self.radius_m**2 / (h**2 + self.radius_m**2)

    def parallel(
        self, h: NDArray[np.float64] | float, rho: NDArray[np.float64] | float
    ) -> NDArray[np.float64]:
        """Closed form for a point facing the disc on a plane parallel to it, at height h and
        lateral offset rho from the axis (configuration factor of a differential element to
        a parallel disc)."""
        h, rho = np.asarray(h, np.float64), np.asarray(rho, np.float64)
        r2 = self.radius_m**2
        a = h**2 + rho**2
        f = 0.5 * (1.0 - (a - r2) / np.sqrt((a + r2) ** 2 - 4.0 * r2 * rho**2))
        return np.pi * self.radiance * f

    def _nodes(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        g, wg = np.polynomial.legendre.leggauss(RINGS)
        u = (g + 1) / 2 * self.radius_m**2  # r^2: dA = (1/2) du dtheta
        r = np.sqrt(u)
        th = 2 * np.pi * (np.arange(SECTORS) + 0.5) / SECTORS
        x, y = (
            (r[:, None] * np.cos(th)[None, :]).ravel(),
            (r[:, None] * np.sin(th)[None, :]).ravel(),
        )
        w = np.repeat(wg * self.radius_m**2 / 2 / 2, SECTORS) * (2 * np.pi / SECTORS)
        return x, y, w

    def irradiance(
        self, points: NDArray[np.float64], normals: NDArray[np.float64], pose: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """mW/cm^2 at each point (N, 3) with unit normal (N, 3) from the lamp at ``pose``
        (4x4: origin the disc's centre, z its axis, the direction it emits)."""
        p = np.asarray(points, np.float64)
        n = np.asarray(normals, np.float64)
        c, ex, ey, ez = pose[:3, 3], pose[:3, 0], pose[:3, 1], pose[:3, 2]
        x, y, da = self._nodes()
        q = c[None, :] + x[:, None] * ex[None, :] + y[:, None] * ey[None, :]  # (M, 3) disc elements
        w = p[:, None, :] - q[None, :, :]  # (N, M, 3) element -> point
        d2 = np.einsum("nmk,nmk->nm", w, w)
        d = np.sqrt(d2)
        cos_s = np.einsum("nmk,k->nm", w, ez) / d
        cos_r = -np.einsum("nmk,nk->nm", w, n) / d
        contrib = np.clip(cos_s, 0, None) * np.clip(cos_r, 0, None) / d2
        out: NDArray[np.float64] = self.radiance * (contrib * da[None, :]).sum(axis=1)
        return out

    def irradiance_fast(
        self, points: NDArray[np.float64], normals: NDArray[np.float64], poses: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """(K, N) mW/cm^2 from each of K poses at N points, in closed form: the disc's light
        vector (its component along the axis is the parallel configuration factor, its radial
        component the perpendicular one) dotted with the point's normal. Exact while the
        whole disc is in front of the point's surface (a surface facing the lamp within its
        tilt), tested against the quadrature. For dose maps over whole trajectories."""
        f32 = np.float32
        p = np.asarray(points, f32)
        n = np.asarray(normals, f32)
        c = np.asarray(poses[:, :3, 3], f32)
        ez = np.asarray(poses[:, :3, 2], f32)
        # rel = p - c, without forming (K, N, 3): h = p.ez - c.ez, |rel|^2 = |p|^2 - 2 p.c + |c|^2
        h = p @ ez.T - (c * ez).sum(axis=1)  # (N, K)
        d2 = (p * p).sum(axis=1)[:, None] - 2 * p @ c.T + (c * c).sum(axis=1)[None, :]
        rho2 = np.maximum(d2 - h * h, 0.0)
        rho = np.sqrt(rho2)
        r2 = f32(self.radius_m**2)
        a = h * h + rho2
        root = np.sqrt(np.maximum((a + r2) ** 2 - 4 * r2 * rho2, 1e-30))
        f_par = 0.5 * (1.0 - (a - r2) / root)
        f_perp = h / (2 * np.maximum(rho, 1e-9)) * ((a + r2) / root - 1.0)
        # normal components: toward the lamp along the axis, and toward the axis (radial)
        n_ax = -(n @ ez.T)  # (N, K)
        n_dot_rel = (n * p).sum(axis=1)[:, None] - n @ c.T  # n . (p - c)
        n_in = -(n_dot_rel - n_ax * -h) / np.maximum(rho, 1e-9)  # n . (-(rel - h ez) / rho)
        e = f32(np.pi * self.radiance) * np.clip(
            f_par * n_ax + np.where(rho > 1e-6, f_perp * n_in, 0.0), 0.0, None
        )
        return np.where((h > 1e-6) & (np.sqrt(d2) <= CUTOFF_M), e, 0.0).T.astype(np.float64)


def dose_map(
    lamp: LampModel,
    poses: NDArray[np.float64],
    dt: NDArray[np.float64] | float,
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
    chunk: int = 24,
) -> NDArray[np.float64]:
    """mJ/cm^2 at each point from the lamp resting ``dt`` s at each pose (K, 4, 4), summed:
    the dose of a lamp-on trajectory sampled at poses (additive over poses, tested)."""
    pts = np.asarray(points, np.float64)
    nrm = np.asarray(normals, np.float64)
    out = np.zeros(len(pts))
    if len(pts) == 0 or len(poses) == 0:
        return out
    dts = np.broadcast_to(np.asarray(dt, np.float64), (len(poses),))
    order = np.argsort(pts[:, 0])
    xs = pts[order, 0]
    for a in range(0, len(poses), chunk):
        block = poses[a : a + chunk]
        c = block[:, :3, 3]
        lo, hi = c.min(axis=0) - CUTOFF_M, c.max(axis=0) + CUTOFF_M
        cand = order[np.searchsorted(xs, lo[0]) : np.searchsorted(xs, hi[0], side="right")]
        sel = cand[((pts[cand, 1:] >= lo[1:]) & (pts[cand, 1:] <= hi[1:])).all(axis=1)]
        if len(sel):
            out[sel] += dts[a : a + chunk] @ lamp.irradiance_fast(pts[sel], nrm[sel], block)
    return out


def sweep_speed(lamp: LampModel, standoff_m: float, spacing_m: float, dose_mj_cm2: float) -> float:
    """The lamp speed (m/s) at which straight parallel passes ``spacing_m`` apart at the
    standoff give every point between them ``dose_mj_cm2``: the worst point's line integral of
    irradiance over all passes, divided by the dose (the starting point of the timing)."""
    x = np.linspace(-CUTOFF_M, CUTOFF_M, 1201)
    worst = np.inf
    for y in np.linspace(0.0, spacing_m / 2, 11):
        g = sum(
            float(np.trapezoid(lamp.parallel(standoff_m, np.hypot(x, y - k * spacing_m)), x))
            for k in range(-int(CUTOFF_M / spacing_m) - 1, int(CUTOFF_M / spacing_m) + 2)
        )
        worst = min(worst, g)
    return worst / dose_mj_cm2


def tangent_samples(
    points: NDArray[np.float64], normals: NDArray[np.float64], half_m: float, spacing_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Without a perceived surface: samples on the square each cleaning point stands for
    (side 2 half_m, in its tangent plane), deduplicated on a ``spacing_m`` grid."""
    from selection.voxels import voxel_nearest_to_centroid

    g = np.arange(-half_m + spacing_m / 2, half_m, spacing_m)
    a, b = np.meshgrid(g, g)
    a, b = a.ravel(), b.ravel()
    out_p, out_n = [], []
    for p, n in zip(points, normals, strict=True):
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        out_p.append(p + a[:, None] * u + b[:, None] * v)
        out_n.append(np.tile(n, (len(a), 1)))
    if not out_p:
        return np.zeros((0, 3)), np.zeros((0, 3))
    pp, nn = np.vstack(out_p), np.vstack(out_n)
    keep = voxel_nearest_to_centroid(pp, spacing_m)
    return pp[keep], nn[keep]


@dataclass(frozen=True)
class DoseReport:
    """The dose a plan delivers (all doses in mJ/cm^2)."""

    required: float
    samples: NDArray[np.float64]  # (N, 3) target surface samples
    normals: NDArray[np.float64]  # (N, 3) their unit normals
    dose: NDArray[np.float64]  # (N,) at each
    reachable: NDArray[
        np.bool_
    ]  # (N,) the samples the cleaning points stand for (buffer zone excluded)
    sample_area_m2: float  # area per sample
    nontarget_dose: NDArray[np.float64]  # (M,) at the non-target samples
    lower_bound_s: float
    lamp_on_s: float
    iterations: int
    solver: str = "iterative"  # how the speeds were set: 'lp' (then corrected) or 'iterative'
    lp_ms: float = 0.0  # the linear programme: matrix and solve
    #: the bound on the non-target samples' dose the programme held (None: none)
    spill_bound_mJ_cm2: float | None = None
    #: (N,) samples the programme left under the dose for the spill bound
    short_by_spill: NDArray[np.bool_] | None = None

    @property
    def target_area_m2(self) -> float:
        return float(self.reachable.sum() * self.sample_area_m2)

    @property
    def covered_fraction(self) -> float:
        r = self.dose[self.reachable]
        return float((r >= self.required * (1 - 1e-9)).mean()) if len(r) else 0.0

    def summary(self) -> dict[str, Any]:
        r = self.dose[self.reachable]
        ratio = r / self.required if len(r) else np.zeros(1)
        return {
            "required_mJ_cm2": self.required,
            "target_area_m2": round(self.target_area_m2, 4),
            "covered_fraction": round(self.covered_fraction, 4),
            "overdose_mean": round(float(ratio.mean()), 3),
            "overdose_max": round(float(ratio.max()), 3),
            "nontarget_max_mJ_cm2": round(
                float(self.nontarget_dose.max()) if len(self.nontarget_dose) else 0.0, 4
            ),
            "lower_bound_s": round(self.lower_bound_s, 2),
            "lamp_on_s": round(self.lamp_on_s, 2),
            "lamp_on_over_lower_bound": round(self.lamp_on_s / self.lower_bound_s, 3)
            if self.lower_bound_s > 0
            else 0.0,
            "iterations": self.iterations,
            "solver": self.solver,
            "spill_bound_mJ_cm2": self.spill_bound_mJ_cm2,
            "under_required": self.under_required(),
        }

    def under_required(self) -> dict[str, int]:
        """Samples the cleaning points stand for left under D, by cause: ``spill_bound``
        (the programme yielded to the objects' bound), ``model`` (the rest: what the speed
        limits or the correction loop's last map leave short)."""
        short = self.reachable & (self.dose < self.required * (1 - 1e-9))
        by_spill = (
            short & self.short_by_spill if self.short_by_spill is not None else np.zeros_like(short)
        )
        return {"spill_bound": int(by_spill.sum()), "model": int((short & ~by_spill).sum())}


def dose_map_compiled(
    lamp: LampModel,
    poses: NDArray[np.float64],
    dt: NDArray[np.float64] | float,
    points: NDArray[np.float64],
    normals: NDArray[np.float64],
) -> NDArray[np.float64]:
    """:func:`dose_map` by a compiled loop: each point sums the closed-form irradiance of the
    poses within ``CUTOFF_M`` of it (found through a cell grid of the poses), in float64.
    The same model as :meth:`LampModel.irradiance_fast`; tested against :func:`dose_map`."""
    from planning.dose_kernel import dose_from_poses

    pts = np.ascontiguousarray(points, np.float64)
    out = np.zeros(len(pts))
    if len(pts) == 0 or len(poses) == 0:
        return out
    dts = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, np.float64), (len(poses),)))
    c = np.ascontiguousarray(poses[:, :3, 3], np.float64)
    ez = np.ascontiguousarray(poses[:, :3, 2], np.float64)
    return dose_from_poses(
        pts,
        np.ascontiguousarray(normals, np.float64),
        c,
        ez,
        dts,
        float(lamp.radius_m),
        float(np.pi * lamp.radiance),
        CUTOFF_M,
    )
