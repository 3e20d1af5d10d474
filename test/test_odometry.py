"""The prior moved by odometry (localization/odometry.py) on real camera trajectories: exact odometry gives
the true pose, the covariance grows as the noise model says, the simulated drift has the size it is given."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import DataConfig
from ca_i2p_core.data.frames_layout import FramesSequence
from ca_i2p_core.localization.frame import Frame
from ca_i2p_core.localization.localizer_core import LocalizerCore
from ca_i2p_core.localization.odometry import OdometryNoise, drifting_odometry, motion, propagate
from ca_i2p_core.localization.params import LocalizerParams

FRAMES = range(0, 60, 4)  # apt0: a person walking through an apartment, 0.05-0.3 m between these frames


@pytest.fixture(scope="module")
def trajectory(frames_root) -> list[np.ndarray]:
    seq = FramesSequence(frames_root, "bundlefusion-apt0", "seq-01", DataConfig())
    return [seq.pose(i) for i in FRAMES]  # T_map_cam


class _Registrar:
    """LocalizerCore's prior needs only the registrar's point budget (no registration runs here)."""

    def point_budget(self, max_points=None) -> int:
        return 8000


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
    assert "pose held within 0.1 m" in format_summary(summary, "t") and "first fix after 1.0 s" in format_summary(
        summary, "t"
    )
