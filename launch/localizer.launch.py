"""Launch the CA-I2P localizer in a normal ROS 2 Jazzy install (launch / launch_ros are not on PyPI).

    ros2 launch ca_i2p_ros localizer.launch.py image:=/camera/color/image_raw \
        camera_info:=/camera/color/camera_info points:=/map/points cloud_mode:=map

Arguments override config/localizer.yaml (every parameter with its default). ``lifecycle:=true``
starts the managed node (configure loads the model, activate subscribes), to be driven by a lifecycle
manager or ``ros2 lifecycle set``. The Fast DDS profile for large images is exported for this launch
(set ``fastdds_profile:=''`` to keep the environment's); the camera driver needs it too.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

SHARE = get_package_share_directory("ca_i2p_ros")
OVERRIDES = (
    "cloud_mode",
    "tf_mode",
    "checkpoint",
    "device",
    "image_transport",
    "input_qos",
    "map_frame",
    "base_frame",
    "odom_frame",
    "map_path",
)  # string parameters only: a launch argument is text (set others in params_file)


def _node(context):
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params = [get("params_file"), {"use_sim_time": get("use_sim_time").lower() == "true"}]
    params.append({name: get(name) for name in OVERRIDES if get(name)})
    remaps = [(name, get(name)) for name in ("image", "camera_info", "points") if get(name)]
    common = dict(
        package="ca_i2p_ros",
        executable="ca_i2p_localizer",
        name="ca_i2p_localizer",
        namespace=get("namespace"),
        parameters=params,
        remappings=remaps,
        output="screen",
    )
    if get("lifecycle").lower() == "true":
        return [LifecycleNode(arguments=["--lifecycle"], **common)]
    return [Node(**common)]


def _profile(context):
    path = LaunchConfiguration("fastdds_profile").perform(context)
    return [SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", path)] if path else []


def generate_launch_description():
    args = [
        DeclareLaunchArgument("params_file", default_value=os.path.join(SHARE, "config", "localizer.yaml")),
        DeclareLaunchArgument("fastdds_profile", default_value=os.path.join(SHARE, "config", "fastdds_profile.xml")),
        DeclareLaunchArgument("namespace", default_value=""),
        DeclareLaunchArgument("lifecycle", default_value="false"),
        DeclareLaunchArgument("use_sim_time", default_value="false"),
        DeclareLaunchArgument("image", default_value="", description="remap of the image topic"),
        DeclareLaunchArgument("camera_info", default_value="", description="remap of the camera_info topic"),
        DeclareLaunchArgument("points", default_value="", description="remap of the point cloud topic"),
    ] + [
        DeclareLaunchArgument(name, default_value="", description=f"override of parameter {name}") for name in OVERRIDES
    ]
    return LaunchDescription(args + [OpaqueFunction(function=_profile), OpaqueFunction(function=_node)])
