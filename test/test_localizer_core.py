"""The localizer's state machine (ca_i2p_core.localization.localizer_core) on the real map sample bag with the
shipped checkpoint, without ROS: tracking, lost, the global fallback after failures, reset, and the
generation check that discards a frame registered across a reset."""

from __future__ import annotations

import numpy as np
import pytest
from _dds import BAGS, shipped_checkpoint

from ca_i2p.bag_samples import SampleSync
from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.frame import Frame
from ca_i2p_core.localization.localizer_core import LOST, NOT_INITIALIZED, TRACKING, LocalizerCore
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.registrar import Registrar


@pytest.fixture(scope="module")
def samples():
    return list(SampleSync(BAGS / "redkitchen_map"))


@pytest.fixture(scope="module")
def registrar():
    return Registrar.from_checkpoint(shipped_checkpoint())


def _frame(s, image=None) -> Frame:
    return Frame(
        s.stamp_ns, s.image if image is None else image, s.K, s.camera.width, s.camera.height, None, s.cloud_frame
    )


def _core(registrar, samples, **params) -> LocalizerCore:
    core = LocalizerCore(registrar, LocalizerParams(cloud_mode="map", **params))
    core.set_map(np.asarray(samples[0].points, dtype=np.float64), samples[0].cloud_frame)
    return core


def _unrelated(s) -> np.ndarray:
    """A frame that matches nothing: the image mirrored and its rows reversed (same texture, no geometry)."""
    return np.ascontiguousarray(s.image[::-1, ::-1])


def _first_good(core, samples):
    for s in samples:
        out = core.process(_frame(s))
        if out.success:
            return s, out
    pytest.fail("no frame of the map bag localized with the shipped checkpoint")


def test_tracking_then_lost_then_tracking_again(registrar, samples):
    core = _core(registrar, samples)
    assert core.state == NOT_INITIALIZED and core.prior is None
    s, out = _first_good(core, samples)
    assert out.state == core.state == TRACKING and out.prior == "none"  # the first pose needs no prior
    assert np.linalg.norm(out.T_cloud_cam[:3, 3] - s.T_cloud_cam[:3, 3]) < 0.15
    assert core.prior_source == "last_pose"
    lost = core.process(_frame(s, _unrelated(s)))
    assert not lost.success and lost.state == core.state == LOST and core.failures == 1
    assert lost.prior == "last_pose"  # the map was cropped around the last pose
    again = core.process(_frame(s))
    assert again.success and again.state == TRACKING and core.failures == 0


def test_global_fallback_after_failures(registrar, samples):
    core = _core(registrar, samples, map_global_after_failures=2)
    s, _ = _first_good(core, samples)
    priors = [core.process(_frame(s, _unrelated(s))).prior for _ in range(3)]
    assert priors == ["last_pose", "last_pose", "none"]  # third failure in a row: the whole map
    assert core.process(_frame(s)).success and core.prior_source == "last_pose"


def test_reset_forgets_the_prior_and_discards_a_frame_in_flight(registrar, samples):
    core = _core(registrar, samples)
    s, _ = _first_good(core, samples)

    class ResetDuringRegistration:
        """The real registrar; a reset arrives (as from ~/reset on the executor) while it runs."""

        cfg = registrar.cfg

        def point_budget(self, max_points=None):
            return registrar.point_budget(max_points)

        def register(self, *args, **kwargs):
            core.reset()
            return registrar.register(*args, **kwargs)

    core.registrar = ResetDuringRegistration()
    out = core.process(_frame(s))
    assert not out.success and "reset" in out.reason and out.T_cloud_cam is None
    assert core.state == NOT_INITIALIZED and core.prior is None and core.prior_source == "none"
    core.registrar = registrar
    assert core.process(_frame(s)).success and core.state == TRACKING


def test_initial_pose_replaces_the_prior(registrar, samples):
    core = _core(registrar, samples)
    s = samples[1]
    core.set_initial_pose(s.T_cloud_cam, s.cloud_frame)
    assert core.prior_source == "initialpose"
    np.testing.assert_allclose(core.prior, geo.invert(s.T_cloud_cam), atol=1e-9)
    out = core.process(_frame(s))
    assert out.prior == "initialpose" and out.success


def test_a_pose_no_camera_could_reach_is_not_published(registrar, samples):
    """Two real views of the map a few tens of cm apart, the second stamped 1 ms after the first: the
    registration is right, but no camera moves that fast, so it is refused and the state is lost
    (the plausibility gate); with the true time between them it is published. Global matching:
    with the prior in matching, the gate around the last pose already refuses such a view."""
    core = _core(registrar, samples, prior_matching=False)
    first, _ = _first_good(core, samples)
    later = next(s for s in samples if np.linalg.norm(s.T_cloud_cam[:3, 3] - first.T_cloud_cam[:3, 3]) > 0.3)
    hurried = Frame(
        first.stamp_ns + 1_000_000,
        later.image,
        later.K,
        later.camera.width,
        later.camera.height,
        None,
        later.cloud_frame,
    )
    out = core.process(hurried)
    assert not out.success and out.kind == "gate" and "pose jumped" in out.reason, out.reason
    assert core.state == LOST and out.T_cloud_cam is None
    core.reset()
    _first_good(core, [first])
    assert core.process(_frame(later)).success  # its own stamp: plausible


# --- tracking: the prior in matching ---------------------------------------------------------------------
def test_tracking_matches_with_the_prior_and_each_pose_is_right(registrar, samples):
    core = _core(registrar, samples)
    s, first = _first_good(core, samples)
    assert first.mode == "global"  # nothing known yet
    for t in samples[samples.index(s) + 1 :]:
        out = core.process(_frame(t))
        assert out.success and out.mode == "prior" and out.prior == "last_pose", out.reason
        assert np.linalg.norm(out.T_cloud_cam[:3, 3] - t.T_cloud_cam[:3, 3]) < 0.25


def test_a_prior_1m_off_fails_clearly_then_global_registration_recovers(registrar, samples):
    """An initial pose 1 m off with a 5 cm spread gives a failure naming the prior, never a pose; after
    map_global_after_failures failures the prior is dropped and the frame localizes globally."""
    core = _core(registrar, samples, map_global_after_failures=2)
    s = samples[0]
    wrong = s.T_cloud_cam.copy()
    wrong[:3, 3] += [1.0, 0.0, 0.0]
    core.set_initial_pose(wrong, s.cloud_frame, np.diag([0.05**2] * 3 + [np.deg2rad(3) ** 2] * 3))
    for _ in range(2):
        out = core.process(_frame(s))
        assert not out.success and out.mode == "prior" and "prior" in out.reason, out.reason
    out = core.process(_frame(s))
    assert out.mode == "global" and out.prior == "none"
    assert out.success and np.linalg.norm(out.T_cloud_cam[:3, 3] - s.T_cloud_cam[:3, 3]) < 0.15, out.reason


@pytest.mark.parametrize(
    "change, reason",
    [
        (lambda T, C: (T, C - np.diag([0.0] * 5 + [1.0])), "initial pose covariance: not positive semi-definite"),
        (lambda T, C: (T, C + np.triu(np.full((6, 6), 1e-3), 1)), "initial pose covariance: not symmetric"),
        (lambda T, C: (T, np.full((6, 6), np.nan)), "initial pose covariance: expected a finite 6x6 matrix"),
        (lambda T, C: (T + np.diag([0.0, 0.0, 0.0, np.nan]), C), "initial pose"),
        (lambda T, C: (geo.make_pose(T[:3, :3], T[:3, 3] + [1000.0, 0, 0]), C), "m outside the map"),
    ],
    ids=["not_psd", "asymmetric", "nan_covariance", "nan_pose", "1km_away"],
)
def test_a_bad_initial_pose_is_refused_and_localization_goes_on(registrar, samples, change, reason):
    core = _core(registrar, samples)
    s = samples[0]
    T, cov = change(s.T_cloud_cam.copy(), np.diag([0.05**2] * 3 + [np.deg2rad(3) ** 2] * 3))
    with pytest.raises(ValueError, match=reason):
        core.set_initial_pose(T, s.cloud_frame, cov)
    assert core.prior is None
    out = core.process(_frame(s))
    assert out.success, out.reason


def test_a_prior_that_crops_nothing_is_dropped_after_the_failures_it_causes(registrar, samples):
    """A prior 1 km away set before the map came (so not refused): every frame fails on the empty crop, as
    bad input; after map_global_after_failures of them the node searches globally and localizes."""
    core = LocalizerCore(registrar, LocalizerParams(cloud_mode="map", map_global_after_failures=2))
    s = samples[0]
    core.set_initial_pose(geo.make_pose(s.T_cloud_cam[:3, :3], s.T_cloud_cam[:3, 3] + [1000.0, 0, 0]), s.cloud_frame)
    core.set_map(np.asarray(s.points, dtype=np.float64), s.cloud_frame)
    for _ in range(2):
        out = core.process(_frame(s))
        assert not out.success and out.bad_input and "no map point lies in the camera frustum" in out.reason
    out = core.process(_frame(s))
    assert out.success and out.prior == "none", out.reason


def test_without_prior_matching_every_frame_matches_globally(registrar, samples):
    core = _core(registrar, samples, prior_matching=False)
    modes = [core.process(_frame(t)).mode for t in samples]
    assert modes == ["global"] * len(samples)
