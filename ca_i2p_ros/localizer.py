"""The CA-I2P localization node: a camera localized against a point cloud on live topics.

    ca_i2p_localizer [--lifecycle] --ros-args -p cloud_mode:=map -r image:=/camera/color/image_raw ...
    python -m ca_i2p_ros.localizer ...

Thin over the library: messages become numpy with msg_tools, frames go through
``ca_i2p_core.localization.LocalizerCore.process`` (which calls ``Registrar.register``), outcomes
become messages. See config/localizer.yaml for every parameter, docs/architecture.md for the topics.

Threads:
- the executor thread (subscriptions, the reset service, the diagnostics timer) only pairs messages by
  stamp, counts them, and hands work to the worker: it converts nothing and looks nothing up, so a large
  map or a slow TF never delays an image callback; ``~/reset`` is answered at once (a frame being
  registered meanwhile is discarded by the core's generation check);
- the frame worker takes the newest pending initial pose, then the newest synchronized frame, converts
  and registers it, and publishes the outcome. A frame replaced before the worker takes it is dropped and
  counted; frames never queue behind a slow registration;
- the map worker converts and indexes the map file (map_path) and then the newest map from 'points' (a
  10M-point map takes seconds): frames go on with the old map meanwhile and the core swaps it atomically.
Counters, rates, latencies and the last outcome are shared by the threads under ``self._lock``.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import threading
import time
from collections import deque

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.covariance import offset_pose_covariance
from ca_i2p_core.localization.initial_pose import T_BODY_OPTICAL, camera_prior, planar_covariance, planar_pose
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.site_status import site_diagnostics
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError
from ca_i2p_core.localization.tracker import Frame, FrameError, LocalizerCore, Outcome, camera_image
from ca_i2p_core.metrics.report import median_p90
from ca_i2p_ros import qos
from msg_tools import camera_info as mt_camera
from msg_tools import images as mt_images
from msg_tools import pointcloud as mt_cloud
from msg_tools import poses as mt_poses
from msg_tools.typestore import NS_PER_S, stamp_to_ns

try:
    from tf2_msgs.msg import TFMessage
except ImportError:  # no ROS install and `make venv` could not generate it
    TFMessage = None

RCLError = rclpy_implementation.RCLError
NODE_NAME = "ca_i2p_localizer"
RATE_WINDOW_S = 5.0  # input and processing rates are averaged over this window
LATENCY_WINDOW = 100  # frames the latency and stage-time statistics are taken over
WARN_THROTTLE_S = 5.0


class _Rate:
    """Events per second over the last RATE_WINDOW_S."""

    def __init__(self):
        self._times: deque = deque()

    def tick(self) -> None:
        self._times.append(time.monotonic())

    def hz(self) -> float:
        now = time.monotonic()
        while self._times and self._times[0] < now - RATE_WINDOW_S:
            self._times.popleft()
        return len(self._times) / RATE_WINDOW_S


class _WorkQueue:
    """What a worker does next: the pending item of the first of its ``kinds`` that has one. Putting an
    item over an untaken one of its kind replaces it (``put`` says so)."""

    def __init__(self, kinds: tuple[str, ...]):
        self.kinds = kinds
        self._cond = threading.Condition()
        self._items: dict = {}
        self._closed = False

    def put(self, kind: str, item) -> bool:
        with self._cond:
            replaced = kind in self._items
            self._items[kind] = item
            self._cond.notify()
            return replaced

    def take(self, timeout: float = 0.5) -> tuple[str, object] | None:
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait(timeout)
            for kind in self.kinds:
                if kind in self._items:
                    return kind, self._items.pop(kind)
            return None

    def clear(self, kind: str | None = None) -> bool:
        """Forget the pending item of ``kind`` (None: all); whether a frame was among them."""
        with self._cond:
            had_frame = "frame" in self._items and kind in (None, "frame")
            if kind is None:
                self._items.clear()
            else:
                self._items.pop(kind, None)
            return had_frame

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        return self._closed


PARAMETERS = "the initial_pose.* parameters"


FRAME_WORK = ("initial_pose", "frame")  # the frame worker's queue, in the order it takes them
MAP_WORK = ("map_file", "map")  # the map worker's
STOPPED = {  # worker thread name -> what /diagnostics says when it has died
    "ca_i2p_registration": "the registration worker thread has stopped: no frame is processed",
    "ca_i2p_map": "the map worker thread has stopped: no new map is taken",
}


def initial_pose_message(p: LocalizerParams) -> PoseWithCovarianceStamped:
    """The initial_pose.* parameters as the /initialpose an operator would send (stamp 0: latest TF)."""
    T = planar_pose(p.initial_pose_x, p.initial_pose_y, p.initial_pose_z, p.initial_pose_yaw)
    cov = planar_covariance(
        p.initial_pose_position_sigma_m,
        p.initial_pose_yaw_sigma_rad,
        p.covariance_floor_position_m2,
        p.covariance_floor_rotation_rad2,
    )
    return mt_poses.pose_with_covariance_stamped(T, cov, p.map_frame, 0, flavor="rclpy")


def _rgb_of(image_msg) -> np.ndarray:
    if isinstance(image_msg, CompressedImage):
        array, encoding = mt_images.compressed_to_numpy(image_msg)
        return mt_images.to_rgb(array, encoding)
    return mt_images.image_to_rgb(image_msg)


# frames_received = localized + failed + dropped + unsynced + reset_discarded once idle (bad_input is part
# of failed); frames_reset_discarded: queued or being registered when ~/reset or a new /initialpose came;
# frames_refused_odometry (part of failed): a pose that disagreed with the odometry since the last fix
STAT_KEYS = (
    "frames_received",
    "frames_localized",
    "frames_failed",
    "frames_dropped",
    "frames_bad_input",
    "frames_reset_discarded",
    "frames_refused_odometry",
)
_NUMBER = re.compile(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?")


class LocalizerLogic:
    """What the plain and the lifecycle node share; the node classes only say when each step runs.
    Every member is declared here; ``_configure`` fills the ones that need parameters."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)  # rclpy's Node or LifecycleNode
        self.p: LocalizerParams | None = None
        self.core: LocalizerCore | None = None
        self.tf: TransformBuffer | None = None
        self.sync: ApproximateSync | None = None
        self.active = False
        self._subs: list = []
        self._pubs: dict = {}
        self._reset_srv = self._diag_timer = self._tf_timer = None
        self._path: deque = deque()  # ~/path's poses (bounded by path_max_poses at configure)
        self._map_odom: tuple | None = None  # (T_map_odom, map frame, odom frame) to republish (map_odom)
        self._work_queue = _WorkQueue(FRAME_WORK)
        self._map_queue = _WorkQueue(MAP_WORK)
        self._workers: list[threading.Thread] = []  # the frame worker and the map worker
        self._image_frame = ""  # worker: frame_id of the last image (the camera frame for TF lookups)
        self._pending_initial_pose = None  # worker: an initial pose waiting for the first image's frame
        self._map_stats = None  # the MapStats of the map in use, for diagnostics
        self._lock = threading.Lock()  # the members below: both threads touch them
        self.stats = dict.fromkeys(STAT_KEYS, 0)
        self.rates = {k: _Rate() for k in ("image", "camera_info", "points", "processed")}
        self.latencies: deque = deque(maxlen=LATENCY_WINDOW)
        self.stage_times: deque = deque(maxlen=LATENCY_WINDOW)  # registrar timings of processed frames
        self.last_outcome: Outcome | None = None
        self.last_success_time: float | None = None
        self._warned: dict[str, float] = {}
        self.last_image_time: float | None = None  # monotonic, for input_timeout_s
        self.last_image_stamp: int | None = None  # header stamp of the last image, for time jumps
        self._unsynced_seen = 0  # sync.unsynced at the last diagnostics (images dropped unpaired since)
        self._parameter_errors: list[str] = []  # overrides refused at declaration: configure fails naming them
        docs, runtime = LocalizerParams.docs(), LocalizerParams.runtime()
        limits, ranges = LocalizerParams.constraints(), LocalizerParams.ranges()
        for name, default in LocalizerParams.defaults().items():
            descriptor = ParameterDescriptor(
                description=docs[name],
                read_only=name not in runtime,
                additional_constraints=limits.get(name, ""),
                dynamic_typing=True,
            )
            if name in ranges:
                low, high = ranges[name]
                if isinstance(default, float):
                    descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high))]
                else:
                    descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
            self._declare(name, default, descriptor)
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _declare(self, name: str, default, descriptor: ParameterDescriptor) -> None:
        """One parameter; its descriptor carries the description, the range (ros2 param describe) and dynamic
        typing, so an int given for a double reaches LocalizerParams, which takes it as that double (and refuses
        other types by name). An override rclpy refuses (out of range, NaN) is recorded and the default
        declared: configure then fails with the reason instead of the process ending in a traceback."""
        try:
            self.declare_parameter(name, default, descriptor)
        except (InvalidParameterValueException, InvalidParameterTypeException) as err:
            self._parameter_errors.append(f"parameter {name}: {err}")
            self.declare_parameter(name, default, descriptor, ignore_override=True)

    def _check_parameters(self, changes) -> SetParametersResult:
        """A runtime change (LocalizerParams.runtime()) is accepted only if the parameters still validate
        (read-only ones rclpy refuses itself); nothing changes here: _apply_parameters does, once it is set."""
        if self.p is None:
            return SetParametersResult(successful=True)
        try:
            self.p.replace_ros({c.name: c.value for c in changes})
        except (TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changes) -> None:
        """The accepted change reaches the running core at its next frame."""
        if self.p is None:
            return
        self.p = self.p.replace_ros({c.name: c.value for c in changes})
        if self.core is not None:
            self.core.params = self.p

    def _read_parameters(self) -> LocalizerParams:
        if self._parameter_errors:
            raise ValueError("; ".join(self._parameter_errors))
        return LocalizerParams.from_ros({name: self.get_parameter(name).value for name in LocalizerParams.defaults()})

    def _count(self, *keys: str) -> None:
        with self._lock:
            for key in keys:
                self.stats[key] += 1

    def _warn(self, key: str, text: str, once: bool = False) -> None:
        """Log a warning at most every WARN_THROTTLE_S per key (or once)."""
        now = time.monotonic()
        with self._lock:
            last = self._warned.get(key)
            if last is not None and (once or now - last < WARN_THROTTLE_S):
                return
            self._warned[key] = now
        self.get_logger().warning(text)

    def _configure(self) -> bool:
        try:
            self.p = p = self._read_parameters()
            from ca_i2p_core.registrar import Registrar

            registrar = Registrar.from_checkpoint(p.checkpoint or None, device=p.device)
        except Exception as err:  # ValueError (parameters, checkpoint, device) or anything from loading a model
            self.get_logger().error(f"configure failed: {type(err).__name__}: {err}")
            return False
        self.core = LocalizerCore(registrar, p)
        self._map_stats = None
        self.tf = TransformBuffer(p.tf_cache_s)
        self.last_image_time = self.last_image_stamp = None  # a new configuration has had no input yet
        with self._lock:  # a new configuration starts its counts afresh
            self.stats = dict.fromkeys(STAT_KEYS, 0)
            self.latencies.clear()
            self.stage_times.clear()
            self.last_outcome, self.last_success_time = None, None
        self._unsynced_seen = 0
        self.sync = ApproximateSync(
            "image",
            ["camera_info"] + (["points"] if p.cloud_mode == "scan" else []),
            int(p.sync_slop_s * NS_PER_S),
            p.sync_queue_size,
        )
        output = self._output_publisher
        self._pubs = {
            "pose": output(PoseStamped, "~/pose", qos.POSE),
            "pose_cov": output(PoseWithCovarianceStamped, "~/pose_with_covariance", qos.POSE_WITH_COVARIANCE),
            # the robot's pose, as amcl_pose (needs base -> camera on /tf_static or /tf)
            "base_pose_cov": output(PoseWithCovarianceStamped, "~/base_pose_with_covariance", qos.POSE_WITH_COVARIANCE),
            # plain publishers: an inactive lifecycle node still reports its state
            "status": self.create_publisher(String, "~/status", qos.STATUS),
            "diagnostics": self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS),
        }
        if p.publish_odometry:
            self._pubs["odometry"] = output(Odometry, "~/odometry", qos.POSE)
        if p.publish_path:
            self._pubs["path"] = output(Path, "~/path", qos.POSE_WITH_COVARIANCE)
        self._path: deque = deque(maxlen=p.path_max_poses)
        if p.publish_debug_matches:
            self._pubs["debug"] = output(Image, "~/debug/matches", qos.DEBUG_IMAGE)
        if TFMessage is None:
            if p.tf_mode != "none":
                self._warn(
                    "tf2_msgs",
                    "tf2_msgs is not installed (no ROS install, and `make venv` could not "
                    "generate it): publishing poses only, no /tf",
                    once=True,
                )
        elif p.tf_mode != "none":
            self._pubs["tf"] = output(TFMessage, "/tf", qos.TF)
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        if "tf" in self._pubs and p.tf_mode in ("map_odom", "auto"):
            self._tf_timer = self.create_timer(1.0 / p.tf_publish_rate, self._republish_map_odom)
        # wall-clock timer: with use_sim_time a paused bag must not stop the diagnostics
        self._diag_timer = self.create_timer(
            p.diagnostics_period_s, self._publish_diagnostics, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self._work_queue, self._map_queue = _WorkQueue(FRAME_WORK), _WorkQueue(MAP_WORK)
        if p.cloud_mode == "map" and p.map_path:  # loaded and indexed on the map worker
            self._map_queue.put("map_file", p.map_path)
        self._workers = [
            threading.Thread(target=self._work, args=(queue,), name=name, daemon=True)
            for queue, name in ((self._work_queue, "ca_i2p_registration"), (self._map_queue, "ca_i2p_map"))
        ]
        for worker in self._workers:
            worker.start()
        self._publish_status()
        self.get_logger().info(
            f"configured: cloud_mode {p.cloud_mode}, tf_mode {p.tf_mode}, input_qos "
            f"{p.input_qos}, image_transport {p.image_transport}, point budget "
            f"{self.core.point_budget}"
        )
        return True

    def _output_publisher(self, msg_type, topic: str, profile):
        """A publisher of results (poses, TF, debug); the lifecycle node makes it a managed one."""
        return self.create_publisher(msg_type, topic, profile)

    def _activate(self) -> None:
        p = self.p
        sensor = qos.input_qos(p.input_qos)
        if p.image_transport == "compressed":
            topic = self.resolve_topic_name("image") + "/compressed"  # image_transport's naming, after remaps
            self._subs.append(self.create_subscription(CompressedImage, topic, self._on_image, sensor))
        else:
            self._subs.append(self.create_subscription(Image, "image", self._on_image, sensor))
        self._subs.append(self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, sensor))
        if p.cloud_mode == "scan":
            self._subs.append(self.create_subscription(PointCloud2, "points", self._on_scan, sensor))
        else:
            self._subs.append(self.create_subscription(PointCloud2, "points", self._on_map, qos.MAP))
        self._subs.append(
            self.create_subscription(PoseWithCovarianceStamped, "initialpose", self._on_initial_pose, qos.INITIAL_POSE)
        )
        # robot_localization's set_pose topic: the same as /initialpose, under the node's name
        self._subs.append(
            self.create_subscription(PoseWithCovarianceStamped, "~/set_pose", self._on_set_pose, qos.INITIAL_POSE)
        )
        if p.set_initial_pose:  # amcl's parameters: applied once per activation, on the worker
            self._work_queue.put("initial_pose", (initial_pose_message(p), PARAMETERS))
        needs = [  # what reads /tf: the TF modes with a base or odometry, the odometry prior, a scan's map_frame
            what
            for what, on in (
                (f"tf_mode {p.tf_mode}", p.tf_mode in ("map_base", "map_odom", "auto")),
                ("odometry_prior", p.odometry_prior),
                ("map_frame in scan mode", p.cloud_mode == "scan" and bool(p.map_frame)),
            )
            if on
        ]
        if needs:
            if TFMessage is None:
                self._warn(
                    "tf2_msgs_in",
                    f"{', '.join(needs)}: need /tf, but tf2_msgs is missing: publishing poses only",
                    once=True,
                )
            else:
                self._subs.append(self.create_subscription(TFMessage, "/tf", self._on_tf, qos.TF))
                self._subs.append(self.create_subscription(TFMessage, "/tf_static", self._on_tf_static, qos.TF_STATIC))
        self.active = True
        self.get_logger().info("active: subscribed to " + ", ".join(s.topic_name for s in self._subs))

    def _deactivate(self) -> None:
        self.active = False
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []
        self.sync.clear()
        if self._work_queue.clear():  # a frame that was waiting is never processed: dropped
            self._count("frames_dropped")

    def _cleanup(self) -> None:
        self.active = False
        self._stop_worker()
        for sub in self._subs:  # after an error in activation some may be left
            self.destroy_subscription(sub)
        self._subs = []
        for pub in self._pubs.values():
            self._destroy_publisher(pub)
        self._pubs = {}
        if self._reset_srv is not None:
            self.destroy_service(self._reset_srv)
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        self._reset_srv = self._diag_timer = None
        if self._tf_timer is not None:
            self.destroy_timer(self._tf_timer)
            self._tf_timer = None
        with self._lock:
            self._map_odom = None
        self.core = None

    def _destroy_publisher(self, pub) -> None:
        self.destroy_publisher(pub)

    def shutdown(self) -> None:
        self.active = False
        self._stop_worker()

    def _stop_worker(self) -> None:
        self._work_queue.close()
        self._map_queue.close()
        for worker in self._workers:
            worker.join(timeout=30)
        self._workers = []

    # --- inputs (executor thread) ------------------------------------------------------------------
    def _add(self, topic: str, msg) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if topic == "image":
            self.last_image_time = time.monotonic()
            self._count("frames_received")
            refused = self._stamp_problem(stamp)
            if not refused:
                self._check_time_jump(stamp)
            if refused:
                self._count("frames_bad_input", "frames_failed")
                self._warn(f"stamp:{refused[0]}", refused[1])
                self._publish_status()  # one state per image handled, as for a processed frame
                return
        with self._lock:
            self.rates[topic].tick()
        for frame in self.sync.add(topic, stamp, msg):
            if self._work_queue.put("frame", frame):
                self._count("frames_dropped")
        if topic == "image" and self.sync.received["image"] > self.p.sync_queue_size:
            missing = [t for t in self.sync.others if self.sync.received[t] == 0]
            if missing:
                self._warn(
                    "no_partner",
                    f"{self.sync.received['image']} images but nothing yet on "
                    f"{', '.join(self.resolve_topic_name(t) for t in missing)}: images are not "
                    "processed without them",
                )

    def _check_time_jump(self, stamp: int) -> None:
        """Stamps going back (a bag played again, a clock reset): what is buffered belongs to another time."""
        last, self.last_image_stamp = self.last_image_stamp, stamp
        if last is None or stamp >= last - int(self.p.time_jump_back_s * NS_PER_S):
            return
        self.tf.clear()
        self.core.reset()
        with self._lock:
            self._map_odom = None
        self.get_logger().warning(
            f"time jumped back {(last - stamp) / NS_PER_S:.1f} s (image stamps): TF buffer and tracking state cleared"
        )
        self._publish_status()

    def _stamp_problem(self, stamp: int) -> tuple[str, str] | None:
        """(kind, text) when an image stamp cannot be the capture time a pose is stamped with, else None."""
        if stamp <= 0:
            return "nonpositive", (
                f"image with stamp {stamp / NS_PER_S:.3f} s ignored: poses carry the image's capture time, "
                "so the image header must have a positive one"
            )
        now = self.get_clock().now().nanoseconds  # sim time with use_sim_time; 0 until /clock arrives
        ahead = (stamp - now) / NS_PER_S
        if now > 0 and ahead > self.p.max_future_stamp_s:
            return "future", (
                f"image stamped {ahead:.1f} s ahead of this node's clock ignored (max_future_stamp_s "
                f"{self.p.max_future_stamp_s:g}): is the camera's clock or use_sim_time wrong?"
            )
        return None

    def _on_image(self, msg) -> None:
        self._add("image", msg)

    def _on_camera_info(self, msg) -> None:
        self._add("camera_info", msg)

    def _on_scan(self, msg) -> None:
        self._add("points", msg)

    def _on_map(self, msg) -> None:
        with self._lock:
            self.rates["points"].tick()
        self._map_queue.put("map", msg)  # converted on the map worker: a map can be millions of points

    def _on_initial_pose(self, msg) -> None:
        self._work_queue.put("initial_pose", (msg, "/initialpose"))  # its TF lookup runs on the worker

    def _on_set_pose(self, msg) -> None:
        self._work_queue.put("initial_pose", (msg, "~/set_pose"))

    # --- map and initial pose (worker thread) ---------------------------------------------------------
    def _set_map(self, msg) -> None:
        try:
            cloud = mt_cloud.cloud_to_numpy(msg)
            stats = self.core.set_map(cloud.points, str(msg.header.frame_id))
        except ValueError as err:
            self._warn("map", f"map on {self.resolve_topic_name('points')} rejected: {err}")
            return
        self._map_stats = stats
        self.get_logger().info(
            f"map received: {len(cloud.points)} points in frame {msg.header.frame_id!r}"
            + (f" ({cloud.dropped} non-finite dropped)" if cloud.dropped else "")
            + f"; {stats.summary()}"
        )

    def _load_map_file(self, path: str) -> None:
        try:
            self._map_stats = stats = self.core.load_map_file(path, log=self.get_logger().info)
        except ValueError as err:  # the node keeps running and takes a map from 'points' instead
            self.get_logger().error(f"map_path: {err}; waiting for a map on {self.resolve_topic_name('points')}")
            return
        self.get_logger().info(f"{stats.summary()}; frame {self.core.map_frame!r}")

    def _set_initial_pose(self, item: tuple) -> None:
        """An initial pose: (message, where it came from). /initialpose and ~/set_pose carry the robot's pose
        (base_frame) in the TF modes with a base, the camera's optical frame in tf_mode map_camera; the
        initial_pose.* parameters are always base_frame's (amcl's), on a bare camera its REP-103 body frame.
        The camera frame comes from the image header: before the first image the pose waits for it."""
        msg, source = item
        from_parameters = source == PARAMETERS
        try:
            T, cov = mt_poses.pose_to_matrix(msg), mt_poses.covariance_of(msg)
            frame = str(msg.header.frame_id).lstrip("/") or self.core.map_frame  # "/map" (RViz, ROS 1) is "map"
            expected = self.p.map_frame or self.core.map_frame
            if expected and frame and frame != expected:
                raise FrameError(f"its frame {frame!r} is not the map frame {expected!r}")
            if from_parameters or self._tf_mode() not in ("map_camera", "map_root"):  # else the camera's pose
                if not (self.p.camera_frame or self._image_frame):
                    self._pending_initial_pose = item  # applied with the first frame, once its frame is known
                    return
                T, cov = camera_prior(T, cov, self._base_to_camera(bare_ok=from_parameters))
            self.core.set_initial_pose(T, frame, cov)
        except (ValueError, TransformError) as err:  # throttled per reason: each different bad pose is logged
            self._warn(f"initialpose:{_NUMBER.sub('#', str(err))}", f"{source} ignored: {err}")
            return
        spread = f" (position sigma {np.sqrt(np.max(np.diag(cov)[:3])):.3f} m)" if np.any(cov) else ""
        self.get_logger().info(f"initial pose set: camera at {np.round(T[:3, 3], 3).tolist()} in {frame!r}{spread}")
        self._publish_status()

    def _base_to_camera(self, bare_ok: bool) -> np.ndarray:
        """T_base_cam from TF (latest); with ``bare_ok`` and tf_mode map_camera, a bare camera without a
        base: base_frame is the camera's body frame."""
        try:
            return self.tf.lookup(self.p.base_frame, self._camera_frame(self._image_frame), 0)
        except TransformError:
            if bare_ok and self._tf_mode() == "map_camera":
                return T_BODY_OPTICAL
            raise

    def _on_tf_message(self, msg, static: bool) -> None:
        for t in msg.transforms:
            try:
                self.tf.set(
                    str(t.header.frame_id),
                    str(t.child_frame_id),
                    stamp_to_ns(t.header.stamp),
                    mt_poses.pose_to_matrix(t),
                    static=static,
                )
            except ValueError as err:
                self._warn("tf_in", f"transform {t.header.frame_id!r} -> {t.child_frame_id!r} ignored: {err}")

    def _on_tf(self, msg) -> None:
        self._on_tf_message(msg, False)

    def _on_tf_static(self, msg) -> None:
        self._on_tf_message(msg, True)

    def _on_reset(self, request, response):
        self.core.reset()
        self._work_queue.clear("initial_pose")  # a pose sent before the reset is forgotten with it
        if self._work_queue.clear("frame"):
            self._count("frames_reset_discarded")
        self._publish_status()
        response.success, response.message = True, "prior forgotten; state not_initialized"
        self.get_logger().info("reset: " + response.message)
        return response

    # --- processing (worker thread) --------------------------------------------------------------------
    def _frame(self, synced: dict) -> tuple[Frame, str]:
        image_msg, info_msg = synced["image"], synced["camera_info"]
        cam = mt_camera.camera_info_to_model(info_msg)
        points, cloud_frame = None, ""
        if "points" in synced:
            cloud_msg = synced["points"]
            n = int(cloud_msg.width) * int(cloud_msg.height)
            if n > self.p.max_cloud_points:  # refuse before converting a huge buffer
                raise FrameError(f"point cloud has {n} points, more than max_cloud_points = {self.p.max_cloud_points}")
            cloud = mt_cloud.cloud_to_numpy(cloud_msg)
            points, cloud_frame = cloud.points, str(cloud_msg.header.frame_id)
        image, K = camera_image(_rgb_of(image_msg), cam, self.p.rectified)
        self._image_frame = str(image_msg.header.frame_id)
        frame = Frame(synced["stamp_ns"], image, K, cam.width, cam.height, points, cloud_frame, self._image_frame)
        camera_frame = self._camera_frame(frame.camera_frame)
        frame.odometry = self._odometry(camera_frame, frame.stamp_ns)
        return frame, camera_frame

    def _odometry(self, camera_frame: str, stamp_ns: int) -> np.ndarray | None:
        """odom_frame -> the camera at the image stamp (odometry_prior), None where /tf does not have it: the
        prior then grows with time. Waits up to tf_timeout_s only once odom_frame is on /tf (its transform for
        this stamp may come just after the image, on another topic); a camera without odometry never waits."""
        if not self.p.odometry_prior or self.p.odom_frame not in self.tf.frames():
            return None
        try:
            return self._lookup_waiting(self.p.odom_frame, camera_frame, stamp_ns)
        except TransformError:
            return None

    def _camera_frame(self, image_frame: str) -> str:
        return self.p.camera_frame or image_frame or "camera_optical_frame"

    def _work(self, queue: _WorkQueue) -> None:
        while not queue.closed:
            item = queue.take()
            if item is None:
                continue
            kind, msg = item
            try:
                if kind == "map_file":
                    self._load_map_file(msg)
                elif kind == "map":
                    self._set_map(msg)
                elif kind == "initial_pose":
                    self._set_initial_pose(msg)
                else:
                    self._process(msg)
            except Exception as err:  # never let one message stop the worker
                self.get_logger().error(f"handling a {kind} message failed: {err!r}")

    def _process(self, synced: dict) -> None:
        camera_frame, stamp = "", synced["stamp_ns"]
        try:
            frame, camera_frame = self._frame(synced)
            if self._pending_initial_pose is not None:  # it waited for the camera frame of an image
                pending, self._pending_initial_pose = self._pending_initial_pose, None
                self._set_initial_pose(pending)
            outcome = self._into_map_frame(self.core.process(frame))
        except ValueError as err:  # MessageError, FrameError
            outcome = Outcome(stamp, False, str(err), self.core.state, bad_input=True, kind=type(err).__name__)
        except Exception as err:  # anything else from one frame: that frame fails, the node goes on
            self.get_logger().error(f"frame {stamp / NS_PER_S:.3f} s: {type(err).__name__}: {err}")
            reason = f"internal error ({type(err).__name__}): {err}"
            outcome = Outcome(stamp, False, reason, self.core.state, kind=type(err).__name__)
        if self.active:
            self._publish_outcome(outcome, camera_frame, synced)
        else:  # deactivated while it was registered: never published
            self._count("frames_dropped")

    def _into_map_frame(self, out: Outcome) -> Outcome:
        """Scan mode with a map_frame other than the scan's frame: the pose (and its covariance) moved through
        TF, map_frame -> the scan's frame at the image stamp, so it is in the frame it is published in;
        without that transform the frame gets no pose (a relabelled one would be wrong)."""
        p = self.p
        if not out.success or p.cloud_mode != "scan" or not p.map_frame or out.cloud_frame in ("", p.map_frame):
            return out
        try:
            T_map_cloud = self._lookup_waiting(p.map_frame, out.cloud_frame, out.stamp_ns)
        except TransformError as err:
            reason = f"map_frame {p.map_frame!r}: no transform from the scan's frame {out.cloud_frame!r}: {err}"
            return dataclasses.replace(out, success=False, reason=reason, kind="tf", T_cloud_cam=None)
        M = np.zeros((6, 6))
        M[:3, :3] = M[3:, 3:] = T_map_cloud[:3, :3]  # position and rotation perturbation turn alike
        cov = None if out.covariance is None else M @ out.covariance @ M.T
        return dataclasses.replace(
            out, T_cloud_cam=T_map_cloud @ out.T_cloud_cam, covariance=cov, cloud_frame=p.map_frame
        )

    def _publish_outcome(self, out: Outcome, camera_frame: str, synced: dict) -> None:
        latency = (self.get_clock().now().nanoseconds - out.stamp_ns) / NS_PER_S
        with self._lock:  # counters and last outcome together: diagnostics see them agree
            self.rates["processed"].tick()
            self.latencies.append(latency)
            if not out.bad_input:
                self.stage_times.append(out.timings)
            self.stats["frames_bad_input"] += int(out.bad_input)
            self.stats["frames_refused_odometry"] += int(out.kind == "odometry")
            if out.success:
                self.stats["frames_localized"] += 1
                self.last_success_time = time.monotonic()
            elif out.discarded:
                self.stats["frames_reset_discarded"] += 1
            else:
                self.stats["frames_failed"] += 1
            self.last_outcome = out
        if not out.success:
            # throttled per kind of reason (what failed, and the reason with its numbers taken out): a stream
            # of one bad input does not flood, a different problem always shows
            key = f"no_pose:{out.kind}:{_NUMBER.sub('#', out.reason)}"
            self._warn(key, f"frame {out.stamp_ns / NS_PER_S:.3f} s: no pose: {out.reason}")
            self._publish_status()
            return
        frame_id = self.p.map_frame or out.cloud_frame or "map"
        self._pubs["pose"].publish(mt_poses.pose_stamped(out.T_cloud_cam, frame_id, out.stamp_ns, flavor="rclpy"))
        self._pubs["pose_cov"].publish(
            mt_poses.pose_with_covariance_stamped(
                out.T_cloud_cam, out.covariance, frame_id, out.stamp_ns, flavor="rclpy"
            )
        )
        self._publish_base_pose(out, frame_id, camera_frame)
        self._publish_track(out, frame_id, camera_frame)
        self._publish_tf(out, frame_id, camera_frame)
        if "debug" in self._pubs:
            self._publish_debug(out, synced, camera_frame)
        self._publish_status()

    def _publish_track(self, out: Outcome, map_frame: str, camera_frame: str) -> None:
        """~/odometry and ~/path (publish_odometry, publish_path), for consumers that expect those types."""
        if "odometry" in self._pubs:
            self._pubs["odometry"].publish(
                mt_poses.odometry(out.T_cloud_cam, out.covariance, map_frame, camera_frame, out.stamp_ns, "rclpy")
            )
        if "path" in self._pubs:
            self._path.append(mt_poses.pose_stamped(out.T_cloud_cam, map_frame, out.stamp_ns, flavor="rclpy"))
            self._pubs["path"].publish(Path(header=self._path[-1].header, poses=list(self._path)))

    def _publish_base_pose(self, out: Outcome, map_frame: str, camera_frame: str) -> None:
        """base_frame's pose in the map with its covariance, once base -> camera is known (quietly not
        published for a bare camera, where there is no base)."""
        if self.p.base_frame not in self.tf.frames():
            return
        try:
            T_base_cam = self._lookup_waiting(self.p.base_frame, camera_frame, out.stamp_ns)
        except TransformError as err:
            self._warn("base_pose", f"no ~/base_pose_with_covariance for frame {out.stamp_ns / NS_PER_S:.3f} s: {err}")
            return
        T_cam_base = geo.invert(T_base_cam)
        T_map_base = out.T_cloud_cam @ T_cam_base
        cov = offset_pose_covariance(out.covariance, out.T_cloud_cam[:3, :3], T_cam_base[:3, 3])
        self._pubs["base_pose_cov"].publish(
            mt_poses.pose_with_covariance_stamped(T_map_base, cov, map_frame, out.stamp_ns, flavor="rclpy")
        )

    def _lookup_waiting(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        """TF at the image stamp, waiting up to tf_timeout_s for it to arrive."""
        deadline = time.monotonic() + self.p.tf_timeout_s
        while True:
            try:
                return self.tf.lookup(target, source, stamp_ns)
            except TransformError:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(0.005)

    def _tf_mode(self) -> str:
        """tf_mode, with auto resolved by the root of the camera's TF tree (REP-105, never a second parent):
        map_odom when it is odom_frame, map_base when base_frame, map_camera when the camera has no parent,
        else map_root (map -> that root, e.g. a driver's camera_link above its optical frame)."""
        p = self.p
        if p.tf_mode != "auto":
            return p.tf_mode
        root = self.tf.root(self._camera_frame(self._image_frame))
        return {p.odom_frame: "map_odom", p.base_frame: "map_base"}.get(
            root, "map_camera" if root == self._camera_frame(self._image_frame) else "map_root"
        )

    def _publish_tf(self, out: Outcome, map_frame: str, camera_frame: str) -> None:
        if "tf" not in self._pubs:
            return
        p, T_map_cam, mode = self.p, out.T_cloud_cam, self._tf_mode()
        try:
            if mode == "map_camera":
                T, child = T_map_cam, camera_frame
            elif mode == "map_root":
                child = self.tf.root(camera_frame)
                if child == map_frame:  # someone else already publishes the map's tree: a loop, not a pose
                    self._warn("tf_root", f"tf_mode auto: {camera_frame!r} is already under {map_frame!r}; no /tf")
                    return
                T = T_map_cam @ geo.invert(self._lookup_waiting(child, camera_frame, out.stamp_ns))
            else:
                T_base_cam = self._lookup_waiting(p.base_frame, camera_frame, out.stamp_ns)
                T, child = T_map_cam @ geo.invert(T_base_cam), p.base_frame
                if mode == "map_odom":
                    T_odom_base = self._lookup_waiting(p.odom_frame, p.base_frame, out.stamp_ns)
                    T, child = T @ geo.invert(T_odom_base), p.odom_frame
        except TransformError as err:
            self._warn("tf_out", f"tf_mode {mode}: no /tf published for frame {out.stamp_ns / NS_PER_S:.3f} s: {err}")
            return
        if mode == "map_odom":  # piecewise constant: republished by the timer, future-dated, until the next fix
            with self._lock:
                self._map_odom = (T, map_frame, child)
            self._republish_map_odom()
            return
        msg = TFMessage(transforms=[mt_poses.transform_stamped(T, map_frame, child, out.stamp_ns, flavor="rclpy")])
        self._pubs["tf"].publish(msg)

    def _republish_map_odom(self) -> None:
        """The last map -> odom, stamped now + transform_tolerance_s: a consumer looking up the map at the
        time of its own data never has to extrapolate past the last fix (amcl's scheme, REP-105)."""
        with self._lock:
            latest = self._map_odom
        if latest is None or "tf" not in self._pubs or not self.active:
            return
        T, parent, child = latest
        stamp = self.get_clock().now().nanoseconds + int(self.p.transform_tolerance_s * NS_PER_S)
        msg = TFMessage(transforms=[mt_poses.transform_stamped(T, parent, child, stamp, flavor="rclpy")])
        self._pubs["tf"].publish(msg)

    def _publish_debug(self, out: Outcome, synced: dict, camera_frame: str) -> None:
        import cv2

        image = np.ascontiguousarray(_rgb_of(synced["image"]))
        if out.pixels is not None and len(out.pixels):
            inliers = out.inlier_mask if out.inlier_mask is not None else np.ones(len(out.pixels), bool)
            for (u, v), ok in zip(np.round(out.pixels).astype(int), inliers, strict=True):
                cv2.circle(image, (int(u), int(v)), 2, (0, 255, 0) if ok else (255, 0, 0), -1)
        self._pubs["debug"].publish(mt_images.numpy_to_image(image, "rgb8", camera_frame, out.stamp_ns, flavor="rclpy"))

    # --- status and diagnostics ------------------------------------------------------------------------
    def _publish_status(self) -> None:
        if "status" in self._pubs and self.core is not None:
            self._pubs["status"].publish(String(data=self.core.state))

    def diagnostics_values(self) -> dict:
        core = self.core
        with self._lock:
            out, stats, latencies = self.last_outcome, dict(self.stats), list(self.latencies)
            stage_times, last_success = list(self.stage_times), self.last_success_time
            rates = {k: r.hz() for k, r in self.rates.items()}
        lat = median_p90(latencies)
        values = {
            "state": core.state,
            "cloud_mode": self.p.cloud_mode,
            "prior": core.prior_source,
            "mode": out.mode if out else "none",  # how the last frame matched: prior (tracking) or global
            "last_prior": out.prior if out else "none",  # the last frame's prior: odometry when /tf moved it
            **{k: str(v) for k, v in stats.items()},
            "frames_unsynced": str(self.sync.unsynced),
            "rate_hz": f"{rates['processed']:.2f}",
            "image_rate_hz": f"{rates['image']:.2f}",
            "camera_info_rate_hz": f"{rates['camera_info']:.2f}",
            "points_rate_hz": f"{rates['points']:.2f}",
            "latency_s": f"{latencies[-1]:.3f}" if latencies else "nan",
            "latency_median_s": f"{lat['median']:.3f}" if latencies else "nan",
            "inliers": str(out.num_inliers) if out else "0",
            "last_success_age_s": f"{time.monotonic() - last_success:.2f}" if last_success else "never",
            "last_reason": out.reason if out and not out.success else "",
            "last_stamp_ns": str(out.stamp_ns) if out else "0",
        }
        # per-stage registration times over the last LATENCY_WINDOW frames (prepare, backbones, ..., pnp, total)
        for stage in sorted({k for t in stage_times for k in t}):
            times = median_p90([t[stage] for t in stage_times if stage in t])
            values[f"time_{stage}_median_s"] = f"{times['median']:.4f}"
            values[f"time_{stage}_p90_s"] = f"{times['p90']:.4f}"
        if core.prior_covariance is not None:  # how well the prior is known (largest position spread)
            values["prior_position_sigma_m"] = f"{np.sqrt(np.max(np.diag(core.prior_covariance)[:3])):.3f}"
        if self.p.cloud_mode == "map":
            values["map_points"] = str(0 if core.map_points is None else len(core.map_points))
            stats = self._map_stats
            if stats is not None:
                values |= {
                    "map_source": stats.source or "topic",
                    "map_cells": str(stats.cells),
                    "map_global_points": str(stats.global_points),
                    "map_index_mib": f"{stats.nbytes / 2**20:.1f}",
                    "map_load_s": f"{stats.load_s:.3f}",
                    "map_build_s": f"{stats.build_s:.3f}",
                }
            values |= site_diagnostics(out, core.keyframes)
            if core.prior is None:
                size = f"its {stats.global_points}-point downsample" if stats is not None else "a subsample"
                values["search"] = f"no prior: registering against the whole map ({size})"
        return values

    def _unpaired(self) -> str:
        """Why images are dropped unpaired since the last diagnostics (a partner topic stamped beyond
        sync_slop_s of them), warned about per topic; "" while they pair."""
        unsynced, last = self.sync.unsynced, self._unsynced_seen
        self._unsynced_seen = unsynced
        far = {t: g for t, g in self.sync.gaps_ns().items() if g is None or g > self.sync.slop_ns}
        if unsynced <= last or not far:
            return ""
        gaps = ", ".join(f"{t} {'none queued' if g is None else f'{g / NS_PER_S:.3f} s away'}" for t, g in far.items())
        text = f"images do not pair (sync_slop_s {self.p.sync_slop_s:g}): nearest {gaps}"
        self._warn(f"unpaired:{','.join(far)}", f"{unsynced - last} images dropped: {text}")
        return text

    def _input_age(self) -> float | None:
        return None if self.last_image_time is None else time.monotonic() - self.last_image_time

    def _publish_diagnostics(self) -> None:
        if self.core is None:
            return
        age, timeout = self._input_age(), self.p.input_timeout_s
        stale = bool(timeout) and age is not None and age > timeout
        if stale and self.core.input_stopped():
            self._warn("input_timeout", f"no image for {age:.1f} s (input_timeout_s {timeout:g}): state lost")
            self._publish_status()
        values = self.diagnostics_values()
        values["input_age_s"] = "never" if age is None else f"{age:.2f}"
        level = DiagnosticStatus.OK if self.core.state == "tracking" else DiagnosticStatus.WARN
        message = self.core.state + (f" ({values['search']})" if "search" in values else "")
        values["active"] = str(self.active).lower()
        if stale:
            level, message = DiagnosticStatus.STALE, f"{message}; no image for {age:.1f} s"
        if not self.active:  # a deactivated lifecycle node: configured, subscribed to nothing
            level, message = DiagnosticStatus.WARN, f"inactive (lifecycle): no input is processed; {message}"
        unpaired = self._unpaired()
        if unpaired and level in (DiagnosticStatus.OK, DiagnosticStatus.WARN):
            level, message = DiagnosticStatus.WARN, f"{message}; {unpaired}"
        stopped = [STOPPED[w.name] for w in self._workers if not w.is_alive()]
        if stopped:
            level, message = DiagnosticStatus.ERROR, "; ".join(stopped)
        status = DiagnosticStatus(
            level=level,
            name=f"{self.get_name()}: localization",
            message=message,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        self._pubs["diagnostics"].publish(DiagnosticArray(header=self._header_now(), status=[status]))

    def _header_now(self):
        from std_msgs.msg import Header

        return Header(stamp=self.get_clock().now().to_msg())


class LocalizerNode(LocalizerLogic, Node):
    """The plain node: configures and activates itself at start-up."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if not self._configure():
            raise SystemExit(1)
        self._activate()


class LifecycleLocalizerNode(LocalizerLogic, LifecycleNode):
    """Managed node: configure loads the model, activate subscribes, deactivate unsubscribes."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._guard_change_state()

    def _guard_change_state(self) -> None:
        """An invalid transition requested by id makes rclpy's ~/change_state raise out of the executor and
        end the process (ros2/rclpy#1209, in the pinned 7.1.6); by label it answers false. Answer false
        by id too: the transition is refused before any callback runs, so the state is unchanged."""
        service = self._service_change_state
        handle = service.callback

        def guarded(request, response):
            try:
                return handle(request, response)
            except RCLError as err:
                self._warn("change_state", f"~/change_state: transition id {request.transition.id} refused: {err}")
                response.success = False
                return response

        service.callback = guarded

    def _output_publisher(self, msg_type, topic: str, profile):
        return self.create_lifecycle_publisher(msg_type, topic, profile)  # publishes only while active

    def _destroy_publisher(self, pub) -> None:
        self.destroy_lifecycle_publisher(pub)

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        return TransitionCallbackReturn.SUCCESS if self._configure() else TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.shutdown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition callback raised: release everything and go back to unconfigured, from where a
        new configure can start afresh (returning FAILURE would finalize the node)."""
        self.get_logger().error(f"lifecycle error during a transition from {state.label!r}: cleaning up")
        try:
            self._cleanup()
        except Exception as err:  # a half-configured node: whatever is left is released with the process
            self.get_logger().error(f"cleanup after the error failed: {type(err).__name__}: {err}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    rclpy.init(args=argv)
    parser = argparse.ArgumentParser(prog="ca_i2p_localizer", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--lifecycle",
        action="store_true",
        help="run as a managed (lifecycle) node: configure loads the model, activate subscribes",
    )
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    node = None
    try:
        node = LifecycleLocalizerNode() if args.lifecycle else LocalizerNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exit_:
        return int(exit_.code or 0)
    finally:
        if node is not None:
            node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
