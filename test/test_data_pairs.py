"""build-pairs on a slice of the real 7-Scenes frames, its layout, the cached ground truth, the Dataset."""

import json

import cv2
import numpy as np
import pytest
import torch

from ca_i2p.cli import main
from ca_i2p_core import geometry as geo
from ca_i2p_core.config import get_config
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data import load_pair, read_metadata
from ca_i2p_core.data.build_pairs import BuildOptions, build
from ca_i2p_core.data.dataset import PairDataset


def test_slice_pairs_layout_and_overlaps(built_pairs):
    out, records, summary = built_pairs
    assert 4 <= len(records) <= 16 and summary["candidates"] == 16  # 4 images x 4 fragments
    overlaps = np.array([r["overlap"] for r in records])
    assert overlaps.min() >= 0.5 and overlaps.max() <= 1.0
    same = [r for r in records if r["image_frame"] == r["cloud_frames"][0]]
    assert len(same) == 4 and all(r["overlap"] > 0.9 for r in same)  # an image against its own fragment
    assert all(np.allclose(r["cloud_to_image"], np.eye(4), atol=1e-9) for r in same)
    assert read_metadata(out / "metadata" / "slice.pkl")[0]["pair_id"] == records[0]["pair_id"]
    r = records[0]
    assert r["calibration"] == "none" and summary["calibration"] == "none"
    assert json.loads((out / "metadata" / "slice.summary.json").read_text())["pairs"] == len(records)
    data = out / "data"
    depth = cv2.imread(str(data / r["depth_file"]), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and 300 < np.median(depth[depth > 0]) < 4000  # millimetres
    cloud = np.load(data / r["cloud_file"])
    assert cloud.dtype == np.float32 and cloud.shape[1] == 3 and 10000 < len(cloud) < 200000
    assert (data / "redkitchen" / "camera-intrinsics.txt").is_file()
    pts = summary["points_per_cloud"]
    assert pts["min"] <= pts["median"] <= pts["max"]


def test_frames_range_restricts_images_and_fragments(tmp_path, sevenscenes_root):
    opts = BuildOptions(
        dataset="7scenes",
        root=str(sevenscenes_root),
        out=str(tmp_path),
        scenes=["redkitchen"],
        frames=(600, 660),
        frames_per_fragment=25,
        image_stride=20,
        min_overlap=0.0,
    )
    records, summary = build(opts, progress=False)
    assert summary["candidates"] == 3 * 2  # images 600/620/640, fragments 600-624, 625-649
    for r in records:
        assert 600 <= r["image_frame"] < 660 and all(600 <= i < 650 for i in r["cloud_frames"])
    again, _ = build(opts, progress=False)  # deterministic
    assert [(r["pair_id"], r["overlap"]) for r in again] == [(r["pair_id"], r["overlap"]) for r in records]


def test_cli_build_pairs_rgbdv2(tmp_path, rgbdv2_root, capsys):
    rc = main(
        [
            "build-pairs",
            "--dataset",
            "rgbdv2",
            "--root",
            str(rgbdv2_root),
            "--scenes",
            "1",
            "--image-stride",
            "50",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    assert rc == 0
    # 5 images x 4 single-frame fragments (the window of frame 200 reaches past the last frame)
    assert "pairs of 20 candidates" in capsys.readouterr().out
    records = read_metadata(tmp_path / "metadata" / "all.pkl")
    assert {r["image_frame"] for r in records} == {0, 50, 100, 150, 200}
    assert all(r["overlap"] >= 0.3 and r["calibration"] == "registered" for r in records)
    pair = load_pair(tmp_path / "data", records[0])
    assert abs(pair.K[0, 0] - 525.0) < 1e-9 and pair.depth.max() < 6.0


def test_cli_build_pairs_frames_layout(tmp_path, frames_root, capsys):
    rc = main(
        [
            "build-pairs",
            "--dataset",
            "frames",
            "--root",
            str(frames_root),
            "--scenes",
            "bundlefusion-apt0",
            "--frames",
            "0:12",
            "--frames-per-fragment",
            "2",
            "--image-stride",
            "3",
            "--out",
            str(tmp_path),
            "--quiet",
        ]
    )
    assert rc == 0
    assert "pairs of 24 candidates" in capsys.readouterr().out  # 4 images x 6 two-frame fragments
    records = read_metadata(tmp_path / "metadata" / "all.pkl")
    assert records and all(r["dataset"] == "frames" and r["overlap"] >= 0.3 for r in records)
    assert {r["image_frame"] for r in records} <= {0, 3, 6, 9}

    def depth_error(pair, T):
        """Median |z - depth| of the cloud points that land in front of or near the image's depth."""
        cam = geo.transform(T, pair.points.astype(np.float64))
        uv, z = geo.project(cam, pair.K)
        ok = geo.in_image(uv, 640, 480) & (z > 0)
        u, v = np.round(uv[ok]).astype(int).T
        d = pair.depth[v, u]
        near = (d > 0) & (cam[ok][:, 2] < d + 0.15)
        return float(np.median(np.abs(cam[ok][near][:, 2] - d[near])))

    for r in records:  # the ground truth puts the fragment on the image's depth
        pair = load_pair(tmp_path / "data", r)
        assert abs(pair.K[0, 0] - 582.871) < 1e-6
        assert depth_error(pair, pair.cloud_to_image) < 0.035  # BundleFusion poses, depth 0.6-3.6 m, baselines to 2 m
        assert depth_error(pair, geo.make_pose(np.eye(3), [0, 0, 0.10]) @ pair.cloud_to_image) > 0.06
    assert (
        main(
            [
                "build-pairs",
                "--dataset",
                "frames",
                "--root",
                str(frames_root),
                "--split",
                "train",
                "--out",
                str(tmp_path / "x"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "frames layout has no official splits" in capsys.readouterr().err


def test_cached_correspondences_reproject_within_thresholds(built_pairs):
    out, records, _ = built_pairs
    cfg = get_config("paper").data
    r = min(records, key=lambda r: r["overlap"])
    pair = load_pair(out / "data", r)
    cache = gt.cache_path(
        out / "data" / r["cloud_file"],
        pair.pair_id,
        len(pair.points),
        gt.points_digest(pair.points),
        cfg.gt_dist_3d,
        cfg.gt_dist_2d,
        cfg.pixel_stride,
    )
    args = (pair.depth, pair.K, pair.points, pair.cloud_to_image, cfg.gt_dist_3d, cfg.gt_dist_2d, cfg.pixel_stride)
    pixels, idx = gt.cached_correspondences(cache, *args)
    assert cache.is_file() and len(pixels) > 1000
    cam = geo.transform(pair.cloud_to_image, pair.points[idx].astype(np.float64))
    uv, _ = geo.project(cam, pair.K)
    assert np.linalg.norm(uv - pixels, axis=1).max() < cfg.gt_dist_2d
    back, _ = geo.backproject(pair.depth, pair.K, pixels)
    assert np.linalg.norm(back - cam, axis=1).max() < cfg.gt_dist_3d
    # the pixel side of the ground truth agrees with the pair's overlap (which used a coarser grid)
    share = len(np.unique(pixels, axis=0)) / (pair.depth[:: cfg.pixel_stride, :: cfg.pixel_stride] > 0).sum()
    assert abs(share - r["overlap"]) < 0.05
    np.savez(cache, pixels=pixels[:10], points=idx[:10])  # a second call reads the cache
    assert len(gt.cached_correspondences(cache, *args)[0]) == 10
    cache.unlink()


@pytest.mark.parametrize("train", [False, True])
def test_dataset_sample(built_pairs, train):
    out, records, _ = built_pairs
    cfg = get_config("compact")
    ds = PairDataset(out / "data", out / "metadata" / "slice.pkl", cfg, train=train)
    torch.manual_seed(0)
    s = ds[0]
    assert s["image"].shape == (1, 480, 640) and s["image"].dtype == torch.float32
    assert abs(float(s["image"].mean())) < 1e-4
    assert s["depth"].shape == (480, 640) and s["K"].shape == (3, 3) and s["transform"].shape == (4, 4)
    assert (
        s["points"].shape[0] <= cfg.data.max_points and s["points"].shape[1] == 3 and s["points"].dtype == torch.float32
    )
    assert s["corr_pixels"].dtype == torch.int64 and s["corr_pixels"].shape[1] == 2
    assert len(s["corr_points"]) == len(s["corr_pixels"]) > 1000
    assert int(s["corr_points"].max()) < cfg.data.max_points
    T = s["transform"].double().numpy()
    cam = geo.transform(T, s["points"].double().numpy()[s["corr_points"].numpy()])
    uv, _ = geo.project(cam, s["K"].double().numpy())
    err = np.linalg.norm(uv - s["corr_pixels"].numpy(), axis=1)
    # augmentation moves the cloud and updates the transform; only mm jitter is left
    assert np.percentile(err, 95) < cfg.data.gt_dist_2d
    record_T = np.asarray(records[0]["cloud_to_image"])
    moved = not np.allclose(T, record_T, atol=1e-4)
    assert moved == train
    if not train:
        again = ds[0]
        assert torch.equal(again["points"], s["points"]) and torch.equal(again["corr_points"], s["corr_points"])


def test_dataset_rgb_option(built_pairs):
    out, _, _ = built_pairs
    cfg = get_config("compact")
    cfg.data.gray = False
    s = PairDataset(out / "data", out / "metadata" / "slice.pkl", cfg)[0]
    assert s["image"].shape == (3, 480, 640)
