"""ca_i2p_ros.inputs without DDS: the subscriptions a configuration makes, and messages as the library takes
them (rclpy's message classes, no node)."""

from __future__ import annotations

import numpy as np
import pytest

from ca_i2p_core.localization.frame import FrameError
from ca_i2p_core.localization.initial_pose import PARAMETERS
from ca_i2p_core.localization.params import LocalizerParams


def _topics(**params) -> dict:
    from ca_i2p_ros import inputs

    p = LocalizerParams(**({"odometry_prior": False, "tf_mode": "map_camera"} | params))
    return {what: (msg_type.__name__, topic, profile) for what, msg_type, topic, profile in inputs.topics(p, "/cam")}


def test_scan_mode_pairs_a_scan_per_image_with_the_input_qos():
    from ca_i2p_ros import qos

    got = _topics(cloud_mode="scan", input_qos="reliable")
    assert list(got) == ["image", "camera_info", "points", "/initialpose", "~/set_pose"]
    assert got["image"][:2] == ("Image", "image") and got["points"][:2] == ("PointCloud2", "points")
    assert got["points"][2] == qos.input_qos("reliable") and got["/initialpose"][2] == qos.INITIAL_POSE


def test_map_mode_takes_the_latched_map_and_compressed_images_by_image_transport_naming():
    from ca_i2p_ros import qos

    got = _topics(cloud_mode="map", image_transport="compressed")
    assert got["map"] == ("PointCloud2", "points", qos.MAP) and "points" not in got
    assert got["image"][:2] == ("CompressedImage", "/cam/compressed")


def test_tf_is_read_only_when_something_needs_it():
    assert "/tf" not in _topics()
    got = _topics(tf_mode="auto")
    assert got["/tf"][:2] == ("TFMessage", "/tf") and got["/tf_static"][:2] == ("TFMessage", "/tf_static")
    assert "/tf" in _topics(odometry_prior=True)


def test_a_huge_scan_is_refused_before_it_is_converted():
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from ca_i2p_ros import inputs

    cloud = PointCloud2(width=2_000_000, height=1)  # no data: converting it would fail differently
    synced = {
        "image": Image(),
        "camera_info": CameraInfo(width=4, height=4, k=[2.0, 0.0, 2.0, 0.0, 2.0, 2.0, 0.0, 0.0, 1.0]),
        "points": cloud,
    }
    with pytest.raises(FrameError, match="2000000 points, more than max_cloud_points = 1000000"):
        inputs.frame_of(synced | {"stamp_ns": 1}, LocalizerParams(max_cloud_points=1_000_000))


def test_the_parameters_pose_round_trips_through_its_message():
    from ca_i2p_ros import inputs

    p = LocalizerParams(initial_pose_x=1.5, initial_pose_y=-2.0, initial_pose_yaw=0.7, map_frame="site")
    given = inputs.given_pose(inputs.initial_pose_message(p), PARAMETERS)
    assert given.frame_id == "site" and given.source == PARAMETERS
    np.testing.assert_allclose(given.T[:3, 3], [1.5, -2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.arctan2(given.T[1, 0], given.T[0, 0]), 0.7, atol=1e-12)
    assert given.covariance[0, 0] == pytest.approx(p.initial_pose_position_sigma_m**2)
