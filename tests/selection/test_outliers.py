"""The fast image-space SOR against the exact rule, on random clouds and the real frames."""

from __future__ import annotations

import numpy as np
import pytest

from selection.outliers import sor_decide, sor_exact_means, sor_image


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


@pytest.mark.parametrize("name", ["table_scene_mug_stereo_textured", "milk_cartoon_all_small_clorox"])
def test_image_path_agrees_with_exact_on_shared_frames(perceived, frames, name: str) -> None:  # type: ignore[no-untyped-def]
    import open3d as o3d

    c = perceived[name].target_cloud
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c.points))
    _, ind = pc.remove_statistical_outlier(nb_neighbors=300, std_ratio=2.0)
    ref = np.zeros(len(c), bool)
    ref[np.asarray(ind)] = True
    f = frames[name]
    ours = sor_image(c.points, c.pixel_index, (f.height, f.width))
    agreement = float((ours == ref).mean())
    assert agreement >= 0.99, agreement


def test_degenerate_inputs() -> None:
    assert sor_image(np.zeros((0, 3)), np.zeros(0, np.int64), (4, 4)).shape == (0,)
    assert sor_image(np.ones((1, 3)), np.zeros(1, np.int64), (4, 4)).tolist() == [True]
