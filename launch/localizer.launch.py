"""Launch the CA-I2P localizer in a normal ROS 2 Jazzy install (launch / launch_ros are not on PyPI).

    ros2 launch ca_i2p_ros localizer.launch.py image:=/camera/color/image_raw \
        camera_info:=/camera/color/camera_info points:=/map/points cloud_mode:=map

Arguments override config/localizer.yaml (every parameter with its default). ``lifecycle:=true``
starts the managed node (configure loads the model, activate subscribes), to be driven by a lifecycle
manager or ``ros2 lifecycle set``; with ``autostart:=true`` the launch configures it and, once it is
inactive, activates it. The node has no bond: with nav2_lifecycle_manager set ``bond_timeout: 0.0`` for it.
The Fast DDS profile for large images is exported for this launch (set ``fastdds_profile:=''`` to keep the
environment's); the camera driver needs it too.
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
    if get("lifecycle").lower() != "true":
        return [Node(**common)]
    node = LifecycleNode(arguments=["--lifecycle"], **common)
    if get("autostart").lower() != "true":
        return [node]
    return [node, *_autostart(node)]


def _autostart(node) -> list:
    """configure now, activate once the node reached inactive (what nav2's lifecycle manager does, without a bond)."""
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.events import matches_action
    from launch_ros.event_handlers import OnStateTransition
    from launch_ros.events.lifecycle import ChangeState
    from lifecycle_msgs.msg import Transition

    def change(transition: int) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node), transition_id=transition))

    activate = OnStateTransition(
        target_lifecycle_node=node, goal_state="inactive", entities=[change(Transition.TRANSITION_ACTIVATE)]
    )
    return [RegisterEventHandler(activate), change(Transition.TRANSITION_CONFIGURE)]


def _profile(context):
    path = LaunchConfiguration("fastdds_profile").perform(context)
    return [SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE", path)] if path else []


def generate_launch_description():
    args = [
        DeclareLaunchArgument(
            "params_file",
            default_value=os.path.join(SHARE, "config", "localizer.yaml"),
            description="ROS parameters file (every parameter with its default: config/localizer.yaml)",
        ),
        DeclareLaunchArgument(
            "fastdds_profile",
            default_value=os.path.join(SHARE, "config", "fastdds_profile.xml"),
            description="Fast DDS profile exported for this launch (large images); '' keeps the environment's",
        ),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node"),
        DeclareLaunchArgument(
            "lifecycle", default_value="false", description="true: the managed node (configure, activate, ...)"
        ),
        DeclareLaunchArgument(
            "autostart",
            default_value="false",
            description="with lifecycle:=true: configure and activate it at launch (no lifecycle manager needed)",
        ),
        DeclareLaunchArgument("use_sim_time", default_value="false", description="true: follow /clock (bag replay)"),
        DeclareLaunchArgument("image", default_value="", description="remap of the image topic"),
        DeclareLaunchArgument("camera_info", default_value="", description="remap of the camera_info topic"),
        DeclareLaunchArgument("points", default_value="", description="remap of the point cloud topic"),
    ] + [
        DeclareLaunchArgument(name, default_value="", description=f"override of parameter {name}") for name in OVERRIDES
    ]
    return LaunchDescription(args + [OpaqueFunction(function=_profile), OpaqueFunction(function=_node)])
