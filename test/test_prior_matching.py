"""A prior pose in matching: the gate, the agreement check, the unchanged global path, bad input.

Real pair: redkitchen 600 against the fragment of frames 625-649 (bench pairs), the shipped checkpoint. Priors
are the ground truth perturbed by a seeded rigid motion; the covariance is in pose.prior's convention."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ca_i2p_core.cli.bench import BENCH_PAIRS
from ca_i2p_core.data import load_pair, read_metadata
from ca_i2p_core.geometry import make_pose, project, transform
from ca_i2p_core.matching.coarse import coarse_match
from ca_i2p_core.matching.fine import fine_match
from ca_i2p_core.metrics.registration import registration_rmse
from ca_i2p_core.pose.pnp import reprojection_jacobian, solve_pnp
from ca_i2p_core.pose.prior import mahalanobis, max_mahalanobis, pose_error, prior_gate
from ca_i2p_core.registrar import PRIOR_STAGE, STAGES, Registrar, RegistrationInputError
from ca_i2p_core.training.evaluation import patch_overlap

PAIR_ID = "redkitchen/seq-01/000600/000625-025f"


def _cov(sigma_m: float, sigma_deg: float) -> np.ndarray:
    return np.diag([sigma_m**2] * 3 + [np.radians(sigma_deg) ** 2] * 3)


def _perturbed(T: np.ndarray, metres: float, degrees: float, seed: int) -> np.ndarray:
    """[Exp(w) | t] @ T with |t| = metres and |w| = degrees in seeded random directions."""
    rng = np.random.default_rng(seed)
    t, w = rng.normal(size=3), rng.normal(size=3)
    D = make_pose(
        Rotation.from_rotvec(np.radians(degrees) * w / np.linalg.norm(w)).as_matrix(), metres * t / np.linalg.norm(t)
    )
    return D @ T


@pytest.fixture(scope="module")
def shipped():
    torch.set_num_threads(1)
    return Registrar.from_checkpoint()


@pytest.fixture(scope="module")
def pair():
    (record,) = [r for r in read_metadata(BENCH_PAIRS / "metadata" / "redkitchen.pkl") if r["pair_id"] == PAIR_ID]
    return load_pair(BENCH_PAIRS / "data", record)


@pytest.fixture(scope="module")
def overlap(shipped, pair):
    return patch_overlap(shipped, pair.image, pair.K, pair.points, pair.depth, pair.cloud_to_image)


def _gate(reg, pair, prior, cov):
    _, _, _, _, inputs, _ = reg.prepare(pair.image, pair.K, pair.points, {}, fit=True)
    return prior_gate(inputs, prior, cov, reg.cfg.prior), inputs["node_valid"].numpy()


@pytest.mark.parametrize(
    "metres, degrees, sigma_m, sigma_deg, keep, remove",
    [
        # measured on this pair: keep 1.000 / remove 0.825; over the 45 bench pairs keep 1.000, remove 0.797-0.861
        (0.05, 3.0, 0.05, 3.0, 0.99, 0.75),
        # the exact pose with a tiny covariance: the gate is the node's extent + base_px (keep 1.000 / remove 0.985)
        (0.0, 0.0, 1e-4, 1e-3, 0.99, 0.95),
    ],
)
def test_the_gate_keeps_the_true_patch_pairs_and_removes_most_wrong_ones(
    shipped, pair, overlap, metres, degrees, sigma_m, sigma_deg, keep, remove
):
    gate, valid = _gate(shipped, pair, _perturbed(pair.cloud_to_image, metres, degrees, 0), _cov(sigma_m, sigma_deg))
    true_pairs, wrong_pairs = (overlap > 0) & valid, (overlap == 0) & valid
    assert true_pairs.sum() > 1000
    assert (gate.allowed & true_pairs).sum() / true_pairs.sum() >= keep
    assert (~gate.allowed & wrong_pairs).sum() / wrong_pairs.sum() >= remove


def test_the_gate_widens_with_the_uncertainty_and_excludes_nodes_behind(shipped, pair):
    small, _ = _gate(shipped, pair, pair.cloud_to_image, _cov(0.01, 0.5))
    large, _ = _gate(shipped, pair, pair.cloud_to_image, _cov(0.10, 6.0))
    front = small.node_radius > 0
    assert front.any() and np.all(large.node_radius[front] > small.node_radius[front])
    assert small.allowed.sum() < large.allowed.sum()
    turned = make_pose(Rotation.from_euler("y", 180, degrees=True).as_matrix(), [0, 0, 0]) @ pair.cloud_to_image
    behind, _ = _gate(shipped, pair, turned, _cov(0.01, 0.5))
    assert not behind.allowed.any() and np.all(behind.node_radius[front] == -1)


def test_a_close_prior_registers_with_its_mode_and_reprojection_error(shipped, pair):
    prior = _perturbed(pair.cloud_to_image, 0.05, 3.0, 1)
    res = shipped.register(pair.image, pair.K, pair.points, prior=prior, prior_covariance=_cov(0.05, 3.0))
    assert res.success and res.reason == "" and res.mode == "prior", res.reason
    assert registration_rmse(pair.points, pair.cloud_to_image, res.transform) < shipped.cfg.metric.rr_rmse
    assert set(res.timings) == {*STAGES, PRIOR_STAGE}
    uv = project(transform(res.transform, res.points[res.inliers]), pair.K)[0]
    median = np.median(np.linalg.norm(uv - res.pixels[res.inliers], axis=1))
    assert res.reprojection_error_px == pytest.approx(median) and 0 < median < shipped.cfg.pnp.reprojection_error


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_prior_a_metre_off_with_a_small_covariance_fails_naming_the_prior(shipped, pair, seed):
    """No confident wrong pose (measured: 0 of 64 such runs over the 16 redkitchen bench pairs succeed)."""
    prior = _perturbed(pair.cloud_to_image, 1.0, 0.0, seed)
    res = shipped.register(pair.image, pair.K, pair.points, prior=prior, prior_covariance=_cov(0.05, 3.0))
    assert not res.success and "prior" in res.reason and res.mode == "prior", res.reason
    assert np.array_equal(res.transform, np.eye(4)) and np.isnan(res.reprojection_error_px)


def test_the_true_pose_against_a_confident_wrong_prior_is_a_disagreement(shipped, pair):
    """The Mahalanobis check alone: the true pose is far (30 cm, 10 degrees) from a prior claiming 1 cm."""
    prior = _perturbed(pair.cloud_to_image, 0.3, 10.0, 3)
    assert mahalanobis(pair.cloud_to_image, prior, _cov(0.01, 0.5), np.full((6, 6), np.nan)) > max_mahalanobis(
        shipped.cfg.prior
    )
    near = _perturbed(pair.cloud_to_image, 0.01, 0.5, 3)
    assert mahalanobis(pair.cloud_to_image, near, _cov(0.01, 0.5), np.zeros((6, 6))) < max_mahalanobis(
        shipped.cfg.prior
    )


def test_a_prior_that_sees_none_of_the_cloud_fails_before_the_network(shipped, pair):
    turned = make_pose(Rotation.from_euler("y", 180, degrees=True).as_matrix(), [0, 0, 0]) @ pair.cloud_to_image
    res = shipped.register(pair.image, pair.K, pair.points, prior=turned, prior_covariance=_cov(0.05, 3.0))
    assert not res.success and res.reason.startswith("prior: only 0 coarse pairs inside the gate"), res.reason
    assert "image_backbone" not in res.timings and PRIOR_STAGE in res.timings


def test_without_a_prior_the_result_is_the_global_pipeline_bit_for_bit(shipped, pair):
    """register() without a prior = the pipeline of the pieces as they ran before priors existed."""
    res = shipped.register(pair.image, pair.K, pair.points)
    assert res.success and res.mode == "global" and set(res.timings) == set(STAGES)
    K, _, _, _, inputs, _ = shipped.prepare(pair.image, pair.K, pair.points, {}, fit=True)
    with torch.inference_mode():
        out = shipped.model(inputs)
        pairs, scores = coarse_match(out["patch_feats"], out["node_feats"], inputs["node_valid"], shipped.cfg)
        matches = fine_match(out["image_fine"], out["point_fine"], inputs, pairs, scores, shipped.cfg.matching)
    pnp = solve_pnp(matches.pixels, matches.points, K, shipped.cfg.pnp, scores=matches.scores)
    np.testing.assert_array_equal(res.transform, pnp.transform)
    np.testing.assert_array_equal(res.pixels, matches.pixels)
    np.testing.assert_array_equal(res.points, matches.points)
    np.testing.assert_array_equal(res.patch_pairs, matches.patch_pairs)
    np.testing.assert_array_equal(res.inliers, pnp.inliers)
    again = shipped.register(pair.image, pair.K, pair.points, prior=None, prior_covariance=None)
    np.testing.assert_array_equal(again.transform, res.transform)


def test_the_covariance_convention_is_pnps_left_perturbation(pair):
    """delta = pose_error(T, prior) gives T = [Exp(delta[3:]) | delta[:3]] @ prior, and its first-order pixel
    shift is reprojection_jacobian's (the Jacobian pnp.pose_covariance is built from)."""
    delta = np.array([0.004, -0.003, 0.002, 0.002, -0.001, 0.003])
    D = make_pose(Rotation.from_rotvec(delta[3:]).as_matrix(), delta[:3])
    T = D @ pair.cloud_to_image
    np.testing.assert_allclose(pose_error(T, pair.cloud_to_image), delta, atol=1e-12)
    cam = transform(pair.cloud_to_image, pair.points[:50].astype(np.float64))
    shift = project(transform(T, pair.points[:50].astype(np.float64)), pair.K)[0] - project(cam, pair.K)[0]
    predicted = (reprojection_jacobian(cam, pair.K) @ delta).reshape(-1, 2)
    np.testing.assert_allclose(shift, predicted, atol=0.05 * np.abs(predicted).max())


_GOOD_COV = _cov(0.05, 3.0)


@pytest.mark.parametrize(
    "prior, cov, message",
    [
        ("gt", None, "prior_covariance: required with prior"),
        (None, _GOOD_COV, "prior: required with prior_covariance"),
        (np.eye(3), _GOOD_COV, "prior: expected a finite 4x4 rigid transform"),
        (np.full((4, 4), np.nan), _GOOD_COV, "prior: expected a finite 4x4"),
        (np.diag([2.0, 1, 1, 1]), _GOOD_COV, "prior: not orthonormal"),
        ([["a"] * 4] * 4, _GOOD_COV, "prior: expected a 4x4 float array"),
        ("gt", np.eye(5), "prior_covariance: expected a finite 6x6"),
        ("gt", np.full((6, 6), np.inf), "prior_covariance: expected a finite 6x6"),
        ("gt", _GOOD_COV + np.triu(np.full((6, 6), 1e-3), 1), "prior_covariance: not symmetric"),
        ("gt", -_GOOD_COV, "prior_covariance: not positive semi-definite"),
    ],
)
def test_bad_priors_raise_naming_the_argument(shipped, pair, prior, cov, message):
    prior = pair.cloud_to_image if isinstance(prior, str) else prior
    with pytest.raises(RegistrationInputError, match=message):
        shipped.register(pair.image, pair.K, pair.points, prior=prior, prior_covariance=cov)


def test_a_zero_covariance_is_a_valid_exact_prior(shipped, pair):
    res = shipped.register(
        pair.image, pair.K, pair.points, prior=pair.cloud_to_image, prior_covariance=np.zeros((6, 6))
    )
    assert res.mode == "prior" and (res.success or "prior" in res.reason)
