"""The localizer's outputs: the publishers it makes at configure and the messages it builds for them (pose,
pose with covariance, the base's pose, odometry, path, /tf with the republished map -> odom, the debug image,
~/status and /diagnostics).

Results go through lifecycle publishers on a managed node (published only while it is active); ~/status and
/diagnostics are plain publishers, so an inactive node still reports its state.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image
from std_msgs.msg import Header, String

from ca_i2p_core.localization import tf_policy
from ca_i2p_core.localization.localizer_core import Outcome
from ca_i2p_core.localization.node_diagnostics import Level
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError
from ca_i2p_core.units import NS_PER_S
from ca_i2p_ros import qos
from ca_i2p_ros.inputs import TFMessage, rgb_of
from msg_tools import images as mt_images
from msg_tools import poses as mt_poses

Warn = Callable[[str, str], None]  # the node's throttled warning: (key, text)


class Outputs:
    """The publishers of one configuration; ``destroy`` withdraws them at cleanup. Transforms come from
    ``tf``, with the parameters of configure (those about frames and TF are read-only); what cannot be
    published (a transform missing from TF) goes to ``warn``."""

    def __init__(self, node: Node, p: LocalizerParams, tf: TransformBuffer, warn: Warn):
        self._node, self._p, self._tf, self._warn = node, p, tf, warn
        output = self._output
        self._pubs = {
            "pose": output(PoseStamped, "~/pose", qos.POSE),
            "pose_cov": output(PoseWithCovarianceStamped, "~/pose_with_covariance", qos.POSE_WITH_COVARIANCE),
            # the robot's pose, as amcl_pose (needs base -> camera on /tf_static or /tf)
            "base_pose_cov": output(PoseWithCovarianceStamped, "~/base_pose_with_covariance", qos.POSE_WITH_COVARIANCE),
            "status": node.create_publisher(String, "~/status", qos.STATUS),
            "diagnostics": node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS),
        }
        if p.publish_odometry:
            self._pubs["odometry"] = output(Odometry, "~/odometry", qos.POSE)
        if p.publish_path:
            self._pubs["path"] = output(Path, "~/path", qos.POSE_WITH_COVARIANCE)
        if p.publish_debug_matches:
            self._pubs["debug"] = output(Image, "~/debug/matches", qos.DEBUG_IMAGE)
        if TFMessage is not None and p.tf_mode != "none":
            self._pubs["tf"] = output(TFMessage, "/tf", qos.TF)
        self._path: deque[PoseStamped] = deque(maxlen=p.path_max_poses)
        self._map_odom: tuple[np.ndarray, str, str] | None = None  # (T_map_odom, map, odom) to republish
        self._lock = threading.Lock()  # _map_odom: set by the frame worker, republished by a timer

    def _output(self, msg_type: Any, topic: str, profile: QoSProfile) -> Publisher:
        """A publisher of results (poses, TF, debug): a managed one on a lifecycle node."""
        if isinstance(self._node, LifecycleNode):
            return self._node.create_lifecycle_publisher(msg_type, topic, profile)
        return self._node.create_publisher(msg_type, topic, profile)

    @property
    def tf(self) -> bool:
        """Whether this configuration publishes /tf."""
        return "tf" in self._pubs

    def localized(self, pose: tuple[np.ndarray, np.ndarray], frames: tuple[str, str], stamp_ns: int) -> None:
        """A localized frame's camera ``pose`` (T_map_cam, covariance) on every output that takes it: ~/pose,
        ~/pose_with_covariance, the base's pose, ~/odometry, ~/path, /tf; ``frames``: (map, camera frame)."""
        (T, cov), map_frame = pose, frames[0]
        self._pubs["pose"].publish(mt_poses.pose_stamped(T, map_frame, stamp_ns, flavor="rclpy"))
        self._pubs["pose_cov"].publish(
            mt_poses.pose_with_covariance_stamped(T, cov, map_frame, stamp_ns, flavor="rclpy")
        )
        self._base_pose(pose, frames, stamp_ns)
        if "odometry" in self._pubs:
            self._pubs["odometry"].publish(mt_poses.odometry(T, cov, *frames, stamp_ns, flavor="rclpy"))
        if "path" in self._pubs:
            self._path.append(mt_poses.pose_stamped(T, map_frame, stamp_ns, flavor="rclpy"))
            self._pubs["path"].publish(Path(header=self._path[-1].header, poses=list(self._path)))
        if self.tf:
            self._transform(T, frames, stamp_ns)

    def _base_pose(self, pose: tuple[np.ndarray, np.ndarray], frames: tuple[str, str], stamp_ns: int) -> None:
        """base_frame's pose in the map, as amcl_pose, once base -> camera is known (quietly none for a bare
        camera, where there is no base)."""
        try:
            base = tf_policy.base_pose(self._p, self._tf, *pose, frames[1], stamp_ns)
        except TransformError as err:
            self._warn("base_pose", f"no ~/base_pose_with_covariance for frame {stamp_ns / NS_PER_S:.3f} s: {err}")
            return
        if base is not None:
            msg = mt_poses.pose_with_covariance_stamped(*base, frames[0], stamp_ns, flavor="rclpy")
            self._pubs["base_pose_cov"].publish(msg)

    def _transform(self, T_map_cam: np.ndarray, frames: tuple[str, str], stamp_ns: int) -> None:
        """/tf for tf_mode (tf_policy.map_transform); map -> odom is kept and republished future-dated, as it is
        piecewise constant between fixes."""
        p, tf = self._p, self._tf
        mode = tf_policy.resolve_mode(p, tf, frames[1])
        try:
            found = tf_policy.map_transform(p, tf, mode, T_map_cam, frames, stamp_ns)
        except TransformError as err:
            self._warn("tf_out", f"tf_mode {mode}: no /tf published for frame {stamp_ns / NS_PER_S:.3f} s: {err}")
            return
        if found is None:
            self._warn("tf_root", f"tf_mode auto: {frames[1]!r} is already under {frames[0]!r}; no /tf")
        elif mode == "map_odom":
            with self._lock:
                self._map_odom = (found[0], frames[0], found[1])
            self.republish_map_odom()
        else:
            self._publish_transform(found[0], frames[0], found[1], stamp_ns)

    def _publish_transform(self, T: np.ndarray, parent: str, child: str, stamp_ns: int) -> None:
        msg = TFMessage(transforms=[mt_poses.transform_stamped(T, parent, child, stamp_ns, flavor="rclpy")])
        self._pubs["tf"].publish(msg)

    def forget_map_odom(self) -> None:
        """Stop republishing map -> odom (the tracking state it came from was cleared)."""
        with self._lock:
            self._map_odom = None

    def republish_map_odom(self) -> None:
        """The last map -> odom, stamped now + transform_tolerance_s: a consumer looking up the map at the time
        of its own data never has to extrapolate past the last fix (amcl's scheme, REP-105)."""
        with self._lock:
            latest = self._map_odom
        if latest is not None and self.tf:
            ahead = int(self._p.transform_tolerance_s * NS_PER_S)
            stamp = self._node.get_clock().now().nanoseconds + ahead
            self._publish_transform(*latest, stamp)

    def debug(self, out: Outcome, image_msg: Any, camera_frame: str) -> None:
        """~/debug/matches (publish_debug_matches): the image with the frame's correspondences, inliers green."""
        if "debug" not in self._pubs:
            return
        import cv2  # only when debug images are asked for

        image = np.ascontiguousarray(rgb_of(image_msg))
        if out.pixels is not None and len(out.pixels):
            inliers = out.inlier_mask if out.inlier_mask is not None else np.ones(len(out.pixels), bool)
            for (u, v), ok in zip(np.round(out.pixels).astype(int), inliers, strict=True):
                cv2.circle(image, (int(u), int(v)), 2, (0, 255, 0) if ok else (255, 0, 0), -1)
        msg = mt_images.numpy_to_image(image, "rgb8", camera_frame, out.stamp_ns, flavor="rclpy")
        self._pubs["debug"].publish(msg)

    def status(self, state: str) -> None:
        self._pubs["status"].publish(String(data=state))

    def diagnostics(self, level: Level, message: str, values: dict[str, str]) -> None:
        node = self._node
        status = DiagnosticStatus(
            level=bytes([level]),
            name=f"{node.get_name()}: localization",
            message=message,
            hardware_id=node.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        header = Header(stamp=node.get_clock().now().to_msg())
        self._pubs["diagnostics"].publish(DiagnosticArray(header=header, status=[status]))

    def destroy(self) -> None:
        node = self._node
        for pub in self._pubs.values():
            if isinstance(node, LifecycleNode) and isinstance(pub, LifecyclePublisher):
                node.destroy_lifecycle_publisher(pub)  # the node forgets it as a managed entity too
            else:
                node.destroy_publisher(pub)
        self._pubs = {}
