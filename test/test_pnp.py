"""PnP-RANSAC (USAC with verdicts, OpenCV's presets), LM refinement and the pose covariance, on
correspondences from a real 7-Scenes frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import get_config
from ca_i2p_core.data.sevenscenes import SevenScenes
from ca_i2p_core.pose.pnp import NO_RELIABLE_POSE, SOLVERS, pose_covariance, reprojection_jacobian, solve_pnp


@pytest.fixture(scope="module")
def scene(sevenscenes_root):
    """Real geometry: frame 0's depth points in the world frame, seen by frame 0's camera."""
    frame = SevenScenes(sevenscenes_root, scene="redkitchen", sequence="seq-01", calibration="none").frame(0)
    cam_points = frame.points(8)
    world = geo.transform(frame.pose, cam_points)
    T = geo.invert(frame.pose)  # world (cloud) -> camera
    pixels, _ = geo.project(cam_points, frame.K)
    return world, pixels, frame.K, T


def _errors(T_est, T):
    return geo.rotation_angle_deg(T_est[:3, :3] @ T[:3, :3].T), float(np.linalg.norm(T_est[:3, 3] - T[:3, 3]))


def _with_outliers(scene, n=400, share=0.4, seed=0):
    world, pixels, K, T = scene
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(world), n, replace=False)
    pts, pix = world[idx], pixels[idx] + rng.normal(0, 0.5, (n, 2))
    outliers = rng.choice(n, int(share * n), replace=False)
    pix[outliers] = rng.uniform([0, 0], [640, 480], (len(outliers), 2))
    return pix, pts, outliers


@pytest.mark.parametrize("solver", SOLVERS)
def test_pnp_recovers_pose_with_outliers(scene, solver):
    world, pixels, K, T = scene
    pix, pts, outliers = _with_outliers(scene)  # 40 % outliers
    cfg = get_config("compact").pnp
    cfg.solver = solver
    res = solve_pnp(pix, pts, K, cfg)
    assert res.success and res.reason == ""
    rre, rte = _errors(res.transform, T)
    assert rre < 0.5 and rte < 0.02
    truth = np.ones(400, dtype=bool)
    truth[outliers] = False
    assert (res.inliers & truth).sum() > 0.95 * truth.sum() and (res.inliers & ~truth).sum() < 10
    assert res.num_inliers == int(res.inliers.sum())


@pytest.mark.parametrize("solver", SOLVERS)
def test_read_only_intrinsics_are_used_and_left_unchanged(scene, solver):
    """K from a ROS message is a read-only view; OpenCV's USAC overload refuses such a camera matrix."""
    world, pixels, K, T = scene
    pix, pts, _ = _with_outliers(scene)
    K_msg = np.array(K, dtype=np.float64)
    K_msg.setflags(write=False)
    cfg = get_config("compact").pnp
    cfg.solver = solver
    res = solve_pnp(pix, pts, K_msg, cfg)
    assert res.success and np.array_equal(K_msg, K)
    assert _errors(res.transform, T)[1] < 0.02


def test_refinement_does_not_hurt(scene):
    world, pixels, K, T = scene
    rng = np.random.default_rng(1)
    idx = rng.choice(len(world), 300, replace=False)
    pix = pixels[idx] + rng.normal(0, 1.0, (300, 2))
    cfg = get_config("compact").pnp
    errors = {}
    for refine in (False, True):
        cfg.usac_refine = refine
        errors[refine] = _errors(solve_pnp(pix, world[idx], K, cfg).transform, T)[1]
    assert errors[True] <= errors[False] + 1e-3


def test_scores_order_the_matches_and_the_cap_keeps_every_inlier(scene):
    """USAC sees the best-scored max_correspondences; inliers are then counted over all matches."""
    world, pixels, K, T = scene
    pix, pts, outliers = _with_outliers(scene, n=400, share=0.6, seed=5)
    scores = np.full(400, 0.95)
    scores[outliers] = 0.5  # the matcher is unsure of the wrong ones
    cfg = get_config("compact").pnp
    cfg.max_correspondences, cfg.usac_max_iterations = 120, 50  # only a few, mostly right, and little time
    res = solve_pnp(pix, pts, K, cfg, scores=scores)
    assert res.success and _errors(res.transform, T)[1] < 0.02
    assert res.num_inliers > 0.95 * (400 - len(outliers))  # found past the cap
    cfg.verdict_min_confident = 400 - len(outliers) + 1  # too few confident matches: early verdict
    res = solve_pnp(pix, pts, K, cfg, scores=scores)
    assert not res.success and res.reason.startswith(NO_RELIABLE_POSE) and "score 0.9 or more" in res.reason
    assert np.array_equal(res.transform, np.eye(4)) and res.num_inliers == 0


def test_matches_without_a_pose_get_the_verdict_not_a_pose(scene):
    world, pixels, K, _ = scene
    cfg = get_config("compact").pnp
    res = solve_pnp(pixels[: cfg.min_inliers - 1], world[: cfg.min_inliers - 1], K, cfg)
    assert not res.success and res.reason.startswith(NO_RELIABLE_POSE) and "fewer than the" in res.reason
    rng = np.random.default_rng(6)  # 300 confident but random matches
    res = solve_pnp(
        rng.uniform([0, 0], [640, 480], (300, 2)), world[rng.choice(len(world), 300)], K, cfg, scores=np.full(300, 0.95)
    )
    assert not res.success and res.reason.startswith(NO_RELIABLE_POSE) and "inliers" in res.reason
    assert np.array_equal(res.transform, np.eye(4)) and np.isnan(res.covariance).all()


def test_covariance_matches_the_spread_of_estimates(scene):
    """Sigma (x y z rx ry rz, left perturbation) predicts the scatter of poses over noise draws."""
    world, pixels, K, T = scene
    rng = np.random.default_rng(2)
    idx = rng.choice(len(world), 200, replace=False)
    cfg = get_config("compact").pnp
    deltas, covs = [], []
    for _ in range(40):
        res = solve_pnp(pixels[idx] + rng.normal(0, 2.0, (200, 2)), world[idx], K, cfg)
        R_d = res.transform[:3, :3] @ T[:3, :3].T
        omega = cv2.Rodrigues(R_d)[0].ravel()
        dt = res.transform[:3, 3] - R_d @ T[:3, 3]
        deltas.append(np.concatenate([dt, omega]))
        covs.append(res.covariance)
    empirical = np.cov(np.array(deltas).T)
    predicted = np.mean(covs, axis=0)
    assert np.allclose(predicted, predicted.T)
    assert np.all(np.linalg.eigvalsh(predicted) > 0)
    ratio = np.sqrt(np.diag(empirical) / np.diag(predicted))
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def test_covariance_grows_with_noise_and_jacobian_is_numerical(scene):
    world, pixels, K, T = scene
    idx = np.arange(0, len(world), max(1, len(world) // 150))
    pts = world[idx]
    rng = np.random.default_rng(3)
    small = pose_covariance(pixels[idx] + rng.normal(0, 0.5, (len(idx), 2)), pts, K, T)
    large = pose_covariance(pixels[idx] + rng.normal(0, 3.0, (len(idx), 2)), pts, K, T)
    assert np.trace(large[:3, :3]) > 10 * np.trace(small[:3, :3])
    cam = geo.transform(T, pts[:5])
    J = reprojection_jacobian(cam, K)
    eps = 1e-6
    for j in range(6):  # finite differences of the left perturbation
        delta = np.zeros(6)
        delta[j] = eps
        R_d = cv2.Rodrigues(delta[3:])[0]
        moved = cam @ R_d.T + delta[:3]
        diff = (geo.project(moved, K)[0] - geo.project(cam, K)[0]).reshape(-1) / eps
        np.testing.assert_allclose(J[:, j], diff, rtol=1e-3, atol=1e-2)


def test_too_few_or_degenerate_correspondences_fail_with_reason(scene):
    world, pixels, K, _ = scene
    cfg = get_config("compact").pnp
    res = solve_pnp(pixels[:3], world[:3], K, cfg)
    assert not res.success and res.reason.startswith(f"{NO_RELIABLE_POSE}: 3 matches")
    assert np.array_equal(res.transform, np.eye(4)) and np.isnan(res.covariance).all()
    rng = np.random.default_rng(4)
    junk = solve_pnp(rng.uniform(0, 640, (50, 2)), rng.normal(0, 1, (50, 3)) + [0, 0, 3], K, cfg)
    assert junk.num_inliers < 25
    cfg.usac_score = "lmeds"
    with pytest.raises(ValueError, match="pnp.usac_score"):
        solve_pnp(pixels[:10], world[:10], K, cfg)
    cfg.usac_score, cfg.solver = "msac", "ransac"
    with pytest.raises(ValueError, match="pnp.solver must be one of"):
        solve_pnp(pixels[:10], world[:10], K, cfg)


def test_a_pose_its_inliers_do_not_pin_is_no_reliable_pose(scene):
    """max_position_sigma_m: 60 matches with 2 px noise pin the camera when spread over the image, not when
    bunched in a 100 px patch (the wrong poses that passed the appearance floors were of that kind)."""
    world, pixels, K, T = scene
    rng = np.random.default_rng(3)
    cfg = get_config("compact").pnp
    cfg.min_inliers, cfg.max_position_sigma_m = 20, 0.015
    patch = np.flatnonzero((np.abs(pixels[:, 0] - 330) < 50) & (np.abs(pixels[:, 1] - 240) < 50))
    for idx, pinned in (
        (rng.choice(len(world), 60, replace=False), True),
        (rng.choice(patch, 60, replace=False), False),
    ):
        res = solve_pnp(pixels[idx] + rng.normal(0, 2.0, (60, 2)), world[idx], K, cfg)
        assert res.success == pinned, res.reason
    assert res.reason.startswith(f"{NO_RELIABLE_POSE}: the camera position's sigma is")
    assert "more than pnp.max_position_sigma_m 1.5 cm" in res.reason
    cfg.max_position_sigma_m = 0.0  # off: the loose pose is given as it is
    assert solve_pnp(pixels[idx] + rng.normal(0, 2.0, (60, 2)), world[idx], K, cfg).success
