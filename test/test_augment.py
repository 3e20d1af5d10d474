"""Training augmentation (ca_i2p_core/data/augment.py) on real 7-Scenes frames and pairs: seeded, ground truth
consistent with the new image / depth / K / pose, photometric ops leave geometry alone, cloud ops keep the
correspondence indices valid."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from _tiny_pairs import build_tiny_pairs

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import AugmentConfig, Config, get_config
from ca_i2p_core.data import augment as aug
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data.dataset import PairDataset
from ca_i2p_core.data.pairs import read_metadata
from ca_i2p_core.data.sevenscenes import SevenScenes

DATA = get_config("compact").data
PROBS = [f.name for f in dataclasses.fields(AugmentConfig) if f.name.endswith("_prob")]


def only(*groups: str, **values) -> AugmentConfig:
    """Every op whose probability name starts with one of ``groups`` always on, all others off."""
    return AugmentConfig(**{p: float(p.startswith(groups)) for p in PROBS}, **values)


PHOTOMETRIC = ("brightness", "contrast", "saturation", "hue", "gamma", "blur", "motion", "noise", "jpeg")
CLOUD = ("density", "dropout", "depth_noise")


@pytest.fixture(scope="module")
def frame(sevenscenes_root):
    """Frame 100 with depth in the colour camera, its cloud (every 2nd depth pixel) in world coordinates and
    the ground truth T_cam_world: a dense cloud, so correspondences reproject to about a pixel."""
    f = SevenScenes(sevenscenes_root, "redkitchen", "seq-01", "community").frame(100)
    return f.color, f.depth_in_color(), f.K, geo.transform(f.pose, f.points(2)), geo.invert(f.pose)


@pytest.fixture(scope="module")
def pairs(sevenscenes_root, tmp_path_factory):
    return build_tiny_pairs(sevenscenes_root, tmp_path_factory.mktemp("aug_pairs"))


def _gt(depth, K, points, T):
    return gt.correspondences(depth, K, points, T, DATA.gt_dist_3d, DATA.gt_dist_2d, DATA.pixel_stride)


def _reprojection(points, T, K, pixels):
    uv, _ = geo.project(geo.transform(T, points), K)
    return np.linalg.norm(uv - pixels, axis=1)


def test_view_ground_truth_follows_the_new_k_pose_and_depth(frame):
    image, depth, K, points, T = frame
    cfg = only("zoom", "rotation", zoom_range=(1.2, 1.3), rotation_deg=6.0)
    view = aug.warp_view(image, depth, K, T, np.random.default_rng(0), cfg)
    assert 1.2 <= view.zoom <= 1.3 and abs(view.roll_deg) > 4.0  # this seed rolls far enough to tell
    assert view.image.shape == image.shape and view.depth.shape == depth.shape and view.depth.dtype == np.float32
    assert not np.allclose(view.K, K) and not np.allclose(view.cloud_to_image, T)

    pixels, idx = _gt(view.depth, view.K, points, view.cloud_to_image)
    valid = (view.depth[:: DATA.pixel_stride, :: DATA.pixel_stride] > 0).sum()
    assert len(np.unique(pixels, axis=0)) > 0.95 * valid  # almost every depth pixel finds its own point
    err = _reprojection(points[idx], view.cloud_to_image, view.K, pixels)
    assert np.median(err) < 1.5 and np.percentile(err, 90) < 2.5  # unwarped: 0.9 / 1.6 px
    # the warped depth (nearest neighbour) agrees with the moved points' depth
    z = geo.transform(view.cloud_to_image, points[idx])[:, 2]
    dz = np.abs(view.depth[pixels[:, 1], pixels[:, 0]] - z)
    assert np.median(dz) < 0.002 and np.percentile(dz, 95) < 0.02
    # the warped colour image agrees with the original at the same points
    uv_old, _ = geo.project(geo.transform(T, points[idx]), K)
    old = np.rint(uv_old).astype(int)
    inside = geo.in_image(uv_old, image.shape[1], image.shape[0])
    diff = np.abs(
        image[old[inside, 1], old[inside, 0]].astype(float) - view.image[pixels[inside, 1], pixels[inside, 0]]
    ).mean(axis=1)
    shuffled = np.abs(
        image[old[inside, 1], old[inside, 0]].astype(float)
        - view.image[np.roll(pixels[inside, 1], 5000), np.roll(pixels[inside, 0], 5000)]
    ).mean(axis=1)
    assert np.median(diff) < 0.3 * np.median(shuffled)

    # the same ground truth read with the old K or the old pose is far off: both had to be updated
    assert np.median(_reprojection(points[idx], view.cloud_to_image, K, pixels)) > 20.0
    assert np.median(_reprojection(points[idx], T, view.K, pixels)) > 8.0
    # and the old depth does not fit the new K / pose
    assert np.median(np.abs(depth[pixels[:, 1], pixels[:, 0]] - z)) > 10 * max(np.median(dz), 1e-3)


def test_view_pixels_from_outside_have_no_depth(frame):
    image, depth, K, _, T = frame
    view = aug.warp_view(image, depth, K, T, np.random.default_rng(0), only("rotation", rotation_deg=10.0))
    assert view.zoom == 1.0 and abs(view.roll_deg) > 5.0
    corners = np.array([[0, 0], [639, 0], [0, 479], [639, 479]], float)
    # a rolled camera's corners see outside the input image
    src = _source_pixels(view.pixel_map, corners)
    assert not geo.in_image(src, 640, 480).any()
    assert (view.depth[[0, 0, 479, 479], [0, 639, 0, 639]] == 0).all()
    # depth values are only moved, never interpolated (nearest neighbour; invalid stays 0)
    assert set(np.unique(view.depth)) <= set(np.unique(depth))


def _source_pixels(pixel_map, pixels):
    A = np.vstack([pixel_map, [0, 0, 1]])
    return (np.linalg.inv(A) @ np.c_[pixels, np.ones(len(pixels))].T).T[:, :2]


def test_no_view_drawn_returns_none(frame):
    image, depth, K, _, T = frame
    assert aug.warp_view(image, depth, K, T, np.random.default_rng(0), only()) is None


def test_photometric_keeps_shape_dtype_and_geometry(frame):
    image, depth, K, _, T = frame
    before = image.copy()
    outs = [aug.photometric(image, np.random.default_rng(seed), only(*PHOTOMETRIC)) for seed in range(3)]
    for out in outs:
        assert out.shape == image.shape and out.dtype == np.uint8
        assert np.abs(out.astype(int) - image).mean() > 2.0  # it did something
        # edges stay where they were: the change is photometric, not geometric
        g0, g1 = (np.gradient(x.astype(float).mean(axis=2)) for x in (image, out))
        mag0, mag1 = np.hypot(*g0), np.hypot(*g1)
        assert np.corrcoef(mag0.ravel(), mag1.ravel())[0, 1] > 0.5
    assert np.array_equal(image, before)  # input untouched
    # each op alone also keeps shape and dtype
    for op in PHOTOMETRIC:
        out = aug.photometric(image, np.random.default_rng(1), only(op))
        assert out.shape == image.shape and out.dtype == np.uint8, op
    with pytest.raises(ValueError, match="uint8 RGB"):
        aug.photometric(image.astype(np.float32), np.random.default_rng(0), only(*PHOTOMETRIC))


def test_seeded(frame):
    image, depth, K, points, T = frame
    cfg = only(*PHOTOMETRIC, *CLOUD, "zoom", "rotation")

    def run(seed):
        rng = np.random.default_rng(seed)
        view = aug.warp_view(image, depth, K, T, rng, cfg)
        cloud, _, _ = aug.augment_cloud(points, view.cloud_to_image, rng, cfg)
        return view, cloud, aug.photometric(view.image, rng, cfg)

    (v1, c1, p1), (v2, c2, p2), (v3, c3, p3) = run(7), run(7), run(8)
    assert np.array_equal(v1.depth, v2.depth) and np.array_equal(v1.K, v2.K) and np.array_equal(c1, c2)
    assert np.array_equal(p1, p2)
    assert not np.allclose(v1.K, v3.K) and len(c1) != len(c3) and not np.array_equal(p1, p3)


def test_cloud_augmentation_keeps_correspondence_indices_valid(frame):
    image, depth, K, points, T = frame
    points = points[geo.random_subset(len(points), 20000, 0)].astype(np.float32)
    rng = np.random.default_rng(3)
    cloud, keep, changed = aug.augment_cloud(points, T, rng, only(*CLOUD))
    cfg = AugmentConfig()
    assert changed and cloud.dtype == np.float32
    assert keep.shape == (len(points),) and keep.sum() == len(cloud)  # what travels with the points follows keep
    dropped, kept, _ = aug.augment_cloud(points, T, np.random.default_rng(1), only("density", "dropout"))
    assert not kept.all() and np.array_equal(dropped, points[kept])
    assert cfg.density_keep[0] * (1 - cfg.dropout_max_share) * len(points) <= len(cloud) < len(points)
    pixels, idx = _gt(depth, K, cloud, T)
    assert len(idx) > 5000 and idx.max() < len(cloud)
    cam = geo.transform(T, cloud[idx].astype(np.float64))
    assert _reprojection(cloud[idx], T, K, pixels).max() < DATA.gt_dist_2d
    back, _ = geo.backproject(depth, K, pixels)
    assert np.linalg.norm(back - cam, axis=1).max() < DATA.gt_dist_3d
    # depth noise moves points along the camera rays only: their bearing from the camera stays
    noisy, _, _ = aug.augment_cloud(points, T, np.random.default_rng(0), only("depth_noise", depth_noise=0.01))
    centre = geo.invert(T)[:3, 3]
    a, b = points - centre, noisy - centre
    assert np.abs(np.linalg.norm(b, axis=1) - np.linalg.norm(a, axis=1)).mean() > 0.005
    cos = np.sum(a * b, axis=1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.01
    unchanged, _, changed = aug.augment_cloud(points, T, rng, only())
    assert unchanged is points and not changed


def _all_on(cfg: Config) -> Config:
    cfg.augment = only(*PHOTOMETRIC, *CLOUD, "zoom", "rotation")
    return cfg


def test_dataset_training_sample_is_seeded_and_consistent(pairs):
    cfg = _all_on(get_config("compact"))
    records = read_metadata(pairs / "metadata" / "train.pkl")
    plain = PairDataset(pairs / "data", records, get_config("compact"), train=False)[0]

    def sample(seed):
        torch.manual_seed(seed)
        return PairDataset(pairs / "data", records, cfg, train=True)[0]

    s1, s2, s3 = sample(0), sample(0), sample(1)
    for key in ("image", "depth", "K", "points", "transform", "corr_pixels", "corr_points"):
        assert torch.equal(s1[key], s2[key]), key
    assert not torch.equal(s1["K"], s3["K"]) and not torch.equal(s1["image"], s3["image"])
    for s in (s1, s3):
        assert s["image"].shape == plain["image"].shape and s["depth"].shape == plain["depth"].shape
        assert not torch.equal(s["K"], plain["K"]) and len(s["points"]) < len(plain["points"])
        idx, pixels = s["corr_points"].numpy(), s["corr_pixels"].numpy()
        assert len(idx) > 1000 and idx.max() < len(s["points"])
        T, K = s["transform"].double().numpy(), s["K"].double().numpy()
        cam = geo.transform(T, s["points"].double().numpy()[idx])
        err = np.linalg.norm(geo.project(cam, K)[0] - pixels, axis=1)
        assert np.percentile(err, 95) < DATA.gt_dist_2d  # + the rigid move's mm jitter
        back, _ = geo.backproject(s["depth"].double().numpy(), K, pixels)
        assert np.percentile(np.linalg.norm(back - cam, axis=1), 95) < DATA.gt_dist_3d


def test_dataset_augmented_sample_never_uses_or_writes_the_cache(pairs):
    cfg = _all_on(get_config("compact"))
    cfg.data.max_points = 10**7  # the cloud stays under the cap: a cacheable sample
    records = read_metadata(pairs / "metadata" / "train.pkl")[:1]
    gt_dir = (pairs / "data" / records[0]["cloud_file"]).parent / "gt"
    before = set(gt_dir.glob("*.npz")) if gt_dir.is_dir() else set()
    torch.manual_seed(0)
    PairDataset(pairs / "data", records, cfg, train=True)[0]
    assert (set(gt_dir.glob("*.npz")) if gt_dir.is_dir() else set()) == before
    cfg.augment.enabled = False  # switched off: the cache is used as before
    PairDataset(pairs / "data", records, cfg, train=True)[0]
    assert len(set(gt_dir.glob("*.npz")) - before) == 1


def test_config_without_augment_section_loads_as_trained_without_it(tmp_path):
    d = get_config("compact").to_dict()
    d.pop("augment")
    assert Config.from_dict(d).augment == AugmentConfig(enabled=False)
    assert Config.from_dict(get_config("compact").to_dict()) == get_config("compact")
