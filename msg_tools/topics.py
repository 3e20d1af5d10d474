"""Topic names, message types and frame ids of the bags ``ca-i2p bag convert`` writes (and the node reads)."""

from __future__ import annotations

IMAGE_TOPIC = "/camera/color/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
DEPTH_TOPIC = "/camera/depth/image_raw"  # 16UC1 millimetres aligned with the colour image
CLOUD_TOPIC = "/cloud/points"  # --mode pairs: each image's own fragment, same stamp
MAP_TOPIC = "/map/points"  # --mode map: one map, reliable + transient-local
GT_TOPIC = "/ground_truth/pose"  # camera optical frame in the cloud's frame
TF_TOPIC = "/tf"  # replay --odometry: odom -> the camera at each image stamp

CAMERA_FRAME = "camera_color_optical_frame"
MAP_FRAME = "map"
WORLD_FRAME = "world"  # on-the-fly fragments: the dataset's world frame
FRAGMENT_FRAME = "fragment"  # fragments of a pairs metadata file: their own frame

TOPIC_TYPES = {
    IMAGE_TOPIC: "sensor_msgs/msg/Image",
    INFO_TOPIC: "sensor_msgs/msg/CameraInfo",
    DEPTH_TOPIC: "sensor_msgs/msg/Image",
    CLOUD_TOPIC: "sensor_msgs/msg/PointCloud2",
    MAP_TOPIC: "sensor_msgs/msg/PointCloud2",
    GT_TOPIC: "geometry_msgs/msg/PoseStamped",
}
