"""Point descriptors: XFeat's descriptors lifted onto cloud points through the views that see them, on a real
7-Scenes frame (redkitchen seq-01, calibration community: depth registered to the colour image)."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.point_descriptors import View, lift_descriptors, spread_views
from ca_i2p_core.appearance.xfeat import XFeat
from ca_i2p_core.config import AppearanceConfig
from ca_i2p_core.data import SevenScenes

TOLERANCE = AppearanceConfig().lift_depth_tolerance_m


@pytest.fixture(scope="module")
def view(sevenscenes_root):
    frame = SevenScenes(sevenscenes_root, "redkitchen", "seq-01", calibration="community").frame(0)
    return View(frame.color, frame.depth_in_color(), frame.K, np.eye(4))


@pytest.fixture(scope="module")
def xfeat():
    return XFeat(AppearanceConfig())


def _surface_pixels(view: View, step: int = 37) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (u, v) on a sparse grid with valid depth, and their points in the camera frame."""
    v, u = np.mgrid[5 : view.depth.shape[0] - 5 : step, 5 : view.depth.shape[1] - 5 : step].reshape(2, -1)
    pixels = np.stack([u, v], 1)
    points, pixels = geo.backproject(view.depth, view.K, pixels)
    keep = points[:, 2] > 0
    return pixels[keep].astype(np.float64), points[keep]


def test_a_lifted_descriptor_is_the_view_descriptor_at_the_point_pixel(view, xfeat):
    pixels, points = _surface_pixels(view)
    descriptors, seen = lift_descriptors(points, [view], xfeat, TOLERANCE)
    assert seen.all() and len(points) > 100
    np.testing.assert_allclose(descriptors, xfeat.describe(view.image, pixels), atol=1e-5)
    assert np.allclose(np.linalg.norm(descriptors, axis=1), 1.0, atol=1e-5)
    # a view from elsewhere does not change what the first view gives a point it alone sees
    away = View(view.image, view.depth, view.K, geo.make_pose(np.eye(3), [0.0, 0.0, -50.0]))
    np.testing.assert_array_equal(lift_descriptors(points, [view, away], xfeat, TOLERANCE)[0], descriptors)


def test_a_point_hidden_behind_the_surface_takes_nothing(view, xfeat):
    pixels, points = _surface_pixels(view)
    behind = points * 1.5  # on the same rays, 50 % farther than the surface the view saw
    descriptors, seen = lift_descriptors(np.vstack([points, behind, [[0.0, 0.0, -1.0]]]), [view], xfeat, TOLERANCE)
    n = len(points)
    assert seen[:n].all() and not seen[n:].any()
    assert not descriptors[n:].any()


def test_views_are_spread_over_the_frames():
    assert spread_views(list(range(25)), 5) == [0, 6, 12, 18, 24]
    assert spread_views([3, 4], 5) == [3, 4]


# --- the switch in the network --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def shipped_pair():
    from ca_i2p_core.cli.bench import BENCH_PAIRS
    from ca_i2p_core.data import load_pair, read_metadata

    record = read_metadata(BENCH_PAIRS / "metadata" / "redkitchen.pkl")[0]
    return load_pair(BENCH_PAIRS / "data", record)


def _forward(model, cfg, pair, appearance=None):
    import torch

    from ca_i2p_core.model.inputs import prepare_inputs

    points = pair.points[:4000]
    if appearance is not None:
        appearance = (appearance[0][: len(points)], appearance[1][: len(points)])
    with torch.inference_mode():
        return model(prepare_inputs(pair.image, pair.K, points, cfg, appearance))


def test_a_geometric_checkpoint_loads_with_the_branch_and_gives_its_own_results(shipped_pair):
    import dataclasses

    import torch

    from ca_i2p_core.checkpoint import CheckpointError, load_checkpoint, load_into_model
    from ca_i2p_core.model import CAI2P

    state, cfg, _ = load_checkpoint()
    assert not cfg.point.appearance_input  # the shipped network is xyz only
    plain = CAI2P(cfg).eval()
    load_into_model(plain, state, cfg, cfg)
    with_cfg = dataclasses.replace(cfg, point=dataclasses.replace(cfg.point, appearance_input=True))
    gained = CAI2P(with_cfg).eval()
    load_into_model(gained, state, cfg, with_cfg)
    rng = np.random.default_rng(0)
    n = len(shipped_pair.points)
    lifted = rng.normal(size=(n, cfg.point.appearance_dim)).astype(np.float32)
    appearance = (lifted / np.linalg.norm(lifted, axis=1, keepdims=True), rng.random(n) < 0.7)
    reference = _forward(plain, cfg, shipped_pair)
    for out in (_forward(gained, with_cfg, shipped_pair, appearance), _forward(gained, with_cfg, shipped_pair)):
        for key in ("node_feats", "patch_feats"):
            assert torch.equal(out[key], reference[key]), key  # bit for bit: the branch starts at zero
    with torch.no_grad():  # the branch is wired: once trained, the descriptors change the point features
        gained.point_backbone.appearance.mlp[-1].weight.normal_(0.0, 0.1)
    moved = _forward(gained, with_cfg, shipped_pair, appearance)["node_feats"]
    assert not torch.allclose(moved, reference["node_feats"])
    with pytest.raises(CheckpointError, match="unexpected"):  # the other way round is no checkpoint of this model
        load_into_model(plain, gained.state_dict(), with_cfg)


# --- fragments of build-pairs --appearance and the training samples ------------------------------------
@pytest.fixture(scope="module")
def lifted_pairs(sevenscenes_root, tmp_path_factory):
    from ca_i2p_core.data.build_pairs import BuildOptions, build

    out = tmp_path_factory.mktemp("lifted_pairs")
    opts = BuildOptions(
        dataset="7scenes",
        root=str(sevenscenes_root),
        out=str(out),
        scenes=["redkitchen"],
        frames_per_fragment=25,
        frames=(0, 50),
        image_stride=30,
        name="train",
        calibration="community",
        appearance=True,
    )
    records, _ = build(opts, progress=False)
    return out, records


def test_fragments_carry_descriptors_lifted_from_frames_that_are_no_pair_image(lifted_pairs):
    from ca_i2p_core.data import load_pair

    out, records = lifted_pairs
    images = {r["image_frame"] for r in records}
    for r in records:
        with np.load(out / "data" / r["appearance_file"]) as f:
            frames = set(f["frames"].tolist())
        assert frames and frames <= set(r["cloud_frames"]) and not frames & images
        assert len(frames) == AppearanceConfig().lift_max_views
        pair = load_pair(out / "data", r)
        descriptors, seen = pair.appearance
        assert len(descriptors) == len(pair.points) and seen.mean() > 0.8  # five views of 25 see most points
        assert np.allclose(np.linalg.norm(descriptors[seen], axis=1), 1.0, atol=2e-3)  # float16 on disk


def test_training_samples_keep_descriptors_with_their_points(lifted_pairs):
    import dataclasses

    from ca_i2p_core.config import get_config
    from ca_i2p_core.data.dataset import PairDataset
    from ca_i2p_core.data.frames import DataError
    from ca_i2p_core.training.items import training_item

    out, records = lifted_pairs
    cfg = get_config("compact")
    cfg.point = dataclasses.replace(cfg.point, appearance_input=True)
    cfg.data.max_points = 5000  # the cap subsamples: descriptors must follow the same rows
    sample = PairDataset(out / "data", records, cfg, train=True)[0]
    assert len(sample["point_appearance"]) == len(sample["point_seen"]) == len(sample["points"]) <= 5000
    from scipy.spatial import cKDTree

    from ca_i2p_core.data import load_pair

    pair = load_pair(out / "data", records[0])
    plain_sample = PairDataset(out / "data", records, cfg, train=False)[0]  # capped, not moved
    rows = cKDTree(pair.points).query(plain_sample["points"].numpy())[1]
    np.testing.assert_array_equal(plain_sample["point_appearance"].numpy(), pair.appearance[0][rows])
    np.testing.assert_array_equal(plain_sample["point_seen"].numpy(), pair.appearance[1][rows])
    item = training_item(sample, cfg)
    assert item["inputs"]["point_appearance"].shape == (len(sample["points"]), cfg.point.appearance_dim)
    plain = [{k: v for k, v in r.items() if k != "appearance_file"} for r in records]
    with pytest.raises(DataError, match="build-pairs --appearance"):
        PairDataset(out / "data", plain, cfg, train=False)[0]


def test_training_from_the_shipped_checkpoint_moves_the_new_branch(lifted_pairs, tmp_path):
    import torch

    from ca_i2p.cli import main as cli
    from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT, read_checkpoint

    out, _ = lifted_pairs
    meta = str(out / "metadata" / "train.pkl")
    args = ["train", "--config", "compact", "--data-root", str(out / "data"), "--metadata", meta]
    args += ["--val-metadata", meta, "--val-pairs", "1", "--val-every", "2", "--max-steps", "2", "--num-workers", "0"]
    args += ["--threads", "2", "--no-progress", "--point-appearance", "--init", str(DEFAULT_CHECKPOINT)]
    assert cli([*args, "--out", str(tmp_path / "run")]) == 0
    trained = read_checkpoint(tmp_path / "run" / "last.pt")
    assert trained["config"].point.appearance_input
    assert torch.count_nonzero(trained["state_dict"]["point_backbone.appearance.mlp.2.weight"]) > 0
