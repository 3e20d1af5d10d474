"""Novel training views (ca_i2p_core/data/novel_view.py) on a real 7-Scenes frame: the render is the frame
itself when the camera does not move, the new pose is exact (the rendered depth lands on the frame's own
surface only through the new pose), ground truth computed on a rendered sample reprojects, and draws are
seeded."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import AugmentConfig, get_config
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data.novel_view import novel_view, splat
from ca_i2p_core.data.sevenscenes import SevenScenes

DATA = get_config("compact").data
ALWAYS = AugmentConfig(novel_view_prob=1.0)


@pytest.fixture(scope="module")
def frame(sevenscenes_root):
    """Frame 100: colour, depth in the colour camera, K, T_cam_world, and the world points of its depth."""
    f = SevenScenes(sevenscenes_root, "redkitchen", "seq-01", "community").frame(100)
    depth = f.depth_in_color()
    return f.color, depth, f.K, geo.invert(f.pose), geo.transform(f.pose, geo.backproject(depth, f.K)[0])


def test_a_camera_that_does_not_move_renders_the_frame(frame):
    image, depth, K, T, _ = frame
    still = dataclasses.replace(ALWAYS, novel_view_deg=0.0, novel_view_shift_m=0.0)
    view = novel_view(image, depth, K, T, np.random.default_rng(0), still)
    assert np.allclose(view.camera_move, np.eye(4)) and np.allclose(view.cloud_to_image, T)
    valid = depth > 0
    # each pixel keeps its own point, unless a neighbour's footprint is over 1 % nearer (a foreground edge
    # grows by up to a pixel)
    same = view.depth[valid] == depth[valid]
    assert same.mean() > 0.97
    assert (view.depth[valid][~same] < depth[valid][~same] / 1.01 + 2e-4).all()  # 0.1 mm sort steps
    assert np.array_equal(view.image[valid][same], image[valid][same])
    assert np.count_nonzero(view.depth[~valid]) < 0.1 * np.count_nonzero(~valid)


def test_the_new_pose_is_exact(frame):
    image, depth, K, T, world = frame
    tree = cKDTree(world)
    for seed in range(3):
        view = novel_view(image, depth, K, T, np.random.default_rng(seed), ALWAYS)
        move = view.camera_move
        assert geo.rotation_angle_deg(move[:3, :3]) <= ALWAYS.novel_view_deg + 1e-6
        assert np.allclose(view.cloud_to_image, move @ T) and np.allclose(view.K, K)
        assert 0.3 < np.count_nonzero(view.depth) / depth.size < 0.9  # holes left as they are
        points, _ = geo.backproject(view.depth, K)
        near = tree.query(geo.transform(geo.invert(view.cloud_to_image), points[::10]))[0]
        assert np.median(near) < 0.003 and np.percentile(near, 95) < 0.006  # measured 1.2-1.4 / 2.4-3.0 mm
        # read with the frame's old pose, the same depth misses the surface by centimetres
        stale = tree.query(geo.transform(geo.invert(T), points[::10]))[0]
        assert np.median(stale) > 0.02
        # a black pixel is a pixel no point reached
        assert not view.image[view.depth == 0].any()


def test_ground_truth_on_a_rendered_view_reprojects(frame):
    image, depth, K, T, world = frame
    cloud = world[::4]
    view = novel_view(image, depth, K, T, np.random.default_rng(1), ALWAYS)
    d = DATA
    pixels, idx = gt.correspondences(
        view.depth, K, cloud, view.cloud_to_image, d.gt_dist_3d, d.gt_dist_2d, d.pixel_stride
    )
    assert len(idx) > 5000
    uv, _ = geo.project(geo.transform(view.cloud_to_image, cloud[idx]), K)
    err = np.linalg.norm(uv - pixels, axis=1)
    assert np.median(err) < 1.5
    # the rendered colour at a correspondence is the frame's colour at that point
    uv_old, _ = geo.project(geo.transform(T, cloud[idx]), K)
    old = np.clip(np.rint(uv_old).astype(int), 0, [image.shape[1] - 1, image.shape[0] - 1])
    source = image[old[:, 1], old[:, 0]].astype(float)
    rendered = view.image[pixels[:, 1], pixels[:, 0]]
    diff = np.abs(source - rendered).mean(1)
    shuffled = np.abs(source - np.roll(rendered, 997, 0)).mean(1)
    assert np.median(diff) < 0.3 * np.median(shuffled)


def test_seeded_and_off(frame):
    image, depth, K, T, _ = frame
    a, b = (novel_view(image, depth, K, T, np.random.default_rng(7), ALWAYS) for _ in range(2))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.cloud_to_image, b.cloud_to_image)
    assert novel_view(image, depth, K, T, np.random.default_rng(7), AugmentConfig()) is None  # default: off
    with pytest.raises(ValueError, match="differ in size"):
        novel_view(image, depth[:-1], K, T, np.random.default_rng(0), ALWAYS)


def test_splat_keeps_the_nearest_point():
    K = geo.intrinsics(100.0, 100.0, 10.0, 10.0)
    points = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0]])  # one ray, three depths
    colors = np.array([[1], [2], [3]], np.uint8)
    image, depth = splat(colors, points, K, (20, 20))
    assert image[10, 10, 0] == 2 and depth[10, 10] == 1.0
    assert np.count_nonzero(depth) == 4  # a 2 x 2 footprint
