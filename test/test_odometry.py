"""The prior moved by odometry (localization/odometry.py) on real camera trajectories: exact odometry gives
the true pose, the covariance grows as the noise model says, the simulated drift has the size it is given, and a
fix is fused with the odometry's prediction by their covariances."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import DataConfig, PriorConfig
from ca_i2p_core.data.frames_layout import FramesSequence
from ca_i2p_core.localization.covariance import cloud_covariance, registration_covariance
from ca_i2p_core.localization.frame import Frame
from ca_i2p_core.localization.localizer_core import LocalizerCore
from ca_i2p_core.localization.odometry import OdometryNoise, drifting_odometry, fuse, motion, propagate
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.registrar import RegistrationResult

FRAMES = range(0, 60, 4)  # apt0: a person walking through an apartment, 0.05-0.3 m between these frames


@pytest.fixture(scope="module")
def trajectory(frames_root) -> list[np.ndarray]:
    seq = FramesSequence(frames_root, "bundlefusion-apt0", "seq-01", DataConfig())
    return [seq.pose(i) for i in FRAMES]  # T_map_cam


class _Registrar:
    """LocalizerCore's prior needs only the registrar's point budget; ``register`` returns a set pose (a stand-in
    for a registration with a known error: what is tested is what the tracker does with it)."""

    def __init__(self, T_cam_cloud: np.ndarray | None = None, sources: dict | None = None):
        self.T_cam_cloud, self.sources = T_cam_cloud, sources or {}
        self.cfg = type("Cfg", (), {"prior": PriorConfig()})()

    def point_budget(self, max_points=None) -> int:
        return 8000

    def register(self, *args, **kwargs) -> RegistrationResult:
        pnp = np.diag([1e-5] * 3 + [1e-6] * 3)  # PnP's own: millimetres, as it says for real fixes
        return RegistrationResult(
            success=True,
            reason="",
            transform=self.T_cam_cloud,
            num_inliers=200,
            covariance=pnp,
            inliers_by_source=self.sources,
        )


def test_exact_odometry_moves_the_last_fix_onto_the_true_pose(trajectory):
    odometry = drifting_odometry(trajectory, 0.0, 0.0)
    assert np.allclose(odometry[0], np.eye(4))  # the odometry frame starts where the camera did
    for i, j in [(0, 1), (0, 7), (3, 14)]:
        T, _ = propagate(trajectory[i], np.eye(6) * 1e-4, odometry[i], odometry[j], OdometryNoise())
        np.testing.assert_allclose(T, trajectory[j], atol=1e-9)
    # the tracker's prior for the next image is that pose, marked as moved by odometry
    core = LocalizerCore(_Registrar(), LocalizerParams(cloud_mode="map"))
    core.prior, core.prior_source, core.prior_covariance = geo.invert(trajectory[2]), "last_pose", np.eye(6) * 1e-4
    core.prior_odometry = odometry[2]
    frame = Frame(1, np.zeros((4, 4, 3), np.uint8), np.eye(3), 4, 4, odometry=odometry[9])
    prior, cov, source = core._prior(frame, "")
    assert source == "odometry" and cov.shape == (6, 6)
    np.testing.assert_allclose(geo.invert(prior), trajectory[9], atol=1e-9)
    frame.odometry = None  # no odometry at this stamp: the last pose as it is, grown by time
    assert core._prior(frame, "")[2] == "last_pose"


def test_the_covariance_grows_as_the_noise_model_says(trajectory):
    odometry = drifting_odometry(trajectory, 0.0, 0.0)
    noise = OdometryNoise(alpha1=0.1, alpha2=0.02, alpha3=0.05, alpha4=0.01)
    d, a = motion(odometry[0], odometry[10])
    assert d > 0.3 and a > 0.1  # the camera really moved and turned
    _, cov = propagate(trajectory[0], np.zeros((6, 6)), odometry[0], odometry[10], noise)
    np.testing.assert_allclose(np.diag(cov), [0.05 * d**2 + 0.01 * a**2] * 3 + [0.1 * a**2 + 0.02 * d**2] * 3)
    # a rotation spread at the fix swings the moved position on the lever arm of the motion
    fix = np.diag([0.0, 0.0, 0.0, 0.0, 0.0, 1e-2])  # yaw about the map's z only
    _, swung = propagate(trajectory[0], fix, odometry[0], odometry[10], OdometryNoise(0, 0, 0, 0))
    lever = trajectory[10][:3, 3] - trajectory[0][:3, 3]
    np.testing.assert_allclose(swung[0, 0], 1e-2 * lever[1] ** 2, rtol=1e-9)
    np.testing.assert_allclose(swung[1, 1], 1e-2 * lever[0] ** 2, rtol=1e-9)


def test_simulated_drift_has_the_size_it_is_given(trajectory):
    steps = [
        float(np.linalg.norm((geo.invert(a) @ b)[:3, 3])) for a, b in zip(trajectory[:-1], trajectory[1:], strict=True)
    ]
    truth = geo.invert(trajectory[0]) @ trajectory[-1]
    ends = [drifting_odometry(trajectory, 2.0, 0.0, seed)[-1] for seed in range(200)]
    errors = np.array([e[:3, 3] - truth[:3, 3] for e in ends])
    expected = 0.02 * np.sqrt(np.sum(np.square(steps)))  # per axis: the steps' errors add up
    assert 0.7 * expected < errors.std(axis=0).mean() < 1.3 * expected
    assert not np.allclose(
        drifting_odometry(trajectory, 2.0, 1.0, 0)[-1], drifting_odometry(trajectory, 2.0, 1.0, 1)[-1]
    )
    with pytest.raises(ValueError, match="odometry drift: expected finite values >= 0"):
        drifting_odometry(trajectory, -1.0, 0.0)


def test_tracking_scores_the_pose_held_between_fixes(trajectory):
    from ca_i2p_core.localization.scoring import Result, Truth, format_summary, score, tracking

    stamps = [int(i * 0.5e9) for i in range(len(trajectory))]  # 2 Hz
    truth = {s: Truth(T, np.zeros((0, 3)), "map") for s, T in zip(stamps, trajectory, strict=True)}
    fixes = {stamps[i]: Result(stamps[i], trajectory[i]) for i in (2, 3, 9)}
    exact = dict(zip(stamps, drifting_odometry(trajectory, 0.0, 0.0), strict=True))
    with_odometry = tracking(fixes, truth, exact)
    n = len(stamps)
    assert with_odometry["fixes_within_pct"] == pytest.approx(100 * 3 / n)
    assert with_odometry["held_within_pct"] == pytest.approx(100 * (n - 2) / n)  # all but the two before a fix
    assert with_odometry["time_to_first_fix_s"] == 1.0 and with_odometry["longest_without_fix_s"] == 3.0
    held_still = tracking(fixes, truth, None)["held_within_pct"]
    assert held_still < with_odometry["held_within_pct"]  # the camera walked away from its last fix
    assert tracking({}, truth)["time_to_first_fix_s"] is None
    summary = score(fixes, truth, n, n - 3) | {"tracking": with_odometry}
    assert [i for i, f in enumerate(summary["frames"]) if f["pose"]] == [2, 3, 9]
    assert not any(f["wrong"] for f in summary["frames"]) and summary["frames"][2]["RTE"] == pytest.approx(0.0)
    assert "pose held within 0.1 m" in format_summary(summary, "t") and "first fix after 1.0 s" in format_summary(
        summary, "t"
    )


def _shifted(T: np.ndarray, metres: float, degrees: float) -> np.ndarray:
    """T_map_cam moved along the map's x and turned about its z."""
    turn = Rotation.from_euler("z", degrees, degrees=True).as_matrix()
    return geo.make_pose(turn @ T[:3, :3], T[:3, 3] + [metres, 0.0, 0.0])


def test_a_fix_is_fused_with_the_prediction_by_their_covariances(trajectory):
    pred, fix = trajectory[5], _shifted(trajectory[5], 0.1, 2.0)
    tight, loose = np.eye(6) * 1e-4, np.eye(6) * 1e-2
    T, cov = fuse(pred, tight, fix, tight)  # equal trust: halfway, and the spread halves
    np.testing.assert_allclose(T[:3, 3], pred[:3, 3] + [0.05, 0.0, 0.0], atol=1e-12)
    assert geo.rotation_angle_deg(T[:3, :3] @ pred[:3, :3].T) == pytest.approx(1.0)
    np.testing.assert_allclose(cov, tight / 2, atol=1e-15)
    near_pred, _ = fuse(pred, tight, fix, loose)  # a fix 10x less sure moves the prediction by 1/101 of the way
    np.testing.assert_allclose(near_pred[:3, 3] - pred[:3, 3], [0.1 / 101, 0.0, 0.0], atol=1e-12)
    near_fix, _ = fuse(pred, loose, fix, tight)
    np.testing.assert_allclose(near_fix[:3, 3] - fix[:3, 3], [-0.1 / 101, 0.0, 0.0], atol=1e-12)
    # the registrar's convention and the map frame's convert both ways
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    np.testing.assert_allclose(cloud_covariance(pred, registration_covariance(pred, A @ A.T)), A @ A.T, atol=1e-12)


def _published_after_one_step(trajectory, fix: np.ndarray, sources: dict | None = None, **params):
    """The pose the tracker publishes for a registration ``fix`` one step after a fix at the true pose, with exact
    odometry and the noise model of a 2 % / 1 deg-per-m odometry."""
    odometry = drifting_odometry(trajectory, 0.0, 0.0)
    alphas = {"odom_alpha1": 0.0, "odom_alpha2": 3e-4, "odom_alpha3": 4e-4, "odom_alpha4": 0.0}
    core = LocalizerCore(_Registrar(geo.invert(fix), sources), LocalizerParams(cloud_mode="scan", **alphas, **params))
    core.prior, core.prior_source, core.prior_covariance = geo.invert(trajectory[8]), "last_pose", np.eye(6) * 1e-4
    core.prior_odometry, core.state = odometry[8], "tracking"
    frame = Frame(10**9, np.zeros((4, 4, 3), np.uint8), np.eye(3), 4, 4, np.ones((10, 3)), odometry=odometry[9])
    out = core.process(frame)
    assert out.success and out.prior == "odometry", out.reason
    return out, core


def test_a_fix_off_the_odometry_is_published_fused(trajectory):
    """A registration 8 cm / 2 deg off the true pose passes the gate (a fix's error is taken to be at least what
    such fixes measure), and the published pose is it fused with the (here exact) prediction: nearer the
    prediction than the fix, nearer the fix when it came with a site's keyframe matches (3 cm, not CA-I2P's
    8 cm), and the fix itself with odometry_fusion off."""
    fix = _shifted(trajectory[9], 0.08, 2.0)
    ca_i2p, core = _published_after_one_step(trajectory, fix)
    keyframes, _ = _published_after_one_step(trajectory, fix, {"ca_i2p": 0, "appearance": 200})
    raw, _ = _published_after_one_step(trajectory, fix, odometry_fusion=False)
    off = {
        k: np.linalg.norm(o.T_cloud_cam[:3, 3] - trajectory[9][:3, 3])
        for k, o in [("ca_i2p", ca_i2p), ("keyframes", keyframes)]
    }
    assert 0.0 < off["ca_i2p"] < off["keyframes"] < 0.04, off
    np.testing.assert_allclose(raw.T_cloud_cam, fix, atol=1e-9)
    assert np.all(np.diag(keyframes.covariance)[:3] < 0.03**2)  # fused: surer than the fix alone
    np.testing.assert_allclose(geo.invert(core.prior), ca_i2p.T_cloud_cam)  # the next prior starts from it


def test_with_odometry_the_first_fix_is_fused_with_the_initial_pose(trajectory):
    """An operator's initial pose starts the filter: the first fix (8 cm off) is fused with it, and its published
    covariance is at least a CA-I2P fix's (8 cm), not PnP's millimetres, so the next priors are not overconfident.
    Without odometry the fix is published as it is."""
    fix = _shifted(trajectory[9], 0.08, 2.0)
    odometry = drifting_odometry(trajectory, 0.0, 0.0)
    outs = []
    for odom in (odometry[9], None):
        core = LocalizerCore(_Registrar(geo.invert(fix)), LocalizerParams(cloud_mode="scan"))
        core.set_initial_pose(trajectory[9], "", np.diag([0.05**2] * 3 + [np.radians(3) ** 2] * 3))
        image = np.zeros((4, 4, 3), np.uint8)
        outs.append(core.process(Frame(10**9, image, np.eye(3), 4, 4, np.ones((10, 3)), odometry=odom)))
    filtered, raw = outs
    assert filtered.success and filtered.prior == "initialpose", filtered.reason
    off = np.linalg.norm(filtered.T_cloud_cam[:3, 3] - trajectory[9][:3, 3])
    assert 0.01 < off < 0.06, off  # between the initial pose (5 cm sigma) and the fix (8 cm)
    assert np.all(np.diag(filtered.covariance)[:3] > 0.02**2)  # PnP said 3 mm
    np.testing.assert_allclose(raw.T_cloud_cam, fix, atol=1e-9)
    assert np.all(np.diag(raw.covariance)[:3] < 0.011**2)  # PnP's, at the 1 cm floor


def test_the_replay_tells_the_node_its_simulated_odometry_noise(trajectory):
    """``--odometry gt-drift:P:D`` sets odom_alpha* to that drift's own noise: one step's simulated error has the
    spread the noise model then predicts for it."""
    from ca_i2p.replay_source import OdometrySpec

    spec = OdometrySpec(drift_pct=3.0, drift_deg_per_m=2.0)
    alphas = {k: float(v) for k, v in spec.noise_parameters().items()}
    noise = OdometryNoise(*(alphas[f"odom_alpha{i}"] for i in range(1, 5)))
    pair = [trajectory[0], trajectory[3]]
    d, a = motion(*pair)
    ends = [drifting_odometry(pair, spec.drift_pct, spec.drift_deg_per_m, seed)[1] for seed in range(400)]
    step = geo.invert(pair[0]) @ pair[1]
    offsets = np.array([e[:3, 3] - step[:3, 3] for e in ends])  # odometry frame = the first camera's
    predicted = np.sqrt(np.diag(noise.growth(d, a)))
    assert offsets.std(axis=0) == pytest.approx([predicted[0]] * 3, rel=0.15)
    turns = [np.radians(geo.rotation_angle_deg(e[:3, :3] @ step[:3, :3].T)) for e in ends]
    # a 3-axis Gaussian rotation of sigma s per axis has a mean angle of 2 s sqrt(2 / pi)
    assert np.mean(turns) == pytest.approx(2 * predicted[3] * np.sqrt(2 / np.pi), rel=0.15)
    assert LocalizerParams.from_strings(spec.noise_parameters()).odom_alpha3 == pytest.approx(0.03**2)
