"""``ca-i2p replay``: play a bag to a real localizer process over DDS and score what it publishes.

    ca-i2p replay BAG_DIR [--checkpoint CKPT] [--json OUT] [--record OUT_BAG] [--rate R | --fast] [--direct]
                  [--skip-damaged]

The node runs as a subprocess on a private ROS_DOMAIN_ID with loopback-only discovery and
use_sim_time (the player publishes ``/clock``). Poses are matched to ``/ground_truth/pose`` by stamp
and scored by ``ca_i2p_core.localization.scoring`` (RR, RRE, RTE, frame accounting, latency, per-stage
times from the node's /diagnostics). ``--fast`` waits for the node's result after each frame, so nothing
is dropped. ``--direct`` skips DDS and runs the node's processing on the bag's frames
(``ca_i2p.replay_source.run_direct``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ca_i2p.replay_source import (
    NODE,
    InitialPose,
    OdometrySpec,
    bag_layout,
    ground_truth,
    initial_pose_from_truth,
    loss_lines,
    replay_source,
    run_direct,
    with_odometry_tf,
    write_record,
)
from ca_i2p_core.cli.numbers import non_negative_float, positive_float
from ca_i2p_core.config import MetricConfig
from ca_i2p_core.figures import trajectory_figure
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.scoring import Result, format_summary, score, tracking
from msg_tools.bag_reader import BagReader
from msg_tools.errors import BagDamagedError
from msg_tools.topics import IMAGE_TOPIC, INFO_TOPIC, TF_TOPIC

# the Fast DDS profile: in the source tree (editable install), else where setup.py installs config/
_SOURCE_PROFILE = Path(__file__).resolve().parents[1] / "config" / "fastdds_profile.xml"
_INSTALLED_PROFILE = Path(sys.prefix) / "share" / "ca_i2p_ros" / "config" / "fastdds_profile.xml"
PROFILE = _SOURCE_PROFILE if _SOURCE_PROFILE.is_file() else _INSTALLED_PROFILE


class ReplayError(RuntimeError):
    """The run over DDS could not be completed (the node did not start, a result did not come)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory written by `ca-i2p bag convert` (pairs or map mode)")
    parser.add_argument("--checkpoint", default="", help="model checkpoint (default: the shipped one)")
    parser.add_argument(
        "--map",
        metavar="SITE",
        help="register against this site map (`ca-i2p map build`: cloud + keyframes; or a plain map file, "
        "CA-I2P alone) in map mode instead of the bag's own map or clouds; the bag's ground truth must be in "
        "the map's world frame",
    )
    parser.add_argument("--json", help="write the summary JSON here")
    parser.add_argument("--record", help="write the node's outputs and the ground truth into this MCAP bag")
    parser.add_argument(
        "--plot",
        help="PNG of the estimated and true trajectories (default: beside --json / "
        "--record, else <bag name>_trajectories.png)",
    )
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=positive_float, default=1.0, help="playback speed factor (default 1.0)")
    pace.add_argument("--fast", action="store_true", help="pace playback by the node's results: nothing dropped")
    parser.add_argument(
        "--direct",
        action="store_true",
        help="no DDS: call the node's processing function on each frame (deterministic)",
    )
    parser.add_argument(
        "--skip-damaged",
        action="store_true",
        help="step over the bag's damaged MCAP chunks (CRC mismatch) and score the intact messages; "
        "the summary says how many chunks and messages were lost (without it a damaged bag stops the replay)",
    )
    parser.add_argument(
        "--initial-pose",
        choices=("none", "gt"),
        default="none",
        help="gt: send the first frame's ground-truth pose as /initialpose before playback, as an operator "
        "would in RViz (default none: the node starts without a prior)",
    )
    parser.add_argument(
        "--initial-sigma-m", type=non_negative_float, default=0.1, help="--initial-pose: position spread (m)"
    )
    parser.add_argument(
        "--initial-sigma-deg", type=non_negative_float, default=5.0, help="--initial-pose: rotation spread (deg)"
    )
    parser.add_argument(
        "--no-prior",
        action="store_true",
        help="register every frame globally (prior_matching:=false): the prior only crops the map; to "
        "compare with tracking on the same bag",
    )
    parser.add_argument(
        "--odometry",
        metavar="gt-drift[:TRANS_PCT:ROT_DEG_PER_M]",
        help="give the node odometry (odom -> camera on /tf) made from the ground truth with a seeded random-walk "
        "drift, as a wheel odometry would (default 2 %% of the distance and 1 deg per metre), and set the node's "
        "odom_alpha1..4 to that drift's noise (--param odom_alpha*:= overrides them); the summary then scores the "
        "pose held between fixes as last fix + odometry",
    )
    parser.add_argument(
        "--timeout",
        type=positive_float,
        default=120.0,
        help="seconds to wait for the node to start, and for one frame's result",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="extra node parameter (repeatable), e.g. --param min_inliers:=30",
    )


# --- over DDS ---------------------------------------------------------------------------------------------
def _node_command(layout: dict, params: dict) -> list[str]:
    cmd = [sys.executable, "-m", "ca_i2p_ros.localizer", "--ros-args", "-p", "use_sim_time:=true"]
    for name, value in params.items():
        cmd += ["-p", f"{name}:={value}"]
    cmd += ["-r", f"image:={IMAGE_TOPIC}", "-r", f"camera_info:={INFO_TOPIC}", "-r", f"points:={layout['cloud_topic']}"]
    return cmd


def dds_environment(domain_id: int | None = None) -> dict:
    """A private DDS world for the replay and its node: own domain, loopback only, the large-message profile."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id if domain_id is not None else 100 + os.getpid() % 100)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(PROFILE))
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="ca_i2p_replay_log_"))
    return env


class _Collector:
    """The replay's own node: the player plus subscriptions to everything the localizer publishes."""

    def __init__(self, rclpy, bag_path, layout: dict, record: bool):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from std_msgs.msg import String

        from ca_i2p_ros import qos
        from ca_i2p_ros.localizer import TFMessage
        from ca_i2p_ros.player import BagPlayer

        self.rclpy = rclpy
        self.node = rclpy.create_node("ca_i2p_replay")
        self.player = BagPlayer(self.node, bag_path, layout["topics"], IMAGE_TOPIC)
        self.published_at: dict[int, float] = {}
        self.poses: dict[int, Result] = {}
        self.status_count, self.diag = 0, dict[str, str]()
        self.recorded: list[tuple[str, int, object]] | None = [] if record else None
        self.node.create_subscription(PoseStamped, f"{NODE}/pose", self._on_pose, qos.POSE)
        self.node.create_subscription(String, f"{NODE}/status", self._on_status, qos.STATUS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        if record:
            self.node.create_subscription(
                PoseWithCovarianceStamped,
                f"{NODE}/pose_with_covariance",
                lambda m: self._keep(f"{NODE}/pose_with_covariance", m),
                qos.POSE_WITH_COVARIANCE,
            )
            if TFMessage is not None:
                self.node.create_subscription(TFMessage, "/tf", lambda m: self._keep("/tf", m), qos.TF)

    def _keep(self, topic, msg, stamp_ns=None):
        if self.recorded is not None:
            from msg_tools.typestore import stamp_to_ns

            if stamp_ns is None:
                stamp_ns = stamp_to_ns(msg.header.stamp if hasattr(msg, "header") else msg.transforms[0].header.stamp)
            self.recorded.append((topic, stamp_ns, msg))

    def _on_pose(self, msg):
        from msg_tools.poses import pose_to_matrix
        from msg_tools.typestore import stamp_to_ns

        stamp = stamp_to_ns(msg.header.stamp)
        sent = self.published_at.get(stamp)
        self.poses[stamp] = Result(stamp, pose_to_matrix(msg), None if sent is None else time.monotonic() - sent)
        self._keep(f"{NODE}/pose", msg, stamp)

    def _on_status(self, msg):
        self.status_count += 1
        if self.published_at:  # the latched state from before playback is not recorded
            self._keep(f"{NODE}/status", msg, max(self.published_at))

    def _on_diag(self, msg):
        for status in msg.status:
            if status.hardware_id == NODE:
                self.diag = {kv.key: kv.value for kv in status.values}

    def spin(self, seconds: float) -> None:
        self.rclpy.spin_once(self.node, timeout_sec=max(seconds, 0.0))

    def wait(self, condition, timeout: float, what: str, node_proc=None) -> None:
        end = time.monotonic() + timeout
        while not condition():
            if node_proc is not None and node_proc.poll() is not None:
                raise ReplayError(
                    f"the localizer process exited with code {node_proc.returncode} while waiting for {what}"
                )
            if time.monotonic() > end:
                raise ReplayError(f"timed out after {timeout:.0f} s waiting for {what}")
            self.spin(0.05)


def _send_initial_pose(col: _Collector, initial: InitialPose, timeout: float, proc) -> None:
    """/initialpose as RViz sends it, and wait until the node's diagnostics say it is the prior."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from ca_i2p_ros import qos
    from msg_tools.poses import pose_with_covariance_stamped

    pub = col.node.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.INITIAL_POSE)
    col.wait(lambda: pub.get_subscription_count() > 0, timeout, "the localizer to subscribe to /initialpose", proc)
    pub.publish(pose_with_covariance_stamped(initial.T_cloud_cam, initial.covariance, initial.frame_id, 0, "rclpy"))
    col.wait(lambda: col.diag.get("prior") == "initialpose", timeout, "the localizer to take the initial pose", proc)


def run_dds(
    bag_path, layout: dict, node_params: dict, args, initial: InitialPose | None = None, paired: set | None = None
) -> tuple[dict, int, int, list, dict]:
    """Play the bag to a node process. ``paired``: the stamps of the images that pair with their partners
    (the ground truth's frames); the others (a truncated bag's last image without its camera_info) never
    give a result, so the replay does not wait for one."""
    env = dds_environment()
    os.environ.update(
        {
            k: env[k]
            for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_LOG_DIR")
        }
    )
    import rclpy

    proc = subprocess.Popen(_node_command(layout, node_params), env=env)
    rclpy.init()
    col = None
    try:
        col = _Collector(rclpy, bag_path, layout, record=bool(args.record))
        # the latched startup state must be in before playback, or --fast would take it for a frame's result
        col.wait(
            lambda: col.player.matched() and col.node.count_publishers(f"{NODE}/pose") > 0 and col.status_count > 0,
            args.timeout,
            "the localizer to start, subscribe and publish its state",
            proc,
        )
        if layout.get("site"):  # frames before the site is loaded would find no map
            col.wait(lambda: "site_keyframes" in col.diag, args.timeout, "the localizer to load the site map", proc)
        if initial is not None:
            _send_initial_pose(col, initial, args.timeout, proc)

        # --fast: the node publishes one state per processed frame, success or not, after its pose. Frame k's
        # result is the k-th state since startup; counting from the last wait instead would let frame k-1's
        # late state release frame k+1 early, and frame k+1 would then supersede frame k in the node.
        expected = [col.status_count]

        def after_frame(stamp: int) -> None:
            if paired is not None and stamp not in paired:
                return
            expected[0] += 1
            col.wait(
                lambda: col.status_count >= expected[0], args.timeout, f"the result of the frame stamped {stamp}", proc
            )

        def sent(stamp: int) -> None:  # when each image left, for the latency
            col.published_at[stamp] = time.monotonic()

        played = col.player.play(
            rate=args.rate, after_group=after_frame if args.fast else None, spin=col.spin, on_image=sent
        )
        waited = [s for s in played.image_stamps if paired is None or s in paired]
        if waited:
            last = waited[-1]
            col.wait(
                lambda: col.diag.get("last_stamp_ns") == str(last) or last in col.poses,
                args.timeout,
                "the localizer to finish the last frame",
                proc,
            )
        settle = time.monotonic() + 2.5  # one more diagnostics message after the last result
        seen = dict(col.diag)
        while time.monotonic() < settle and col.diag == seen:
            col.spin(0.05)
        failed = int(col.diag.get("frames_failed", 0))
        results = {s: col.poses[s] for s in played.image_stamps if s in col.poses}
        return results, len(played.image_stamps), failed, col.recorded or [], dict(col.diag)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        if col is not None:
            col.player.close()
            col.node.destroy_node()
        rclpy.try_shutdown()


def _params_from_args(args, layout: dict, truth_frame: str = "") -> dict:
    params = {"cloud_mode": layout["cloud_mode"], "input_qos": "reliable"}
    if layout.get("site"):  # poses in the frame the ground truth is in (the site's world frame)
        params |= {"map_path": str(Path(layout["site"]).resolve()), "map_frame": truth_frame}
    if args.no_prior:
        params["prior_matching"] = "false"
    if args.checkpoint:
        params["checkpoint"] = str(Path(args.checkpoint).resolve())
    for item in args.param:
        if ":=" not in item:
            raise ReplayError(f"--param {item!r}: expected NAME:=VALUE")
        name, value = item.split(":=", 1)
        if name not in LocalizerParams.defaults():
            raise ReplayError(f"--param {name}: unknown parameter; expected one of {list(LocalizerParams.defaults())}")
        params[name] = value
    return params


def run(args) -> int:
    bag_path = Path(args.bag)
    scratch = tempfile.TemporaryDirectory(prefix="ca_i2p_replay_")  # --odometry over DDS: the bag with its /tf
    try:
        if args.record and Path(args.record).exists():
            raise ReplayError(f"--record {args.record}: exists already; remove it or choose another path")
        source = replay_source(bag_path, args.skip_damaged)  # the bag, or a copy of its intact messages
        layout = bag_layout(source.path, args.map)
        site_points = None
        if args.map:
            site_points = map_points(args.map)
        params = LocalizerParams.from_strings(_params_from_args(args, layout))
        truth = ground_truth(source.path, layout, params, site_points)
        frames = {t.cloud_frame for t in truth.values()}
        node_params = _params_from_args(args, layout, next(iter(frames), ""))
        spec = OdometrySpec.parse(args.odometry) if args.odometry else None
        if spec:  # the node knows its odometry's noise, as a robot's configuration does; --param overrides it
            node_params = spec.noise_parameters() | node_params
        params = LocalizerParams.from_strings(node_params)  # what the node runs with, --param included
        initial = None
        if args.initial_pose == "gt":
            initial = initial_pose_from_truth(truth, args.initial_sigma_m, args.initial_sigma_deg)
        odometry = spec.odometry(truth) if spec else None
        if args.direct:
            results, played, failed, outcomes = run_direct(source.path, layout, params, initial, odometry)
            recorded, how, diag = list[tuple[str, int, object]](), "direct (no DDS)", dict[str, str]()
        else:
            bag, layout, node_params = _with_odometry(source.path, layout, node_params, odometry, params, scratch.name)
            results, played, failed, recorded, diag = run_dds(bag, layout, node_params, args, initial, set(truth))
            outcomes, how = [], "over DDS, " + ("--fast" if args.fast else f"rate {args.rate:g}")
    except BagDamagedError as err:  # exit 2: the bag's bytes are not what was recorded
        print(f"ca-i2p replay: error: {err}", file=sys.stderr)
        return 2
    except (ReplayError, ValueError, OSError) as err:
        print(f"ca-i2p replay: error: {err}", file=sys.stderr)
        return 1
    summary = score(results, truth, played, failed, MetricConfig(), [o.timings for o in outcomes if o.success])
    summary["tracking"] = tracking(results, truth, odometry, MetricConfig())
    refused = [o for o in outcomes if o.kind == "odometry"] if args.direct else diag.get("frames_refused_odometry")
    if odometry:
        summary["tracking"]["refused_by_odometry"] = len(refused) if isinstance(refused, list) else int(refused or 0)
        fields = [f"odom_alpha{i}" for i in range(1, 5)] + ["odometry_fusion"]
        fields += [f"{source}_fix_sigma_{unit}" for source in ("keyframe", "ca_i2p") for unit in ("m", "deg")]
        summary["tracking"]["odometry_model"] = {name: getattr(params, name) for name in fields}
    # the prior the last frame was registered with ("odometry" when /tf moved it)
    summary["tracking"]["last_prior"] = outcomes[-1].prior if outcomes else diag.get("last_prior", "")
    if diag:
        summary["stages_s"] = stage_times_of(diag)
    if source.loss:
        summary["bag_loss"] = source.loss
    how += "".join(
        [
            ", initial pose: ground truth" if initial is not None else "",
            ", --no-prior" if args.no_prior else "",
            f", odometry {args.odometry}" if odometry else "",
        ]
    )
    where = f"site {Path(args.map).name}, " if args.map else ""
    title = f"ca-i2p replay {bag_path.name} ({where}{layout['cloud_mode']} mode, {how})"
    print("\n".join([format_summary(summary, title), *loss_lines(source.loss)]))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    if args.record:
        write_record(args.record, source.path, recorded, outcomes)
        print(f"recorded the node's outputs and the ground truth into {args.record}")
    plot = args.plot or (
        str(Path(args.record) / "trajectories.png")
        if args.record
        else str(Path(args.json).with_suffix(".png"))
        if args.json
        else f"{bag_path.name}_trajectories.png"
    )
    figure = trajectory_figure(
        plot, {s: r.T_cloud_cam for s, r in results.items()}, {s: t.T_cloud_cam for s, t in truth.items()}, title
    )
    print(f"trajectory plot: {figure}")
    return 0


def _with_odometry(bag, layout: dict, node_params: dict, odometry: dict | None, params: LocalizerParams, scratch: str):
    """(bag, layout, node parameters) to play over DDS: with ``odometry`` a copy of the bag with odom -> camera
    on /tf, played too, and the camera as the node's base frame, so tf_mode auto publishes map -> odom (REP-105)
    and no frame gets two parents."""
    if not odometry:
        return bag, layout, node_params
    with BagReader(bag) as reader:
        camera_frame = str(next(reader.messages([IMAGE_TOPIC])).msg.header.frame_id)
    copy = with_odometry_tf(bag, odometry, params.odom_frame, scratch)
    return copy, {**layout, "topics": [*layout["topics"], TF_TOPIC]}, {**node_params, "base_frame": camera_frame}


def map_points(path) -> object:
    """The points of a site's cloud or of a map file (for the ground truth's RMSE crop); a ValueError
    naming the folder or file otherwise."""
    from ca_i2p_core.localization.map_index import read_map
    from ca_i2p_core.site.format import CLOUD, is_site, read_manifest

    if is_site(path):
        read_manifest(path)
        path = Path(path) / CLOUD
    return read_map(path)[0]


def stage_times_of(diag: dict) -> dict:
    """Per-stage {"median", "p90"} seconds from the node's diagnostics (``time_<stage>_median_s`` / ``_p90_s``)."""
    stages = sorted(
        k[len("time_") : -len("_median_s")] for k in diag if k.startswith("time_") and k.endswith("_median_s")
    )
    return {s: {q: float(diag[f"time_{s}_{q}_s"]) for q in ("median", "p90")} for s in stages}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="ca-i2p replay", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
