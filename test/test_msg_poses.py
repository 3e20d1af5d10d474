"""Pose / PoseStamped / PoseWithCovarianceStamped / TransformStamped and CameraInfo <-> numpy."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from msg_tools.camera_info import CameraModel, camera_info_to_model, make_camera_info
from msg_tools.errors import MessageError
from msg_tools.poses import (
    covariance_of,
    matrix_to_pose,
    pose_stamped,
    pose_to_matrix,
    pose_with_covariance_stamped,
    stamp_of,
    transform_stamped,
)
from msg_tools.typestore import TYPESTORE, make, serialize

FLAVORS = ("rosbags", "rclpy")


def random_pose(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return geo.make_pose(geo.quat_to_matrix(q), rng.uniform(-3, 3, 3))


@pytest.mark.parametrize("flavor", FLAVORS)
def test_pose_messages_round_trip(flavor):
    for seed in range(20):
        T = random_pose(seed)
        for msg in (
            matrix_to_pose(T, flavor),
            pose_stamped(T, "map", 5, flavor),
            transform_stamped(T, "map", "camera", 5, flavor),
        ):
            np.testing.assert_allclose(pose_to_matrix(msg), T, atol=1e-12)
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T
    msg = pose_with_covariance_stamped(T, cov, "map", 1_700_000_000_123_456_789, flavor)
    np.testing.assert_allclose(pose_to_matrix(msg), T, atol=1e-12)
    np.testing.assert_array_equal(covariance_of(msg), cov)
    assert stamp_of(msg) == 1_700_000_000_123_456_789
    # the covariance is row-major: element (0, 1) is index 1, (1, 0) index 6
    flat = np.asarray(msg.pose.covariance)
    assert flat[1] == cov[0, 1] and flat[6] == cov[1, 0] and flat[35] == cov[5, 5]


def test_rclpy_pose_cdr_reads_back_with_rosbags():
    T = random_pose(3)
    msg = transform_stamped(T, "map", "cam", 77, flavor="rclpy")
    back = TYPESTORE.deserialize_cdr(serialize(msg), "geometry_msgs/msg/TransformStamped")
    np.testing.assert_allclose(pose_to_matrix(back), T, atol=1e-12)
    assert back.child_frame_id == "cam" and stamp_of(back) == 77


def test_unnormalised_quaternion_is_normalised_and_zero_is_an_error():
    msg = pose_stamped(np.eye(4), "map", 0)
    msg.pose.orientation.w, msg.pose.orientation.z = 2.0, 2.0  # 90 degrees about z, norm 2.83
    R = pose_to_matrix(msg)[:3, :3]
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    msg.pose.orientation.w = msg.pose.orientation.z = 0.0
    with pytest.raises(MessageError, match="PoseStamped.*zero"):
        pose_to_matrix(msg)
    with pytest.raises(MessageError, match="not orthonormal"):
        pose_stamped(np.diag([1.0, 2.0, 1.0, 1.0]), "map", 0)
    with pytest.raises(MessageError, match="6x6"):
        pose_with_covariance_stamped(np.eye(4), np.eye(3), "map", 0)
    with pytest.raises(MessageError, match="not a pose"):
        pose_to_matrix(
            make("std_msgs/msg/Header", stamp=make("builtin_interfaces/msg/Time", sec=0, nanosec=0), frame_id="")
        )


@pytest.mark.parametrize("flavor", FLAVORS)
def test_camera_info_round_trip(flavor):
    K = geo.intrinsics(525.0, 526.0, 319.5, 239.5)
    cam = CameraModel(K, 640, 480, "rational_polynomial", np.arange(8) * 0.01, frame_id="cam")
    msg = make_camera_info(cam, 99, flavor)
    back = camera_info_to_model(msg)
    np.testing.assert_array_equal(back.K, K)
    np.testing.assert_array_equal(back.D, cam.D)
    np.testing.assert_array_equal(back.P, np.hstack([K, np.zeros((3, 1))]))
    assert (back.width, back.height, back.distortion_model, back.frame_id) == (640, 480, "rational_polynomial", "cam")
    assert back.distorted
    plain = camera_info_to_model(make_camera_info(CameraModel(K, 640, 480), 0, flavor))
    assert plain.distortion_model == "plumb_bob" and not plain.distorted and plain.D.shape == (5,)


def test_bad_camera_info():
    msg = make_camera_info(CameraModel(geo.intrinsics(500, 500, 320, 240), 640, 480, frame_id="cam"))
    msg.k = np.zeros(9)
    with pytest.raises(MessageError, match="K is all zeros.*uncalibrated"):
        camera_info_to_model(msg)
    msg = make_camera_info(CameraModel(geo.intrinsics(500, 500, 320, 240), 640, 480, frame_id="cam"))
    msg.d = np.zeros(3)
    with pytest.raises(MessageError, match="plumb_bob' takes 5 coefficients, got 3"):
        camera_info_to_model(msg)
    with pytest.raises(MessageError, match="width x height"):
        make_camera_info(CameraModel(geo.intrinsics(500, 500, 320, 240), 0, 480))
    # distortions OpenCV cannot undo, or would undo into garbage
    for model, d, message in [
        ("foo", [0.1, 0.2], "distortion model 'foo' with non-zero coefficients"),
        ("plumb_bob", [0.1, np.nan, 0, 0, 0], "expected finite values"),
        ("equidistant", [1e6, 0, 0, 0], "within \\+-1000"),
    ]:
        msg = make_camera_info(CameraModel(geo.intrinsics(500, 500, 320, 240), 640, 480, frame_id="cam"))
        msg.distortion_model, msg.d = model, np.array(d, dtype=np.float64)
        with pytest.raises(MessageError, match=message):
            camera_info_to_model(msg)
    msg.distortion_model, msg.d = "foo", np.zeros(2)  # all-zero D: no distortion, whatever the name
    assert not camera_info_to_model(msg).distorted
