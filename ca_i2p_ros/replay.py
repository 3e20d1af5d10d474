"""``ca-i2p replay``: play a bag to a real localizer process over DDS and score what it publishes.

    ca-i2p replay BAG_DIR [--checkpoint CKPT] [--json OUT] [--record OUT_BAG] [--rate R | --fast] [--direct]

The node runs as a subprocess on a private ROS_DOMAIN_ID with loopback-only discovery and
use_sim_time (the player publishes ``/clock``). Poses are matched to ``/ground_truth/pose`` by stamp;
RR counts frames whose RMSE over the frame's cloud is below 0.1 m, RRE / RTE are averaged over those.
Frame accounting: every image played is processed (a pose came back), failed (the node processed
it and published no pose) or dropped (never processed: superseded by a newer frame or lost); the
three add up to frames_played. ``--fast`` waits for the node's result after each frame, so nothing
is dropped. ``--direct`` skips DDS and calls the node's processing function on the bag's frames.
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import MetricConfig
from ca_i2p_core.metrics.registration import registration_rmse, rotation_translation_errors
from ca_i2p_core.metrics.report import median_p90
from ca_i2p_ros.map_crop import frustum_mask
from ca_i2p_ros.params import LocalizerParams
from msg_tools.bag_reader import BagReader
from msg_tools.topics import CLOUD_TOPIC, GT_TOPIC, IMAGE_TOPIC, INFO_TOPIC, MAP_TOPIC

# the Fast DDS profile: in the source tree (editable install), else where setup.py installs config/
_SOURCE_PROFILE = Path(__file__).resolve().parents[1] / "config" / "fastdds_profile.xml"
_INSTALLED_PROFILE = Path(sys.prefix) / "share" / "ca_i2p_ros" / "config" / "fastdds_profile.xml"
PROFILE = _SOURCE_PROFILE if _SOURCE_PROFILE.is_file() else _INSTALLED_PROFILE
NODE = "/ca_i2p_localizer"
NS_PER_S = 1_000_000_000


@dataclass
class Result:
    """What came back for one played frame."""
    stamp_ns: int
    T_cloud_cam: np.ndarray | None = None
    latency_s: float | None = None


class ReplayError(RuntimeError):
    pass


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 directory written by `ca-i2p bag convert` (pairs or map mode)")
    parser.add_argument("--checkpoint", default="", help="model checkpoint (default: the shipped one)")
    parser.add_argument("--json", help="write the summary JSON here")
    parser.add_argument("--record", help="write the node's outputs and the ground truth into this MCAP bag")
    parser.add_argument("--plot", help="PNG of the estimated and true trajectories (default: beside --json / "
                        "--record, else <bag name>_trajectories.png)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    pace.add_argument("--fast", action="store_true", help="pace playback by the node's results: nothing dropped")
    parser.add_argument("--direct", action="store_true",
                        help="no DDS: call the node's processing function on each frame (deterministic)")
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="seconds to wait for the node to start, and for one frame's result")
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="extra node parameter (repeatable), e.g. --param min_inliers:=30")


# --- the bag --------------------------------------------------------------------------------------------
def bag_layout(bag_path) -> dict:
    with BagReader(bag_path) as bag:
        topics = bag.topics
        for t in (IMAGE_TOPIC, INFO_TOPIC, GT_TOPIC):
            bag.require(t)
    if CLOUD_TOPIC in topics:
        mode, cloud = "scan", CLOUD_TOPIC
    elif MAP_TOPIC in topics:
        mode, cloud = "map", MAP_TOPIC
    else:
        raise ReplayError(f"{bag_path}: neither {CLOUD_TOPIC} (pairs mode) nor {MAP_TOPIC} (map mode) in the bag")
    return {"cloud_mode": mode, "cloud_topic": cloud, "topics": [IMAGE_TOPIC, INFO_TOPIC, cloud]}


def ground_truth(bag_path, layout: dict) -> dict:
    """stamp -> (T_cloud_cam, the frame's cloud for the RMSE: the scan, or the map seen from the true pose)."""
    from msg_tools.sync import SampleSync
    out = {}
    for s in SampleSync(bag_path, cloud_topic=layout["cloud_topic"]):
        points = np.asarray(s.points, dtype=np.float64)
        if s.from_map:
            points = points[frustum_mask(points, geo.invert(s.T_cloud_cam), s.K, s.camera.width, s.camera.height,
                                         LocalizerParams().map_max_range_m, 0.0)]
        out[s.stamp_ns] = (s.T_cloud_cam, points, s.cloud_frame)
    return out


# --- scoring --------------------------------------------------------------------------------------------
def score(results: dict, truth: dict, played: int, failed: int, cfg: MetricConfig | None = None) -> dict:
    cfg = cfg or MetricConfig()
    processed = [r for r in results.values() if r.T_cloud_cam is not None]
    ok, rre, rte, rmse = 0, [], [], {}
    for r in processed:
        if r.stamp_ns not in truth:
            continue
        T_gt, cloud, _ = truth[r.stamp_ns]
        gt, est = geo.invert(T_gt), geo.invert(r.T_cloud_cam)         # T_cam_cloud, as the metrics take
        rmse[r.stamp_ns] = registration_rmse(cloud, gt, est) if len(cloud) else float("inf")
        if rmse[r.stamp_ns] < cfg.rr_rmse:
            ok += 1
            e_r, e_t = rotation_translation_errors(gt, est)
            rre.append(e_r)
            rte.append(e_t)
    latencies = [r.latency_s for r in processed if r.latency_s is not None]
    dropped = played - len(processed) - failed
    return {
        "frames_played": played, "frames_processed": len(processed), "frames_dropped": dropped,
        "frames_failed": failed,
        "RR": 100.0 * ok / played if played else 0.0,
        "RRE": float(np.mean(rre)) if rre else None, "RTE": float(np.mean(rte)) if rte else None,
        "latency_s": median_p90(latencies),
    }


def format_summary(s: dict, title: str) -> str:
    f = lambda v, spec: "-" if v is None else format(v, spec)   # noqa: E731
    lat = s["latency_s"]
    return "\n".join([
        title,
        f"  frames   played {s['frames_played']}  processed {s['frames_processed']}  dropped {s['frames_dropped']}"
        f"  failed {s['frames_failed']}",
        f"  RR (%)   {s['RR']:.1f}      (RMSE < 0.1 m over the frame's cloud, of the frames played)",
        f"  RRE (deg) {f(s['RRE'], '.2f')}   RTE (m) {f(s['RTE'], '.3f')}   (over registered frames)",
        f"  latency  median {f(lat['median'], '.3f')} s   p90 {f(lat['p90'], '.3f')} s",
    ])


# --- --direct -------------------------------------------------------------------------------------------
def run_direct(bag_path, layout: dict, params: LocalizerParams) -> tuple[dict, int, int, list]:
    from ca_i2p_core.registrar import Registrar
    from msg_tools.sync import SampleSync
    from ca_i2p_ros.processing import Frame, LocalizerCore, undistort
    registrar = Registrar.from_checkpoint(params.checkpoint or None, device=params.device)
    core = LocalizerCore(registrar, params)
    results, failed, played, outcomes, current_map = {}, 0, 0, [], None
    for s in SampleSync(bag_path, cloud_topic=layout["cloud_topic"]):
        played += 1
        if s.from_map and s.points is not current_map:
            core.set_map(np.asarray(s.points, dtype=np.float64), s.cloud_frame)
            current_map = s.points
        frame = Frame(s.stamp_ns, undistort(s.image, s.camera), s.K, s.camera.width, s.camera.height,
                      None if s.from_map else np.asarray(s.points, dtype=np.float64), s.cloud_frame)
        start = time.perf_counter()
        out = core.process(frame)
        outcomes.append(out)
        if out.success:
            results[s.stamp_ns] = Result(s.stamp_ns, out.T_cloud_cam, time.perf_counter() - start)
        else:
            failed += 1
    return results, played, failed, outcomes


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
        from ca_i2p_ros.player import BagPlayer
        from ca_i2p_ros.localizer import TFMessage
        self.rclpy = rclpy
        self.node = rclpy.create_node("ca_i2p_replay")
        self.player = BagPlayer(self.node, bag_path, layout["topics"], IMAGE_TOPIC)
        self.published_at: dict[int, float] = {}
        self.poses: dict[int, Result] = {}
        self.status_count, self.diag = 0, {}
        self.recorded: list[tuple[str, int, object]] = [] if record else None
        self.node.create_subscription(PoseStamped, f"{NODE}/pose", self._on_pose, qos.POSE)
        self.node.create_subscription(String, f"{NODE}/status", self._on_status, qos.STATUS)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        if record:
            self.node.create_subscription(PoseWithCovarianceStamped, f"{NODE}/pose_with_covariance",
                                          lambda m: self._keep(f"{NODE}/pose_with_covariance", m),
                                          qos.POSE_WITH_COVARIANCE)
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
        if self.published_at:           # the latched state from before playback is not recorded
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
                raise ReplayError(f"the localizer process exited with code {node_proc.returncode} while waiting "
                                  f"for {what}")
            if time.monotonic() > end:
                raise ReplayError(f"timed out after {timeout:.0f} s waiting for {what}")
            self.spin(0.05)


def run_dds(bag_path, layout: dict, node_params: dict, args) -> tuple[dict, int, int, list, dict]:
    env = dds_environment()
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                           "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_LOG_DIR")})
    import rclpy
    proc = subprocess.Popen(_node_command(layout, node_params), env=env)
    rclpy.init()
    col = None
    try:
        col = _Collector(rclpy, bag_path, layout, record=bool(args.record))
        # the latched startup state must be in before playback, or --fast would take it for a frame's result
        col.wait(lambda: col.player.matched() and col.node.count_publishers(f"{NODE}/pose") > 0
                 and col.status_count > 0, args.timeout, "the localizer to start, subscribe and publish its state",
                 proc)

        # --fast: the node publishes one state per processed frame, success or not, after its pose. Frame k's
        # result is the k-th state since startup; counting from the last wait instead would let frame k-1's
        # late state release frame k+1 early, and frame k+1 would then supersede frame k in the node.
        expected = [col.status_count]

        def after_frame(stamp: int) -> None:
            expected[0] += 1
            col.wait(lambda: col.status_count >= expected[0], args.timeout,
                     f"the result of the frame stamped {stamp}", proc)

        def sent(stamp: int) -> None:                 # when each image left, for the latency
            col.published_at[stamp] = time.monotonic()

        played = col.player.play(rate=args.rate, after_group=after_frame if args.fast else None, spin=col.spin,
                                 on_image=sent)
        last = played.image_stamps[-1] if played.image_stamps else 0
        col.wait(lambda: col.diag.get("last_stamp_ns") == str(last) or last in col.poses, args.timeout,
                 "the localizer to finish the last frame", proc)
        settle = time.monotonic() + 2.5                 # one more diagnostics message after the last result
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


# --- outputs ----------------------------------------------------------------------------------------------
def write_record(path, bag_path, recorded: list, outcomes: list, truth: dict) -> None:
    """The node's outputs beside the ground truth, in one MCAP bag (Foxglove shows both trajectories)."""
    from msg_tools.bag_writer import BagWriter, qos
    from msg_tools.poses import pose_stamped, pose_with_covariance_stamped
    from msg_tools.typestore import make
    from msg_tools.topics import GT_TOPIC
    rows = list(recorded)
    for out in outcomes:                           # --direct: build the messages the node would publish
        rows.append((f"{NODE}/status", out.stamp_ns, make("std_msgs/msg/String", data=out.state)))
        if out.success:
            rows.append((f"{NODE}/pose", out.stamp_ns, pose_stamped(out.T_cloud_cam, out.cloud_frame, out.stamp_ns)))
            rows.append((f"{NODE}/pose_with_covariance", out.stamp_ns, pose_with_covariance_stamped(
                out.T_cloud_cam, out.covariance, out.cloud_frame, out.stamp_ns)))
    types = {f"{NODE}/pose": "geometry_msgs/msg/PoseStamped", f"{NODE}/status": "std_msgs/msg/String",
             f"{NODE}/pose_with_covariance": "geometry_msgs/msg/PoseWithCovarianceStamped",
             "/tf": "tf2_msgs/msg/TFMessage", GT_TOPIC: "geometry_msgs/msg/PoseStamped"}
    with BagReader(bag_path) as bag:
        gt = [(GT_TOPIC, m.log_time_ns, m.msg) for m in bag.messages([GT_TOPIC], decode=False)]
    rows = sorted(rows + gt, key=lambda r: r[1])
    with BagWriter(path) as out:
        for topic in sorted({r[0] for r in rows}):
            latched = topic.endswith(("pose_with_covariance", "status"))
            out.add_topic(topic, types[topic], qos(reliable=True, transient_local=latched, depth=1 if latched else 10))
        for topic, stamp, msg in rows:
            out.write(topic, stamp, msg)


def plot_trajectories(path, results: dict, truth: dict, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    stamps = sorted(truth)
    gt = np.array([truth[s][0][:3, 3] for s in stamps])
    est = np.array([results[s].T_cloud_cam[:3, 3] for s in stamps if s in results]).reshape(-1, 3)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (i, j, names) in zip(axes, [(0, 1, "xy"), (0, 2, "xz")]):
        ax.plot(gt[:, i], gt[:, j], "-o", color="tab:green", ms=3, label="ground truth")
        if len(est):
            ax.plot(est[:, i], est[:, j], "x", color="tab:red", ms=6, label="localizer")
        ax.set_xlabel(f"{names[0]} (m)")
        ax.set_ylabel(f"{names[1]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _params_from_args(args, layout: dict) -> dict:
    params = {"cloud_mode": layout["cloud_mode"], "input_qos": "reliable"}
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


def _typed(params: dict) -> LocalizerParams:
    defaults = LocalizerParams.defaults()
    typed = {k: type(defaults[k])(v) if not isinstance(defaults[k], bool) else str(v).lower() == "true"
             for k, v in params.items()}
    return LocalizerParams(**typed).validate()


def run(args) -> int:
    bag_path = Path(args.bag)
    try:
        if args.record and Path(args.record).exists():
            raise ReplayError(f"--record {args.record}: exists already; remove it or choose another path")
        layout = bag_layout(bag_path)
        node_params = _params_from_args(args, layout)
        truth = ground_truth(bag_path, layout)
        if args.direct:
            results, played, failed, outcomes = run_direct(bag_path, layout, _typed(node_params))
            recorded, how = [], "direct (no DDS)"
        else:
            results, played, failed, recorded, _ = run_dds(bag_path, layout, node_params, args)
            outcomes, how = [], "over DDS, " + ("--fast" if args.fast else f"rate {args.rate:g}")
    except (ReplayError, ValueError, OSError) as err:
        print(f"ca-i2p replay: error: {err}", file=sys.stderr)
        return 1
    summary = score(results, truth, played, failed)
    title = f"ca-i2p replay {bag_path.name} ({layout['cloud_mode']} mode, {how})"
    print(format_summary(summary, title))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n")
    if args.record:
        write_record(args.record, bag_path, recorded, outcomes, truth)
        print(f"recorded the node's outputs and the ground truth into {args.record}")
    plot = args.plot or (str(Path(args.record) / "trajectories.png") if args.record else
                         str(Path(args.json).with_suffix(".png")) if args.json else f"{bag_path.name}_trajectories.png")
    print(f"trajectory plot: {plot_trajectories(plot, results, truth, title)}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="ca-i2p replay", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
