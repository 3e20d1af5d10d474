"""Registrar: the one inference call, its result fields, and its handling of bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _model_pair import real_pair

from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT, CheckpointError, save_checkpoint
from ca_i2p_core.cli.bench import BENCH_PAIRS
from ca_i2p_core.config import get_config
from ca_i2p_core.data import load_pair, read_metadata
from ca_i2p_core.metrics.registration import registration_rmse
from ca_i2p_core.model import CAI2P
from ca_i2p_core.pose.pnp import NO_RELIABLE_POSE
from ca_i2p_core.registrar import STAGES, Registrar, RegistrationInputError
from ca_i2p_core.training.evaluation import coarse_features, patch_overlap


@pytest.fixture(scope="module")
def registrar():
    cfg = get_config("compact")
    torch.manual_seed(0)
    return Registrar(CAI2P(cfg), cfg)


@pytest.fixture(scope="module")
def pair(tmp_path_factory, sevenscenes_root):
    return real_pair(tmp_path_factory, sevenscenes_root, get_config("compact"))[1]


def test_result_fields_of_an_untrained_model(registrar, pair):
    res = registrar.register(pair.image, pair.K, pair.points)
    assert res.transform.shape == (4, 4) and res.covariance.shape == (6, 6)
    assert set(res.timings) == set(STAGES) and all(v >= 0 for v in res.timings.values())
    m = res.num_correspondences
    assert res.pixels.shape == (m, 2) and res.points.shape == (m, 3) and res.inliers.shape == (m,)
    assert res.scores.shape == (m,) and res.num_inliers == int(res.inliers.sum())
    assert res.success == (res.reason == "") and res.mode == "global"
    assert np.isnan(res.reprojection_error_px) == (not res.success)
    if not res.success:
        assert np.array_equal(res.transform, np.eye(4))
    assert res.used_points == min(len(pair.points), registrar.cfg.data.max_points) and res.dropped_points == 0


def test_from_checkpoint_without_a_shipped_one_warns(recwarn):
    reg = Registrar.from_checkpoint(None)
    if DEFAULT_CHECKPOINT.exists():
        assert reg.warning == ""
    else:
        assert "UNTRAINED" in reg.warning and any("UNTRAINED" in str(w.message) for w in recwarn)
        assert reg.cfg.name == "compact"


def test_gray_and_rgb_images_register_the_same(registrar, pair):
    gray = np.round(pair.image.astype(np.float64) @ [0.2125, 0.7154, 0.0721]).clip(0, 255).astype(np.uint8)
    a = coarse_features(registrar, gray, pair.K, pair.points)[0]
    b = coarse_features(registrar, np.repeat(gray[..., None], 3, axis=2), pair.K, pair.points)[0]
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_non_finite_points_are_dropped_and_counted(registrar, pair):
    points = pair.points[:6000].astype(np.float64)
    dirty = points.copy()
    dirty[::100] = np.nan
    dirty[1::250, 1] = np.inf
    clean = dirty[np.isfinite(dirty).all(1)]
    a, b = registrar.register(pair.image, pair.K, dirty), registrar.register(pair.image, pair.K, clean)
    assert a.dropped_points == len(dirty) - len(clean) > 0 and a.used_points == len(clean)
    assert any("non-finite" in w for w in a.warnings)
    np.testing.assert_array_equal(a.pixels, b.pixels)
    np.testing.assert_array_equal(a.transform, b.transform)


def test_large_clouds_are_subsampled_deterministically(registrar, pair):
    rng = np.random.default_rng(0)
    big = np.concatenate([pair.points, pair.points + rng.normal(0, 0.005, pair.points.shape)])
    big = np.concatenate([big, big + rng.normal(0, 0.005, big.shape)])  # > 30k points
    a, b = registrar.register(pair.image, pair.K, big), registrar.register(pair.image, pair.K, big)
    assert a.used_points == registrar.cfg.data.max_points < len(big)
    np.testing.assert_array_equal(a.points, b.points)


def test_empty_all_nan_and_too_sparse_clouds_fail_with_reason(registrar, pair):
    res = registrar.register(pair.image, pair.K, np.zeros((0, 3)))
    assert not res.success and "empty" in res.reason
    res = registrar.register(pair.image, pair.K, np.full((50, 3), np.nan))
    assert not res.success and "empty" in res.reason and res.dropped_points == 50
    sparse = pair.points[:: len(pair.points) // 20][:20]
    res = registrar.register(pair.image, pair.K, sparse)
    assert not res.success and "sparse" in res.reason


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((480, 640), np.float32), "dtype uint8"),
        (np.zeros((480, 640, 4), np.uint8), "HxW or HxWx3"),
        (np.zeros((40, 60), np.uint8), "smaller than"),
        ([[0, 1], [2, 3]], "numpy array"),
    ],
)
def test_bad_images_raise_clear_errors(registrar, pair, image, message):
    with pytest.raises(RegistrationInputError, match=message):
        registrar.register(image, pair.K, pair.points)


def test_bad_intrinsics_and_points_raise_clear_errors(registrar, pair):
    with pytest.raises(RegistrationInputError, match="K: .*not invertible"):
        registrar.register(pair.image, np.zeros((3, 3)), pair.points)
    with pytest.raises(RegistrationInputError, match="K: .*3x3"):
        registrar.register(pair.image, np.eye(4), pair.points)
    with pytest.raises(RegistrationInputError, match="points: expected shape Nx3"):
        registrar.register(pair.image, pair.K, pair.points[:, :2])
    with pytest.raises(RegistrationInputError, match="points: expected an Nx3"):
        registrar.register(pair.image, pair.K, [["a", "b", "c"]])
    assert issubclass(RegistrationInputError, ValueError)


def test_one_point_budget_rule(registrar, pair):
    """The model's data.max_points, lowered (never raised) by a caller's cap; 0 / None keep the model's."""
    cap = registrar.cfg.data.max_points
    assert registrar.point_budget() == registrar.point_budget(0) == registrar.point_budget(10 * cap) == cap
    assert registrar.point_budget(500) == 500
    assert registrar.register(pair.image, pair.K, pair.points, max_points=500).used_points == 500


def test_checkpoint_of_another_architecture_is_a_clear_error(tmp_path):
    torch.manual_seed(0)
    baseline = CAI2P(get_config("compact", "M1"))
    path = save_checkpoint(tmp_path / "mixed.pt", baseline, get_config("compact", "M8"))  # weights != config
    with pytest.raises(CheckpointError, match="does not fit"):
        Registrar.from_checkpoint(path)
    good = save_checkpoint(tmp_path / "m1.pt", baseline, get_config("compact", "M1"))
    reg = Registrar.from_checkpoint(good)
    assert reg.cfg.caa.ice is False and reg.model.ice is None


def test_patch_overlap_for_pir(registrar, pair):
    res = registrar.register(pair.image, pair.K, pair.points)
    overlap = patch_overlap(registrar, pair.image, pair.K, pair.points, pair.depth, pair.cloud_to_image)
    assert overlap.shape[0] == 1008 and overlap.min() >= 0 and overlap.max() <= 1
    assert (overlap > 0).sum() > 500  # this pair overlaps almost fully
    assert res.patch_pairs.shape[1] == 2 and res.patch_pairs[:, 1].max() < overlap.shape[1]
    again = patch_overlap(registrar, pair.image, pair.K, pair.points, pair.depth, pair.cloud_to_image)
    np.testing.assert_array_equal(again, overlap)  # deterministic: the same patches each call
    shifted = pair.cloud_to_image.copy()
    shifted[0, 3] += 0.5  # a wrong pose overlaps much less
    moved = patch_overlap(registrar, pair.image, pair.K, pair.points, pair.depth, shifted)
    assert (moved > 0.3).sum() < 0.5 * (overlap > 0.3).sum()


def _bench_pair(room: str, pair_id: str):
    (record,) = [r for r in read_metadata(BENCH_PAIRS / "metadata" / f"{room}.pkl") if r["pair_id"] == pair_id]
    return load_pair(BENCH_PAIRS / "data", record)


@pytest.fixture(scope="module")
def shipped():
    return Registrar.from_checkpoint()


def test_early_verdict_on_unrelated_frames_is_a_failure_not_a_pose(shipped):
    """A kitchen image against an office corridor's cloud: no pose, the "no reliable pose" reason."""
    kitchen = _bench_pair("redkitchen", "redkitchen/seq-01/000600/000625-025f")
    corridor = _bench_pair("hololens", "hololens/seq-000/000100/000100-006f")
    res = shipped.register(kitchen.image, kitchen.K, corridor.points)
    assert not res.success and res.reason.startswith(NO_RELIABLE_POSE), res.reason
    assert np.array_equal(res.transform, np.eye(4)) and res.num_inliers == 0 and np.isnan(res.covariance).all()
    assert res.num_correspondences > 0  # the matcher did match: the verdict judged its matches


@pytest.mark.parametrize("solver", ["usac", "usac_magsac"])
def test_a_known_good_pair_registers_without_a_verdict(shipped, solver):
    """redkitchen 600 against the fragment of frames 625-649 (overlap 0.83): the RR criterion, RMSE < 10 cm."""
    pair = _bench_pair("redkitchen", "redkitchen/seq-01/000600/000625-025f")
    before, shipped.cfg.pnp.solver = shipped.cfg.pnp.solver, solver
    try:
        res = shipped.register(pair.image, pair.K, pair.points)
    finally:
        shipped.cfg.pnp.solver = before
    assert res.success and res.reason == "", res.reason
    assert res.num_inliers >= shipped.cfg.pnp.min_inliers
    assert registration_rmse(pair.points, pair.cloud_to_image, res.transform) < shipped.cfg.metric.rr_rmse


@pytest.mark.parametrize("factor", [2.0, 6.25])  # 1280x960, and 4000x3000 (12 MP)
def test_a_larger_image_of_the_same_view_gives_the_same_pose(shipped, factor):
    """The same frame upscaled with K to match: registered downscaled to data.max_image_size, the pose within
    5 cm / 1 degree of the 640x480 one, the matches in the large image's pixels."""
    import cv2

    from ca_i2p_core.metrics.registration import rotation_translation_errors

    pair = _bench_pair("redkitchen", "redkitchen/seq-01/000600/000625-025f")
    small = shipped.register(pair.image, pair.K, pair.points)
    h, w = pair.image.shape[:2]
    big = cv2.resize(pair.image, (round(w * factor), round(h * factor)), interpolation=cv2.INTER_CUBIC)
    K = pair.K.copy()
    K[0, 0], K[1, 1] = K[0, 0] * factor, K[1, 1] * factor
    K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * factor - 0.5, (K[1, 2] + 0.5) * factor - 0.5
    res = shipped.register(big, K, pair.points)
    assert small.success and res.success, res.reason
    rre, rte = rotation_translation_errors(small.transform, res.transform)
    assert rte < 0.05 and rre < 1.0, (rte, rre)
    assert res.pixels[:, 0].max() > w and res.pixels[:, 1].max() > h  # reported in the given image's pixels
    ratio = res.reprojection_error_px / small.reprojection_error_px  # the given image's pixels too
    assert 0.7 * factor < ratio < 1.3 * factor, ratio
