"""The localizer's inputs: the topics it subscribes to (``topics``), and their messages as the library takes
them: a synchronized image, camera_info and (scan mode) point cloud as a Frame, an image of either
transport as RGB, an initial pose as a GivenPose, and the initial_pose.* parameters as the message an
operator would send. Conversions raise ValueError (MessageError, FrameError) naming what is wrong."""

from __future__ import annotations

from typing import Any

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2

from ca_i2p_core.localization import tf_policy
from ca_i2p_core.localization.frame import Frame, FrameError, camera_image
from ca_i2p_core.localization.initial_pose import GivenPose, parameter_pose
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_ros import qos
from msg_tools import camera_info as mt_camera
from msg_tools import images as mt_images
from msg_tools import pointcloud as mt_cloud
from msg_tools import poses as mt_poses

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # no ROS install and `make venv` could not generate it
    TFMessage = None


def topics(p: LocalizerParams, image_topic: str) -> list[tuple[str, Any, str, QoSProfile]]:
    """The subscriptions of a configuration, as (what, message type, topic, QoS): the image (raw, or
    image_transport's compressed one under ``image_topic``, 'image' resolved), its camera_info, 'points'
    (a scan per image, or the latched map), the initial pose topics, and /tf and /tf_static when something
    reads TF (tf_policy.tf_readers) and tf2_msgs exists."""
    sensor = qos.input_qos(p.input_qos)
    if p.image_transport == "compressed":
        image: tuple[Any, str] = (CompressedImage, image_topic + "/compressed")  # image_transport's naming
    else:
        image = (Image, "image")
    scan = p.cloud_mode == "scan"
    found = [
        ("image", *image, sensor),
        ("camera_info", CameraInfo, "camera_info", sensor),
        ("points" if scan else "map", PointCloud2, "points", sensor if scan else qos.MAP),
        ("/initialpose", PoseWithCovarianceStamped, "initialpose", qos.INITIAL_POSE),
        # robot_localization's set_pose topic: the same as /initialpose, under the node's name
        ("~/set_pose", PoseWithCovarianceStamped, "~/set_pose", qos.INITIAL_POSE),
    ]
    if tf_policy.tf_readers(p) and TFMessage is not None:
        found += [("/tf", TFMessage, "/tf", qos.TF), ("/tf_static", TFMessage, "/tf_static", qos.TF_STATIC)]
    return found


def rgb_of(image_msg: Any) -> np.ndarray:
    """An Image or a CompressedImage (image_transport compressed) as (H, W, 3) uint8 RGB."""
    if isinstance(image_msg, CompressedImage):
        array, encoding = mt_images.compressed_to_numpy(image_msg)
        return mt_images.to_rgb(array, encoding)
    return mt_images.image_to_rgb(image_msg)


def frame_of(synced: dict[str, Any], p: LocalizerParams) -> Frame:
    """The frame of one synchronized set (``ApproximateSync``'s: image, camera_info, points in scan mode,
    stamp_ns), its image undistorted unless ``rectified``; its odometry is left for TF to fill in."""
    image_msg, info_msg = synced["image"], synced["camera_info"]
    cam = mt_camera.camera_info_to_model(info_msg)
    points, cloud_frame = None, ""
    if "points" in synced:
        cloud_msg = synced["points"]
        n = int(cloud_msg.width) * int(cloud_msg.height)
        if n > p.max_cloud_points:  # refuse before converting a huge buffer
            raise FrameError(f"point cloud has {n} points, more than max_cloud_points = {p.max_cloud_points}")
        points, cloud_frame = mt_cloud.cloud_to_numpy(cloud_msg).points, str(cloud_msg.header.frame_id)
    image, K = camera_image(rgb_of(image_msg), cam, p.rectified)
    camera_frame = str(image_msg.header.frame_id)
    return Frame(synced["stamp_ns"], image, K, cam.width, cam.height, points, cloud_frame, camera_frame)


def given_pose(msg: PoseWithCovarianceStamped, source: str) -> GivenPose:
    """An /initialpose or ~/set_pose message (or the parameters' pose as one) from ``source``."""
    return GivenPose(mt_poses.pose_to_matrix(msg), mt_poses.covariance_of(msg), str(msg.header.frame_id), source)


def initial_pose_message(p: LocalizerParams) -> PoseWithCovarianceStamped:
    """The initial_pose.* parameters as the /initialpose an operator would send (stamp 0: latest TF)."""
    return mt_poses.pose_with_covariance_stamped(*parameter_pose(p), p.map_frame, 0, flavor="rclpy")
