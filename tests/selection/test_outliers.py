"""The fast image-space SOR against the exact rule, on random clouds and the real frames."""

from __future__ import annotations

import numpy as np
import pytest

import selection.outliers as sor
from selection.outliers import sor_decide, sor_exact_means, sor_image

pytestmark = pytest.mark.fast

FRAMES = ["table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox"]


def test_exact_means_match_open3d_rule() -> None:
    import open3d as o3d

    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.normal(0, 0.05, (3000, 3)), rng.uniform(-1, 1, (60, 3))])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    _, ind = pc.remove_statistical_outlier(nb_neighbors=300, std_ratio=2.0)
    ref = np.zeros(len(pts), bool)
    ref[np.asarray(ind)] = True
    ours = sor_decide(sor_exact_means(pts, 300), 2.0)
    assert np.array_equal(ours, ref)


@pytest.fixture(scope="module")
def open3d_inliers(perceived):
    """Open3D's own decision on each shared frame's target cloud, computed once."""
    import open3d as o3d

    out = {}
    for name in FRAMES:
        c = perceived[name].target_cloud
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c.points))
        _, ind = pc.remove_statistical_outlier(nb_neighbors=300, std_ratio=2.0)
        ref = np.zeros(len(c), bool)
        ref[np.asarray(ind)] = True
        out[name] = ref
    return out


def _agreement(perceived, frames, ref, name, **kw) -> float:
    c, f = perceived[name].target_cloud, frames[name]
    ours = sor_image(c.points, c.pixel_index, (f.height, f.width), **kw)
    return float((ours == ref[name]).mean())


@pytest.mark.parametrize("name", FRAMES)
def test_image_path_agrees_with_exact_on_shared_frames(
    perceived, frames, open3d_inliers, name: str
) -> None:
    for seed in (0, 1):  # the calibration sample is seeded; any seed must agree
        agreement = _agreement(perceived, frames, open3d_inliers, name, seed=seed)
        assert agreement >= 0.99, (seed, agreement)


@pytest.mark.parametrize("name", FRAMES)
def test_sampled_tail_and_its_fallback_agree_too(
    perceived, frames, open3d_inliers, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the mug frame's tail is small enough to be computed whole; force the sampled branch,
    # then its fallback (no standard error accepted: the whole tail computed after all)
    monkeypatch.setattr(sor, "TAIL_EXACT_MAX", 0)
    assert _agreement(perceived, frames, open3d_inliers, name) >= 0.99
    monkeypatch.setattr(sor, "TAIL_SE_MAX", 0.0)
    assert _agreement(perceived, frames, open3d_inliers, name) >= 0.99


def _plane_image(h: int, w: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A pinhole camera (f = w) looking at a plane 1 m away, with 1 mm depth noise."""
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u - w / 2) / w, (v - h / 2) / w
    z = 1.0 + rng.normal(0, 0.001, (h, w))
    return np.stack([x * z, y * z, z], axis=-1).reshape(-1, 3), np.arange(h * w)


def test_windows_across_a_depth_step_do_not_move_the_threshold() -> None:
    # a box top 25 cm in front of the table, both in the target mask (as the mug frame's mask
    # takes in part of an object): the windows on its rim hold points of both surfaces, and
    # their RMS is many times the points' real k-NN mean, which raised the threshold
    rng = np.random.default_rng(3)
    h, w = 240, 320
    pts, pix = _plane_image(h, w, rng)
    img = pts.reshape(h, w, 3)
    img[80:160, 100:220] *= 0.75
    exact = sor_decide(sor_exact_means(pts, 300), 2.0)
    fast = sor_image(pts, pix, (h, w))
    assert float((fast == exact).mean()) >= 0.99
    # the estimate alone (no calibration, no exact values) is far off here
    alone = sor_image(pts, pix, (h, w), calib_samples=0)
    assert float((alone == exact).mean()) < float((fast == exact).mean())


def test_isolated_flying_pixels_are_outliers() -> None:
    # single pixels 20 to 40 cm in front of the plane, each alone in its window: the window
    # estimate of a lone pixel is 0, so the fast path must compute them exactly
    rng = np.random.default_rng(4)
    h, w = 100, 140
    pts, pix = _plane_image(h, w, rng)
    keep = np.ones(h * w, bool)
    lone = []
    for v in range(15, h - 15, 23):
        for u in range(15, w - 15, 23):
            i = v * w + u
            keep[
                (np.abs(np.arange(h * w) // w - v) <= 10) & (np.abs(np.arange(h * w) % w - u) <= 10)
            ] = False
            keep[i] = True
            pts[i] *= rng.uniform(0.6, 0.8)
            lone.append(i)
    pts, pix = pts[keep], pix[keep]
    lone_at = np.searchsorted(pix, lone)
    exact = sor_decide(sor_exact_means(pts, 300), 2.0)
    fast = sor_image(pts, pix, (h, w))
    assert not exact[lone_at].any()
    assert not fast[lone_at].any()
    assert float((fast == exact).mean()) >= 0.99


def test_degenerate_inputs() -> None:
    assert sor_image(np.zeros((0, 3)), np.zeros(0, np.int64), (4, 4)).shape == (0,)
    assert sor_image(np.ones((1, 3)), np.zeros(1, np.int64), (4, 4)).tolist() == [True]
