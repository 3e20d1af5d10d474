"""The CA-I2P localization node: a camera localized against a point cloud on live topics.

    ca_i2p_localizer [--lifecycle] --ros-args -p cloud_mode:=map -r image:=/camera/color/image_raw ...
    python -m ca_i2p_ros.localizer ...

This module wires ROS to the units that do the work: the parameters (``ca_i2p_ros.parameters``), the
outputs (``publishing``), the workers' jobs (``worker_jobs``: frames through ``LocalizerCore.process``),
and, without ROS, ca_i2p_core.localization's TF policy, initial poses, stamp checks and diagnostics. See
config/localizer.yaml for every parameter, docs/architecture.md for the topics.

Threads: the executor thread (subscriptions, the reset service, the timers) only pairs messages by stamp,
counts them and hands work to the workers. It converts nothing and looks nothing up, so a large map or a
slow TF never delays an image callback, and ``~/reset`` is answered at once (a frame being registered
meanwhile is discarded by the core's generation check). The frame worker takes the newest pending initial
pose, then the newest synchronized frame (one replaced before it is taken is dropped and counted), so
frames never queue behind a slow registration; the map worker takes the map file, then the newest map
from 'points'. What the threads share (counters, rates, latencies, the last outcome) is ``self.stats``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any, NamedTuple

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.service import Service
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from ca_i2p_core.localization import node_diagnostics as diag
from ca_i2p_core.localization import tf_policy
from ca_i2p_core.localization.initial_pose import PARAMETERS
from ca_i2p_core.localization.localizer_core import LocalizerCore
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.stamp_checks import TimeJumps, stamp_problem
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError
from ca_i2p_core.localization.warn_throttle import WarnThrottle
from ca_i2p_core.localization.work_queue import Worker, WorkQueue, stop_workers
from ca_i2p_core.units import NS_PER_S
from ca_i2p_ros import inputs, parameters
from ca_i2p_ros.inputs import TFMessage
from ca_i2p_ros.lifecycle import answer_invalid_transitions
from ca_i2p_ros.publishing import Outputs
from ca_i2p_ros.worker_jobs import WorkerJobs
from msg_tools import poses as mt_poses
from msg_tools.typestore import stamp_to_ns

NODE_NAME = "ca_i2p_localizer"
FRAME_WORK = ("initial_pose", "frame")  # the frame worker's queue, in the order it takes them
MAP_WORK = ("map_file", "map")  # the map worker's

if TYPE_CHECKING:  # the mixin is only ever combined with Node or LifecycleNode: type-check it as a Node
    _NodeBase = Node
else:
    _NodeBase = object


class _Configured(NamedTuple):
    p: LocalizerParams
    core: LocalizerCore
    out: Outputs
    jobs: WorkerJobs


class LocalizerLogic(_NodeBase):
    """What the plain and the lifecycle node share; the node classes only say when each step runs.
    Every member is declared here; ``_configure`` fills the ones that need parameters."""

    def __init__(self, **kwargs: Any):
        super().__init__(NODE_NAME, **kwargs)  # rclpy's Node or LifecycleNode
        self.p: LocalizerParams | None = None  # from the first configure on
        self.core: LocalizerCore | None = None  # these three while configured
        self._pubs: Outputs | None = None
        self._jobs: WorkerJobs | None = None  # what the workers do, and their state
        self.tf: TransformBuffer  # made at configure, as the stamp sync
        self.sync: ApproximateSync
        self.active = False
        self._subs: list[Subscription] = []
        self._reset_srv: Service | None = None
        self._timers: list[Timer] = []
        self._work_queue, self._map_queue = WorkQueue(FRAME_WORK), WorkQueue(MAP_WORK)
        self._workers: list[Worker] = []
        self.stats = diag.FrameStats()  # shared by the threads, under its own lock
        self._jumps, self._unpaired, self._throttle = TimeJumps(), diag.Unpaired(), WarnThrottle()
        self._parameter_errors = parameters.declare_all(self)  # configure fails naming them
        self.add_on_set_parameters_callback(lambda changes: parameters.check(self.p, changes))
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _apply_parameters(self, changes: list) -> None:
        """The accepted change reaches the running core at its next frame."""
        if self.p is not None:
            self.p = parameters.changed(self.p, changes)
            if self.core is not None:
                self.core.params = self.p

    def _configured(self) -> _Configured:
        """The configuration in force: the callbacks that use it exist only while there is one."""
        if self.p is None or self.core is None or self._pubs is None or self._jobs is None:
            raise RuntimeError("the localizer is not configured")
        return _Configured(self.p, self.core, self._pubs, self._jobs)

    def _warn(self, key: str, text: str, once: bool = False) -> None:
        """Log a warning at most every WARN_THROTTLE_S per key (or once)."""
        if self._throttle.allow(key, once):
            self.get_logger().warning(text)

    # --- lifecycle steps (executor thread) ----------------------------------------------------------
    def _configure(self) -> bool:
        try:
            self.p = p = parameters.read(self, self._parameter_errors)
            from ca_i2p_core.registrar import Registrar  # torch and the model: loaded only to configure

            registrar = Registrar.from_checkpoint(p.checkpoint or None, device=p.device)
        except Exception as err:  # ValueError (parameters, checkpoint, device) or anything from loading a model
            self.get_logger().error(f"configure failed: {type(err).__name__}: {err}")
            return False
        self.core = LocalizerCore(registrar, p)
        self.tf = TransformBuffer(p.tf_cache_s)
        self.stats.reset()  # a new configuration starts its counts afresh
        self._jumps, self._unpaired = TimeJumps(), diag.Unpaired()
        partners = ["camera_info"] + (["points"] if p.cloud_mode == "scan" else [])
        self.sync = ApproximateSync("image", partners, int(p.sync_slop_s * NS_PER_S), p.sync_queue_size)
        self._pubs = Outputs(self, p, self.tf, self._warn)
        self._jobs = WorkerJobs(self, self.core, self.tf, self._pubs, self.stats, self._warn, lambda: self.active)
        if TFMessage is None and p.tf_mode != "none":
            text = "tf2_msgs is not installed (no ROS install, and `make venv` could not generate it)"
            self._warn("tf2_msgs", f"{text}: publishing poses only, no /tf", once=True)
        self._reset_srv = self.create_service(Trigger, "~/reset", self._on_reset)
        if self._pubs.tf and p.tf_mode in ("map_odom", "auto"):
            self._timers.append(self.create_timer(1.0 / p.tf_publish_rate, self._republish_map_odom))
        # wall-clock timer: with use_sim_time a paused bag must not stop the diagnostics
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timers.append(self.create_timer(p.diagnostics_period_s, self._publish_diagnostics, clock=steady))
        self._start_workers(p, self._jobs)
        self._publish_status()
        self.get_logger().info(
            f"configured: cloud_mode {p.cloud_mode}, tf_mode {p.tf_mode}, input_qos {p.input_qos}, "
            f"image_transport {p.image_transport}, point budget {self.core.point_budget}"
        )
        return True

    def _start_workers(self, p: LocalizerParams, jobs: WorkerJobs) -> None:
        self._work_queue, self._map_queue = WorkQueue(FRAME_WORK), WorkQueue(MAP_WORK)
        if p.cloud_mode == "map" and p.map_path:  # loaded and indexed on the map worker
            self._map_queue.put("map_file", p.map_path)
        self._workers = [
            Worker(name, queue, jobs.handlers(), self._worker_failed)
            for name, queue in ((diag.FRAME_WORKER, self._work_queue), (diag.MAP_WORKER, self._map_queue))
        ]
        for worker in self._workers:
            worker.start()

    def _worker_failed(self, kind: str, err: Exception) -> None:
        self.get_logger().error(f"handling a {kind} message failed: {err!r}")

    def _activate(self) -> None:
        p = self._configured().p
        handlers: dict[str, Callable[[Any], None]] = {
            **{topic: partial(self._add, topic) for topic in ("image", "camera_info", "points")},
            "map": self._on_map,
            **{source: partial(self._queue_pose, source) for source in ("/initialpose", "~/set_pose")},
            "/tf": partial(self._on_tf, False),
            "/tf_static": partial(self._on_tf, True),
        }
        needs = tf_policy.tf_readers(p)
        if needs and TFMessage is None:
            text = f"{', '.join(needs)}: need /tf, but tf2_msgs is missing: publishing poses only"
            self._warn("tf2_msgs_in", text, once=True)
        for what, msg_type, topic, profile in inputs.topics(p, self.resolve_topic_name("image")):
            # one by one: after a failure, cleanup destroys those made
            self._subs.append(self.create_subscription(msg_type, topic, handlers[what], profile))
        if p.set_initial_pose:  # amcl's parameters: applied once per activation, on the worker
            self._queue_pose(PARAMETERS, inputs.initial_pose_message(p))
        self.active = True
        self.get_logger().info("active: subscribed to " + ", ".join(s.topic_name for s in self._subs))

    def _deactivate(self) -> None:
        self.active = False
        self._unsubscribe()
        self.sync.clear()
        if "frame" in self._work_queue.clear():  # a frame that was waiting is never processed: dropped
            self.stats.count("frames_dropped")

    def _cleanup(self) -> None:
        self.shutdown()
        self._unsubscribe()  # after an error in activation some may be left
        if self._pubs is not None:
            self._pubs.destroy()
        if self._reset_srv is not None:
            self.destroy_service(self._reset_srv)
        for timer in self._timers:
            self.destroy_timer(timer)
        self._pubs, self._reset_srv, self._timers = None, None, []
        self.core, self._jobs = None, None

    def _unsubscribe(self) -> None:
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []

    def shutdown(self) -> None:
        self.active = False
        stop_workers(self._workers)
        self._workers = []

    # --- inputs (executor thread) ------------------------------------------------------------------
    def _add(self, topic: str, msg: Any) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        if topic == "image" and not self._take_image(stamp):
            return
        self.stats.tick(topic)
        for frame in self.sync.add(topic, stamp, msg):
            if self._work_queue.put("frame", frame):
                self.stats.count("frames_dropped")
        missing = diag.silent_partners(self.sync) if topic == "image" else []
        if missing:
            self._warn(
                "no_partner",
                f"{self.sync.received['image']} images but nothing yet on "
                f"{', '.join(self.resolve_topic_name(t) for t in missing)}: images are not processed without them",
            )

    def _take_image(self, stamp: int) -> bool:
        """Count an image; refuse it when its stamp cannot be its capture time. Stamps going back (a bag
        played again, a clock reset): what is buffered belongs to another time, and is cleared."""
        p, core, out, _ = self._configured()
        self.stats.image_arrived()
        refused = stamp_problem(stamp, self.get_clock().now().nanoseconds, p.max_future_stamp_s)
        if refused:
            self.stats.count("frames_bad_input", "frames_failed")
            self._warn(f"stamp:{refused[0]}", refused[1])
            self._publish_status()  # one state per image handled, as for a processed frame
            return False
        back_s = self._jumps.back_s(stamp, p.time_jump_back_s)
        if back_s is not None:
            self.tf.clear()
            core.reset()
            out.forget_map_odom()
            self.get_logger().warning(
                f"time jumped back {back_s:.1f} s (image stamps): TF buffer and tracking state cleared"
            )
            self._publish_status()
        return True

    def _on_map(self, msg: PointCloud2) -> None:
        self.stats.tick("points")
        self._map_queue.put("map", msg)  # converted on the map worker: a map can be millions of points

    def _queue_pose(self, source: str, msg: PoseWithCovarianceStamped) -> None:
        self._work_queue.put("initial_pose", (msg, source))  # its TF lookup runs on the worker

    def _on_tf(self, static: bool, msg: Any) -> None:
        for t in msg.transforms:
            parent, child = str(t.header.frame_id), str(t.child_frame_id)
            try:
                self.tf.set(parent, child, stamp_to_ns(t.header.stamp), mt_poses.pose_to_matrix(t), static=static)
            except (ValueError, TransformError) as err:  # a bad transform, or two frames that are not a pair
                self._warn("tf_in", f"transform {parent!r} -> {child!r} ignored: {err}")

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._configured().core.reset()
        self._work_queue.clear("initial_pose")  # a pose sent before the reset is forgotten with it
        if self._work_queue.clear("frame"):
            self.stats.count("frames_reset_discarded")
        self._publish_status()
        response.success, response.message = True, "prior forgotten; state not_initialized"
        self.get_logger().info("reset: " + response.message)
        return response

    def _republish_map_odom(self) -> None:
        if self.active and self._pubs is not None:
            self._pubs.republish_map_odom()

    # --- status and diagnostics ------------------------------------------------------------------------
    def _publish_status(self) -> None:
        if self._pubs is not None and self.core is not None:
            self._pubs.status(self.core.state)

    def _publish_diagnostics(self) -> None:
        if self.core is None:
            return
        p, core, outputs, jobs = self._configured()
        snap = self.stats.snapshot()
        stale_s = diag.stale_age(snap.input_age_s, p.input_timeout_s)
        if stale_s is not None and core.input_stopped():
            self._warn(
                "input_timeout", f"no image for {stale_s:.1f} s (input_timeout_s {p.input_timeout_s:g}): state lost"
            )
            self._publish_status()
        report = diag.report(core, p, snap, self.sync, self._unpaired, jobs.map_stats, self.active, self._workers)
        if report.warning is not None:
            self._warn(*report.warning)
        outputs.diagnostics(report.level, report.message, report.values)


class LocalizerNode(LocalizerLogic, Node):
    """The plain node: configures and activates itself at start-up."""

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        if not self._configure():
            raise SystemExit(1)
        self._activate()


class LifecycleLocalizerNode(LocalizerLogic, LifecycleNode):
    """Managed node: configure loads the model, activate subscribes, deactivate unsubscribes."""

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        answer_invalid_transitions(self, self._warn)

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
    parser = argparse.ArgumentParser(prog="ca_i2p_localizer", description=(__doc__ or "").splitlines()[0])
    help_ = "run as a managed (lifecycle) node: configure loads the model, activate subscribes"
    parser.add_argument("--lifecycle", action="store_true", help=help_)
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
