"""The node's ROS-free pieces: TF buffer, approximate-time sync, map crop, covariance, parameters."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import REPO
from scipy.spatial.transform import Rotation

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.covariance import camera_pose_covariance, offset_pose_covariance
from ca_i2p_core.localization.frame import Frame, FrameError, validate_frame
from ca_i2p_core.localization.map_crop import crop_map, frustum_mask
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError, interpolate

S = 1_000_000_000


def _pose(rotvec, t):
    return geo.make_pose(Rotation.from_rotvec(rotvec).as_matrix(), t)


# --- TF buffer ---------------------------------------------------------------------------------------
def test_tf_chain_and_inverse_through_common_parent():
    tf = TransformBuffer()
    T_base_cam = _pose([0.1, -0.2, 0.3], [0.2, 0.0, 0.5])
    T_odom_base = _pose([0, 0, 0.5], [1.0, 2.0, 0.0])
    T_base_lidar = _pose([0, 0, -0.4], [0.0, 0.1, 0.3])
    tf.set("base_link", "camera", 0, T_base_cam, static=True)
    tf.set("base_link", "lidar", 0, T_base_lidar, static=True)
    tf.set("odom", "base_link", 5 * S, T_odom_base)
    np.testing.assert_allclose(tf.lookup("odom", "camera", 5 * S), T_odom_base @ T_base_cam, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("camera", "odom", 5 * S), geo.invert(T_odom_base @ T_base_cam), atol=1e-12)
    np.testing.assert_allclose(tf.lookup("lidar", "camera", 0), geo.invert(T_base_lidar) @ T_base_cam, atol=1e-12)


def test_tf_interpolates_between_stamps_and_refuses_to_extrapolate():
    tf = TransformBuffer()
    T0, T1 = _pose([0, 0, 0], [0, 0, 0]), _pose([0, 0, np.pi / 2], [2.0, 0, 0])
    tf.set("odom", "base_link", 1 * S, T0)
    tf.set("odom", "base_link", 3 * S, T1)
    mid = tf.lookup("odom", "base_link", 2 * S)
    np.testing.assert_allclose(mid[:3, 3], [1.0, 0, 0], atol=1e-12)
    assert geo.rotation_angle_deg(mid[:3, :3]) == pytest.approx(45.0, abs=1e-9)
    with pytest.raises(TransformError, match="extrapolate into the future"):
        tf.lookup("odom", "base_link", 4 * S)
    with pytest.raises(TransformError, match="extrapolate into the past"):
        tf.lookup("odom", "base_link", S // 2)
    np.testing.assert_allclose(interpolate(T0, T1, 1.0), T1, atol=1e-12)


def test_tf_errors_name_the_frames():
    tf = TransformBuffer()
    with pytest.raises(TransformError, match="nothing received"):
        tf.lookup("map", "camera", 0)
    tf.set("a", "b", 0, np.eye(4), static=True)
    tf.set("c", "d", 0, np.eye(4), static=True)
    with pytest.raises(TransformError, match="not connected"):
        tf.lookup("a", "d", 0)
    with pytest.raises(TransformError, match="'zz' does not exist"):
        tf.lookup("a", "zz", 0)
    with pytest.raises(ValueError, match="not orthonormal"):
        tf.set("a", "e", 0, np.diag([2.0, 1, 1, 1]))


def test_tf_cache_forgets_old_samples():
    tf = TransformBuffer(cache_s=1.0)
    for k in range(30):
        tf.set("odom", "base", k * S // 10, _pose([0, 0, 0], [k, 0, 0]))
    with pytest.raises(TransformError, match="past"):
        tf.lookup("odom", "base", 5 * S // 10)
    assert tf.lookup("odom", "base", 25 * S // 10)[0, 3] == pytest.approx(25.0)


# --- approximate-time sync ------------------------------------------------------------------------------
def test_sync_pairs_exact_stamps_at_once():
    sync = ApproximateSync("image", ["info", "cloud"], slop_ns=S // 100)
    assert sync.add("image", 10, "img") == []
    assert sync.add("info", 10, "inf") == []
    [out] = sync.add("cloud", 10, "pc")
    assert out == {"image": "img", "info": "inf", "cloud": "pc", "stamp_ns": 10}


def test_sync_waits_for_the_closest_partner_within_slop():
    sync = ApproximateSync("image", ["cloud"], slop_ns=20)
    sync.add("cloud", 90, "early")
    assert sync.add("image", 100, "img") == []  # a closer cloud may still come
    [out] = sync.add("cloud", 101, "close")
    assert out["cloud"] == "close"
    sync.add("image", 200, "img2")
    assert sync.add("cloud", 300, "far") == []  # 100 ns away > slop: never paired
    assert sync.unsynced == 0


def test_sync_keeps_only_the_newest_frame_and_counts_the_rest():
    sync = ApproximateSync("image", ["info"], slop_ns=5)
    for k in range(4):
        sync.add("image", 100 * k, f"img{k}")
    [out] = sync.add("info", 300, "inf3")
    assert out["image"] == "img3"
    assert sync.unsynced == 3  # images 0..2 can never be used now
    assert sync.pending("image") == 0


def test_sync_queue_overflow_counts_unsynced_images():
    sync = ApproximateSync("image", ["info"], slop_ns=5, queue_size=3)
    for k in range(5):
        sync.add("image", 100 * k, k)
    assert sync.unsynced == 2 and sync.pending("image") == 3


def test_sync_in_order_mode_emits_every_image_that_has_partners():
    """Bag reading (newest_only=False): images in order, none superseded; an image whose partner topic has
    moved past its slop is dropped and counted by topic; flush() resolves the last ones."""
    sync = ApproximateSync("image", ["info"], slop_ns=5, newest_only=False)
    for k in range(4):
        assert sync.add("image", 100 * k, f"img{k}") == []
    assert [o["image"] for o in sync.add("info", 0, "inf0")] == ["img0"]
    assert sync.add("info", 98, "inf1") == []  # a closer info may still come for img1
    assert [o["image"] for o in sync.add("info", 300, "inf3")] == ["img1", "img3"]  # info moved past img2
    assert sync.missing == {"info": 1} and sync.unsynced == 1
    assert sync.add("image", 400, "img4") == []  # its info may still come
    assert sync.flush() == [] and sync.missing == {"info": 2}  # end of the bag: none within the slop


# --- map crop -------------------------------------------------------------------------------------------
def test_frustum_crop_keeps_what_the_camera_sees():
    rng = np.random.default_rng(0)
    points = rng.uniform(-10, 10, size=(200000, 3))
    K = geo.intrinsics(500, 500, 320, 240)
    T_cam_map = _pose([0, 0.3, 0], [0.5, 0, 1.0])
    mask = frustum_mask(points, T_cam_map, K, 640, 480, max_range=6.0, margin=0.0)
    cam = geo.transform(T_cam_map, points[mask])
    assert mask.sum() > 1000
    assert np.all(cam[:, 2] > 0) and np.all(cam[:, 2] <= 6.0)
    assert np.all(geo.visible(cam, K, 640, 480, max_depth=6.0))
    wider = frustum_mask(points, T_cam_map, K, 640, 480, max_range=6.0, margin=0.25)
    assert wider.sum() > mask.sum() and np.all(wider[mask])
    np.testing.assert_array_equal(crop_map(points, T_cam_map, K, 640, 480, 6.0, 0.0), points[mask])
    assert crop_map(points, None, K, 640, 480, 6.0, 0.0) is points  # no prior: the whole map


# --- covariance -----------------------------------------------------------------------------------------
def test_covariance_of_inverse_matches_sampling():
    rng = np.random.default_rng(1)
    T_cam_cloud = _pose([0.4, -1.2, 0.3], [0.3, -0.2, 2.0])
    A = rng.normal(size=(6, 6)) * 0.01
    cov = A @ A.T
    out = camera_pose_covariance(T_cam_cloud, cov, 1e-12, 1e-12)
    # Monte Carlo: perturb T_cam_cloud on the left, invert, express as position + left rotation perturbation
    deltas = rng.multivariate_normal(np.zeros(6), cov, size=20000)
    T_ref = geo.invert(T_cam_cloud)
    samples = []
    for d in deltas:
        T = geo.invert(geo.make_pose(Rotation.from_rotvec(d[3:]).as_matrix(), d[:3]) @ T_cam_cloud)
        samples.append(np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3] @ T_ref[:3, :3].T).as_rotvec()]))
    empirical = np.cov(np.array(samples).T)
    np.testing.assert_allclose(out, empirical, atol=3e-5)


def test_base_pose_covariance_matches_sampling():
    """A body 0.6 m from the camera: rotation uncertainty of the camera becomes position uncertainty."""
    rng = np.random.default_rng(2)
    T_cloud_cam = _pose([0.1, 0.5, -0.2], [1.0, 2.0, 0.5])
    t_cam_body = np.array([0.0, 0.2, -0.55])
    A = rng.normal(size=(6, 6)) * 0.01
    cov = A @ A.T
    out = offset_pose_covariance(cov, T_cloud_cam[:3, :3], t_cam_body)
    samples = []
    for d in rng.multivariate_normal(np.zeros(6), cov, size=20000):  # left perturbation in the cloud frame
        R = Rotation.from_rotvec(d[3:]).as_matrix() @ T_cloud_cam[:3, :3]
        p = T_cloud_cam[:3, 3] + d[:3]
        samples.append(np.concatenate([p + R @ t_cam_body, d[3:]]))
    np.testing.assert_allclose(out, np.cov(np.array(samples).T), atol=3e-5)
    assert out[0, 0] > cov[0, 0] or out[1, 1] > cov[1, 1]  # the lever arm adds position variance


def test_covariance_floors_never_zero_never_nan():
    T = _pose([0.1, 0.2, 0.3], [1, 2, 3])
    for bad in (None, np.full((6, 6), np.nan), np.zeros((6, 6)), np.zeros((3, 3))):
        out = camera_pose_covariance(T, bad, 1e-4, 2e-4)
        assert np.all(np.isfinite(out))
        np.testing.assert_allclose(np.diag(out), [1e-4] * 3 + [2e-4] * 3)


# --- frame validation and parameters ----------------------------------------------------------------
def test_validate_frame_names_the_problem():
    p = LocalizerParams()
    K = geo.intrinsics(500, 500, 320, 240)
    img = np.zeros((480, 640, 3), np.uint8)
    validate_frame(Frame(1, img, K, 640, 480, np.ones((10, 3))), p)
    with pytest.raises(FrameError, match="image is 640x480 but camera_info says 320x240"):
        validate_frame(Frame(1, img, K, 320, 240, np.ones((10, 3))), p)
    with pytest.raises(FrameError, match="no finite points"):
        validate_frame(Frame(1, img, K, 640, 480, np.zeros((0, 3))), p)
    with pytest.raises(FrameError, match="max_cloud_points"):
        validate_frame(Frame(1, img, K, 640, 480, np.ones((11, 3))), LocalizerParams(max_cloud_points=10))
    with pytest.raises(FrameError, match="intrinsics"):
        validate_frame(Frame(1, img, np.zeros((3, 3)), 640, 480, np.ones((10, 3))), p)


def test_yaml_lists_every_parameter_with_its_default():
    doc = yaml.safe_load((REPO / "config" / "localizer.yaml").read_text())
    params = doc["/**"]["ros__parameters"]
    nested = params.pop("initial_pose")  # a ROS params file nests initial_pose.x as initial_pose: {x: }
    params.update({f"initial_pose.{k}": v for k, v in nested.items()})
    assert params == LocalizerParams.defaults()


def test_bad_parameter_values_are_named():
    with pytest.raises(ValueError, match="tf_mode: 'odom' is not one of"):
        LocalizerParams(tf_mode="odom").validate()
    with pytest.raises(ValueError, match="sync_queue_size: must be >= 1 and <= 10000, got 0"):
        LocalizerParams(sync_queue_size=0).validate()
    with pytest.raises(ValueError, match="covariance_floor"):
        LocalizerParams(covariance_floor_position_m2=0.0).validate()


# --- initial pose, rectified images, parameter names -------------------------------------------------
def test_planar_initial_pose_of_a_bare_camera_looks_along_the_base_x_axis():
    from ca_i2p_core.localization.initial_pose import T_BODY_OPTICAL, camera_prior, planar_covariance, planar_pose

    T_map_base = planar_pose(1.0, 2.0, 0.5, np.pi / 2)  # facing the map's +y
    cov = planar_covariance(0.5, 0.2, 1e-4, 1e-4)
    T_map_cam, cov_cam = camera_prior(T_map_base, cov, T_BODY_OPTICAL)
    np.testing.assert_allclose(T_map_cam[:3, 2], [0, 1, 0], atol=1e-12)  # optical axis along +y
    np.testing.assert_allclose(T_map_cam[:3, 1], [0, 0, -1], atol=1e-12)  # image down is the map's down
    np.testing.assert_allclose(cov_cam, cov, atol=1e-12)  # no lever arm: the spread is the base's


def test_camera_prior_moves_the_spread_by_the_lever_arm():
    from ca_i2p_core.localization.initial_pose import camera_prior, planar_covariance, planar_pose

    T_base_cam = _pose([0, 0, 0], [1.0, 0.0, 0.0])  # camera 1 m ahead of the base
    cov = planar_covariance(0.1, 0.3, 1e-6, 1e-6)
    _, cov_cam = camera_prior(planar_pose(0, 0, 0, 0), cov, T_base_cam)
    # a yaw error of 0.3 rad swings the camera sideways (y) by 0.3 m at 1 m
    np.testing.assert_allclose(cov_cam[1, 1], 0.1**2 + 0.3**2, rtol=1e-9)
    np.testing.assert_allclose(cov_cam[0, 0], 0.1**2, rtol=1e-9)


def test_rectified_images_use_p_and_are_not_undistorted():
    from ca_i2p_core.localization.frame import camera_image
    from msg_tools.camera_info import CameraModel

    K = geo.intrinsics(500, 500, 320, 240)
    P = np.hstack([geo.intrinsics(480, 481, 318, 242), np.zeros((3, 1))])
    cam = CameraModel(K, 640, 480, "plumb_bob", np.array([0.1, -0.05, 0.0, 0.0, 0.0]), P=P)
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    image, K_used = camera_image(rgb, cam, rectified=True)
    assert image is rgb and np.array_equal(K_used, P[:, :3])
    undistorted, K_raw = camera_image(rgb, cam, rectified=False)
    assert np.array_equal(K_raw, K) and not np.array_equal(undistorted, rgb)


def test_parameters_use_their_ros_names():
    p = LocalizerParams.from_strings({"initial_pose.x": "1.5", "set_initial_pose": "true"})
    assert p.initial_pose_x == 1.5 and p.set_initial_pose
    assert p.replace_ros({"initial_pose.yaw": 0.25}).initial_pose_yaw == 0.25
    with pytest.raises(ValueError, match="unknown parameters \\['initial_pose_x'\\]"):
        LocalizerParams.from_ros({"initial_pose_x": 1.0})
    with pytest.raises(ValueError, match="initial_pose.sigma_xy: must be >= 0"):
        LocalizerParams.from_ros({"initial_pose.sigma_xy": -1.0})
    limits = LocalizerParams.constraints()
    assert limits["tf_mode"].startswith("one of ['auto'") and limits["sync_queue_size"] == ">= 1 and <= 10000"
    assert limits["tf_publish_rate"] == "> 0 and <= 10000"


@pytest.mark.parametrize(
    "values, message",
    [
        ({"prior_growth_m_s": float("inf")}, "prior_growth_m_s: must be >= 0 and <= 1000, got inf"),
        ({"prior_growth_m_s": 1e308}, "prior_growth_m_s: must be >= 0 and <= 1000"),
        ({"covariance_floor_position_m2": 1e308}, "covariance_floor_position_m2: must be > 0 and <= 1e\\+06"),
        ({"initial_pose.x": float("nan")}, "initial_pose.x: must be >= -1e\\+06 and <= 1e\\+06, got nan"),
        ({"initial_pose.sigma_yaw": 1.0e200}, "initial_pose.sigma_yaw: must be >= 0 and <= 100"),
        ({"min_inliers": "abc"}, "min_inliers: expected a int, got 'abc' \\(str\\)"),
        ({"min_inliers": 2.5}, "min_inliers: expected a int, got 2.5"),
    ],
)
def test_every_number_has_a_finite_range_and_types_are_checked(values, message):
    with pytest.raises(ValueError, match=message):
        LocalizerParams.from_ros(values)


def test_an_int_where_a_double_is_expected_is_that_double():
    p = LocalizerParams.from_ros({"initial_pose.x": 1, "prior_growth_m_s": 2})
    assert p.initial_pose_x == 1.0 and isinstance(p.initial_pose_x, float) and p.prior_growth_m_s == 2.0
    numbers = {n for n, v in LocalizerParams.defaults().items() if type(v) in (int, float)}
    assert set(LocalizerParams.ranges()) == numbers


def test_registration_covariance_inverts_the_published_one():
    from ca_i2p_core.localization.covariance import registration_covariance

    T_cam_cloud = _pose([0.3, -0.5, 1.1], [0.4, -1.0, 2.0])
    A = np.random.default_rng(3).normal(size=(6, 6))
    cov_cam = A @ A.T * 1e-2 + np.eye(6) * 1e-2  # well above the floors
    cov_cloud = camera_pose_covariance(T_cam_cloud, cov_cam, 1e-9, 1e-9)
    back = registration_covariance(geo.invert(T_cam_cloud), cov_cloud)
    np.testing.assert_allclose(back, cov_cam, rtol=1e-5, atol=1e-9)
