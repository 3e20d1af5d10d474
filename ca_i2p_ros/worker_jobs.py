"""What the localizer's worker threads do with the items they take, for one configuration: a synchronized
frame converted, registered and published, an initial pose applied (the frame worker); a map from
'points' or map_path converted and indexed (the map worker: a 10M-point map takes seconds, frames go on
with the old map meanwhile and the core swaps it atomically). Off the executor thread: a slow
registration, TF lookup or map never delays a callback.

The parameters are the core's (``core.params``), which runtime parameter changes replace.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from ca_i2p_core.localization import tf_policy
from ca_i2p_core.localization.initial_pose import camera_initial_pose, describe
from ca_i2p_core.localization.localizer_core import LocalizerCore, Outcome
from ca_i2p_core.localization.map_index import MapStats
from ca_i2p_core.localization.node_diagnostics import FrameStats
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError
from ca_i2p_core.localization.warn_throttle import problem_key
from ca_i2p_core.units import NS_PER_S
from ca_i2p_ros import inputs
from ca_i2p_ros.publishing import Outputs, Warn
from msg_tools import pointcloud as mt_cloud

PoseItem = tuple[PoseWithCovarianceStamped, str]  # an initial pose and where it came from


class WorkerJobs:
    """The jobs, by WorkQueue kind (``handlers``), and the state only the workers touch."""

    def __init__(
        self,
        node: Node,
        core: LocalizerCore,
        tf: TransformBuffer,
        outputs: Outputs,
        stats: FrameStats,
        warn: Warn,
        is_active: Callable[[], bool],
    ):
        self._node, self._log, self._warn = node, node.get_logger(), warn
        self._core, self._tf, self._outputs, self._stats = core, tf, outputs, stats
        self._is_active = is_active
        self._image_frame = ""  # frame_id of the last image (the camera frame for TF lookups)
        self._pending_pose: PoseItem | None = None  # a base's pose waiting for the camera frame
        self.map_stats: MapStats | None = None  # the map in use, for diagnostics

    def handlers(self) -> dict[str, Callable[[Any], None]]:
        return {
            "initial_pose": self.set_initial_pose,
            "frame": self.process,
            "map_file": self.load_map,
            "map": self.set_map,
        }

    # --- map worker -------------------------------------------------------------------------------------
    def set_map(self, msg: PointCloud2) -> None:
        try:
            cloud = mt_cloud.cloud_to_numpy(msg)
            stats = self._core.set_map(cloud.points, str(msg.header.frame_id))
        except ValueError as err:
            self._warn("map", f"map on {self._node.resolve_topic_name('points')} rejected: {err}")
            return
        self.map_stats = stats
        dropped = f" ({cloud.dropped} non-finite dropped)" if cloud.dropped else ""
        self._log.info(
            f"map received: {len(cloud.points)} points in frame {msg.header.frame_id!r}{dropped}; {stats.summary()}"
        )

    def load_map(self, path: str) -> None:
        """map_path, at configure."""
        try:
            self.map_stats = stats = self._core.load_map_file(path, log=self._log.info)
        except ValueError as err:  # the node keeps running and takes a map from 'points' instead
            self._log.error(f"map_path: {err}; waiting for a map on {self._node.resolve_topic_name('points')}")
            return
        self._log.info(f"{stats.summary()}; frame {self._core.map_frame!r}")

    # --- frame worker -----------------------------------------------------------------------------------
    def set_initial_pose(self, item: PoseItem) -> None:
        """Whose pose it is: camera_initial_pose. The camera frame comes from the image header: before the
        first image a base's pose waits for it."""
        msg, source = item
        p, core = self._core.params, self._core
        camera = tf_policy.camera_frame_of(p, self._image_frame)
        known = bool(p.camera_frame or self._image_frame)
        try:
            mode = tf_policy.resolve_mode(p, self._tf, camera)
            base_to_camera = partial(self._tf.lookup, p.base_frame, camera, 0) if known else None
            given = inputs.given_pose(msg, source)
            prior = camera_initial_pose(given, (p.map_frame, core.map_frame), mode, base_to_camera)
            if prior is None:
                self._pending_pose = item  # applied with the first frame, once its frame is known
                return
            T, cov, frame = prior
            core.set_initial_pose(T, frame, cov)
        except (ValueError, TransformError) as err:  # throttled per reason: each different bad pose is logged
            self._warn(f"initialpose:{problem_key(str(err))}", f"{source} ignored: {err}")
            return
        self._log.info(describe(T, cov, frame))
        self._outputs.status(core.state)

    def process(self, synced: dict[str, Any]) -> None:
        """One synchronized set: its outcome published (counted as dropped if the node was deactivated
        meanwhile); a frame that fails, for whatever reason, is reported and the next one goes on."""
        core, stamp, camera_frame = self._core, synced["stamp_ns"], ""
        try:
            p = core.params
            frame = inputs.frame_of(synced, p)
            self._image_frame = frame.camera_frame
            camera_frame = tf_policy.camera_frame_of(p, frame.camera_frame)
            frame.odometry = tf_policy.odometry(p, self._tf, camera_frame, frame.stamp_ns)
            if self._pending_pose is not None:  # it waited for the camera frame of an image
                pending, self._pending_pose = self._pending_pose, None
                self.set_initial_pose(pending)
            outcome = tf_policy.into_map_frame(p, self._tf, core.process(frame))
        except ValueError as err:  # MessageError, FrameError
            outcome = Outcome(stamp, False, str(err), core.state, bad_input=True, kind=type(err).__name__)
        except Exception as err:  # anything else from one frame: that frame fails, the node goes on
            self._log.error(f"frame {stamp / NS_PER_S:.3f} s: {type(err).__name__}: {err}")
            reason = f"internal error ({type(err).__name__}): {err}"
            outcome = Outcome(stamp, False, reason, core.state, kind=type(err).__name__)
        if self._is_active():
            self._publish(outcome, camera_frame, synced["image"])
        else:  # deactivated while it was registered: never published
            self._stats.count("frames_dropped")

    def _publish(self, out: Outcome, camera_frame: str, image_msg: Any) -> None:
        p, stamp = self._core.params, out.stamp_ns
        self._stats.record(out, (self._node.get_clock().now().nanoseconds - stamp) / NS_PER_S)
        T, cov = out.T_cloud_cam, out.covariance
        if out.success and T is not None and cov is not None:
            frames = (p.map_frame or out.cloud_frame or "map", camera_frame)
            self._outputs.localized((T, cov), frames, stamp)
            self._outputs.debug(out, image_msg, camera_frame)
        else:
            # throttled per kind of reason (what failed, and the reason with its numbers taken out): a stream
            # of one bad input does not flood, a different problem always shows
            text = f"frame {stamp / NS_PER_S:.3f} s: no pose: {out.reason}"
            self._warn(f"no_pose:{out.kind}:{problem_key(out.reason)}", text)
        self._outputs.status(self._core.state)
