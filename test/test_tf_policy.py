"""tf_policy without ROS: what goes on /tf per tf_mode, the base's pose, the odometry lookup and a scan pose
moved into map_frame, on a TransformBuffer filled as /tf and /tf_static would fill it."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization import tf_policy
from ca_i2p_core.localization.localizer_core import Outcome
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError

CAMERA = "camera_color_optical_frame"
STAMP = 5_000_000_000


def _pose(euler_deg, t) -> np.ndarray:
    return geo.make_pose(Rotation.from_euler("xyz", euler_deg, degrees=True).as_matrix(), t)


T_BASE_CAM = _pose([-90, 0, -90], [0.1, 0.0, 0.5])
T_ODOM_BASE = _pose([0, 0, 30], [1.0, -2.0, 0.0])
T_MAP_CAM = _pose([10, -20, 95], [3.0, 4.0, 1.2])


def _params(**kw) -> LocalizerParams:
    return LocalizerParams(tf_timeout_s=0.0, **kw)  # a missing transform fails at once


def _robot_tf() -> TransformBuffer:
    """odom -> base_link (dynamic, around STAMP) -> the camera (static)."""
    tf = TransformBuffer()
    tf.set("base_link", CAMERA, 0, T_BASE_CAM, static=True)
    for stamp in (STAMP - 10**9, STAMP + 10**9):
        tf.set("odom", "base_link", stamp, T_ODOM_BASE)
    return tf


@pytest.mark.parametrize(
    "tree, mode",
    [
        ({}, "map_camera"),  # a bare camera: it is its own root
        ({"base_link": "odom", CAMERA: "base_link"}, "map_odom"),
        ({CAMERA: "base_link"}, "map_base"),
        ({CAMERA: "camera_link"}, "map_root"),  # a driver's camera_link above the optical frame
    ],
)
def test_auto_mode_follows_the_root_of_the_cameras_tree(tree, mode):
    tf = TransformBuffer()
    for child, parent in tree.items():
        tf.set(parent, child, 0, np.eye(4), static=True)
    assert tf_policy.resolve_mode(_params(), tf, CAMERA) == mode
    assert tf_policy.resolve_mode(_params(tf_mode="map_base"), tf, CAMERA) == "map_base"  # an explicit mode stays


def test_map_camera_publishes_the_camera_pose_itself():
    T, child = tf_policy.map_transform(_params(), TransformBuffer(), "map_camera", T_MAP_CAM, ("map", CAMERA), STAMP)
    assert child == CAMERA and T is T_MAP_CAM


@pytest.mark.parametrize("mode, child", [("map_base", "base_link"), ("map_odom", "odom")])
def test_map_base_and_map_odom_compose_back_to_the_camera_pose(mode, child):
    T, got_child = tf_policy.map_transform(_params(), _robot_tf(), mode, T_MAP_CAM, ("map", CAMERA), STAMP)
    assert got_child == child
    below = T_BASE_CAM if mode == "map_base" else T_ODOM_BASE @ T_BASE_CAM
    np.testing.assert_allclose(T @ below, T_MAP_CAM, atol=1e-9)


def test_map_root_publishes_to_the_root_or_nothing_when_that_is_the_map():
    T_link_cam = _pose([-90, 0, -90], [0.0, 0.02, 0.0])
    tf = TransformBuffer()
    tf.set("camera_link", CAMERA, 0, T_link_cam, static=True)
    T, child = tf_policy.map_transform(_params(), tf, "map_root", T_MAP_CAM, ("map", CAMERA), STAMP)
    assert child == "camera_link"
    np.testing.assert_allclose(T @ T_link_cam, T_MAP_CAM, atol=1e-9)
    tf.set("map", "camera_link", 0, np.eye(4), static=True)  # someone else already puts the camera under map
    assert tf_policy.map_transform(_params(), tf, "map_root", T_MAP_CAM, ("map", CAMERA), STAMP) is None


def test_a_missing_transform_raises_instead_of_publishing_a_guess():
    tf = _robot_tf()
    with pytest.raises(TransformError, match="extrapolate"):  # odom -> base only spans STAMP +- 1 s
        tf_policy.map_transform(_params(), tf, "map_odom", T_MAP_CAM, ("map", CAMERA), STAMP + 5 * 10**9)
    with pytest.raises(TransformError, match="does not exist"):
        tf_policy.map_transform(_params(), TransformBuffer(), "map_base", T_MAP_CAM, ("map", CAMERA), STAMP)


def test_the_lookup_waits_for_a_transform_that_arrives_after_the_image():
    tf = TransformBuffer()
    setter = threading.Timer(0.1, lambda: tf.set("base_link", CAMERA, STAMP, T_BASE_CAM))
    setter.start()
    start = time.monotonic()
    T = tf_policy.lookup_waiting(tf, "base_link", CAMERA, STAMP, timeout_s=5.0)
    assert time.monotonic() - start < 4.0
    np.testing.assert_allclose(T, T_BASE_CAM)
    with pytest.raises(TransformError):
        tf_policy.lookup_waiting(tf, "odom", CAMERA, STAMP, timeout_s=0.05)


def test_base_pose_moves_pose_and_covariance_to_the_base_and_is_none_without_a_base():
    cov = np.diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    assert tf_policy.base_pose(_params(), TransformBuffer(), T_MAP_CAM, cov, CAMERA, STAMP) is None
    T_map_base, cov_base = tf_policy.base_pose(_params(), _robot_tf(), T_MAP_CAM, cov, CAMERA, STAMP)
    np.testing.assert_allclose(T_map_base @ T_BASE_CAM, T_MAP_CAM, atol=1e-9)
    np.testing.assert_allclose(cov_base, cov_base.T, atol=1e-12)
    np.testing.assert_allclose(cov_base[3:, 3:], cov[3:, 3:], atol=1e-12)  # a lever arm moves position only
    assert cov_base[0, 0] + cov_base[1, 1] + cov_base[2, 2] > np.trace(cov[:3, :3])


def test_odometry_is_looked_up_only_when_asked_for_and_on_tf():
    tf = _robot_tf()
    T_odom_cam = tf_policy.odometry(_params(odometry_prior=True), tf, CAMERA, STAMP)
    np.testing.assert_allclose(T_odom_cam, T_ODOM_BASE @ T_BASE_CAM, atol=1e-9)
    assert tf_policy.odometry(_params(odometry_prior=False), tf, CAMERA, STAMP) is None
    assert tf_policy.odometry(_params(odometry_prior=True), TransformBuffer(), CAMERA, STAMP) is None
    assert tf_policy.odometry(_params(odometry_prior=True), tf, CAMERA, STAMP + 5 * 10**9) is None  # no extrapolation


def _localized(cloud_frame: str = "world") -> Outcome:
    cov = np.diag([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    return Outcome(STAMP, True, T_cloud_cam=T_MAP_CAM, covariance=cov, cloud_frame=cloud_frame)


def test_a_scan_pose_is_moved_into_map_frame_or_refused():
    p = _params(cloud_mode="scan", map_frame="site")
    tf = TransformBuffer()
    missing = tf_policy.into_map_frame(p, tf, _localized())
    assert not missing.success and missing.T_cloud_cam is None and missing.kind == "tf"
    assert "map_frame 'site': no transform from the scan's frame 'world'" in missing.reason
    T_site_world = _pose([0, 0, 90], [10.0, -3.0, 0.5])
    tf.set("site", "world", 0, T_site_world, static=True)
    moved = tf_policy.into_map_frame(p, tf, _localized())
    assert moved.success and moved.cloud_frame == "site"
    np.testing.assert_allclose(moved.T_cloud_cam, T_site_world @ T_MAP_CAM, atol=1e-9)
    R = T_site_world[:3, :3]
    np.testing.assert_allclose(moved.covariance[:3, :3], R @ _localized().covariance[:3, :3] @ R.T, atol=1e-12)


@pytest.mark.parametrize(
    "params, cloud_frame",
    [({"cloud_mode": "map"}, "world"), ({"cloud_mode": "scan", "map_frame": ""}, "world"), ({}, "site")],
)
def test_poses_already_in_the_published_frame_are_left_alone(params, cloud_frame):
    out = _localized(cloud_frame)
    p = _params(**({"cloud_mode": "scan", "map_frame": "site"} | params))
    assert tf_policy.into_map_frame(p, TransformBuffer(), out) is out


def test_tf_readers_name_what_needs_tf():
    assert tf_policy.tf_readers(_params(tf_mode="map_camera", odometry_prior=False)) == []
    assert tf_policy.tf_readers(_params(tf_mode="auto", odometry_prior=False)) == ["tf_mode auto"]
    got = tf_policy.tf_readers(_params(tf_mode="none", odometry_prior=True, cloud_mode="scan", map_frame="site"))
    assert got == ["odometry_prior", "map_frame in scan mode"]


def test_the_camera_frame_is_the_parameter_then_the_image_header():
    assert tf_policy.camera_frame_of(_params(camera_frame="cam"), "header_frame") == "cam"
    assert tf_policy.camera_frame_of(_params(), "header_frame") == "header_frame"
    assert tf_policy.camera_frame_of(_params(), "") == "camera_optical_frame"
