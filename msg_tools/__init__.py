"""numpy <-> ROS 2 messages, dataset -> rosbag2 MCAP bags, bag reading and writing.

Imports without rclpy: messages are built as rosbags' Jazzy dataclasses by default (``flavor="rclpy"``
builds rclpy's classes), and every reader accepts either flavour by field name. See
docs/architecture.md ("msg_tools") for the API and the bag layout. It needs nothing of the localizer:
what pairs messages by stamp and scores a replay is the application package ``ca_i2p``.
"""

from msg_tools.bag_reader import BagMessage, BagReader, TopicInfo
from msg_tools.bag_writer import BagWriter, qos
from msg_tools.camera_info import CameraModel, camera_info_to_model, make_camera_info
from msg_tools.errors import BagDamagedError, BagError, BagTruncatedError, MessageError, MissingTopicError
from msg_tools.images import compressed_to_numpy, image_to_numpy, image_to_rgb, numpy_to_compressed, numpy_to_image
from msg_tools.pointcloud import Cloud, cloud_to_numpy, cloud_to_points, numpy_to_cloud
from msg_tools.poses import (
    covariance_of,
    matrix_to_pose,
    pose_stamped,
    pose_to_matrix,
    pose_with_covariance_stamped,
    transform_stamped,
)

__all__ = [
    "BagMessage",
    "BagReader",
    "TopicInfo",
    "BagWriter",
    "qos",
    "CameraModel",
    "camera_info_to_model",
    "make_camera_info",
    "BagDamagedError",
    "BagError",
    "BagTruncatedError",
    "MessageError",
    "MissingTopicError",
    "compressed_to_numpy",
    "image_to_numpy",
    "image_to_rgb",
    "numpy_to_compressed",
    "numpy_to_image",
    "Cloud",
    "cloud_to_numpy",
    "cloud_to_points",
    "numpy_to_cloud",
    "covariance_of",
    "matrix_to_pose",
    "pose_stamped",
    "pose_to_matrix",
    "pose_with_covariance_stamped",
    "transform_stamped",
]
