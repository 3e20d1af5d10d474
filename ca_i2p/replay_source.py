"""The bag side of ``ca-i2p replay``: the bag a run reads (a damaged or truncated bag's intact messages),
what a bag holds, its ground truth, the node's processing run on its frames without DDS (``--direct``), and
the record of a run. The DDS side is ``ca_i2p.replay``."""

from __future__ import annotations

import contextlib
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ca_i2p.bag_samples import SampleSync
from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.map_crop import frustum_mask
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.scoring import Result, Truth
from msg_tools.bag_reader import BagReader, lost_text
from msg_tools.errors import BagTruncatedError, MissingTopicError
from msg_tools.topics import CLOUD_TOPIC, GT_TOPIC, IMAGE_TOPIC, INFO_TOPIC, MAP_TOPIC, TF_TOPIC

NODE = "/ca_i2p_localizer"
RECORD_TYPES = {
    f"{NODE}/pose": "geometry_msgs/msg/PoseStamped",
    f"{NODE}/status": "std_msgs/msg/String",
    f"{NODE}/pose_with_covariance": "geometry_msgs/msg/PoseWithCovarianceStamped",
    TF_TOPIC: "tf2_msgs/msg/TFMessage",
    GT_TOPIC: "geometry_msgs/msg/PoseStamped",
}


@dataclass
class ReplaySource:
    """The bag a replay reads (``path``) and what of the recorded bag it lacks (``loss``: {} when intact)."""

    path: Path
    loss: dict
    keep: tempfile.TemporaryDirectory | None = None  # holds the copy; removed when collected or at exit


def replay_source(bag_path, skip_damaged: bool = False) -> ReplaySource:
    """The bag itself when intact. A truncated bag, or a damaged one with ``skip_damaged``, is replayed from a
    temporary copy of its intact messages, so the DDS player and ``--direct`` read the same messages. A
    damaged bag without ``skip_damaged`` raises BagDamagedError (naming the file and the damaged byte)."""
    with BagReader(bag_path, skip_damaged=skip_damaged) as bag:
        bag.verify()
        loss = bag.loss
        if not loss:
            return ReplaySource(Path(bag_path), {})
        keep = tempfile.TemporaryDirectory(prefix="ca_i2p_replay_")
        copy = Path(keep.name) / Path(bag_path).stem
        _copy_messages(bag, copy)
        return ReplaySource(copy, loss, keep)


def _copy_messages(bag: BagReader, path: Path) -> None:
    from msg_tools.bag_writer import BagWriter

    with BagWriter(path, "none") as out:
        topics = _add_topics(bag, out)
        with contextlib.suppress(BagTruncatedError):  # a truncated bag: every message before the cut
            for m in bag.messages(topics, decode=False):
                out.write(m.topic, m.log_time_ns, m.msg)


def _add_topics(bag: BagReader, out) -> list[str]:
    """The bag's readable topics added to ``out`` with their types and QoS (a topic without its channel
    cannot be read); their names."""
    topics = [t for t in bag.topics.values() if t.msgtype]
    for t in topics:
        out.add_topic(t.name, t.msgtype, t.offered_qos[0] if t.offered_qos else None)
    return [t.name for t in topics]


def loss_lines(loss: dict) -> list[str]:
    """The replay summary's lines on what of the bag could not be read."""
    lines = []
    if "chunks_skipped" in loss:
        lost = lost_text(loss["messages_lost_by_topic"] if loss["messages_lost"] is not None else None)
        lines.append(f"  bag      DAMAGED: skipped {loss['chunks_skipped']} chunk(s), lost {lost}")
        lines += [f"           {d}" for d in loss["damage"]]
    if loss.get("truncated"):
        lines.append(f"  bag      TRUNCATED: read {loss['messages_read']} messages; {loss['truncation']}")
    return lines


def bag_layout(bag_path, site=None) -> dict:
    """{"cloud_mode": scan | map, "cloud_topic", "topics" to play, "site"} of a bag written by ``ca-i2p bag
    convert``. With ``site`` (a site folder) the bag's images are registered against the site in map mode:
    its own map or clouds are not played (they stay the partner that pairs the ground truth)."""
    with BagReader(bag_path) as bag:
        topics = bag.topics
        for t in (IMAGE_TOPIC, INFO_TOPIC, GT_TOPIC):
            bag.require(t)
    if CLOUD_TOPIC in topics:
        mode, cloud = "scan", CLOUD_TOPIC
    elif MAP_TOPIC in topics:
        mode, cloud = "map", MAP_TOPIC
    else:
        raise MissingTopicError(f"{bag_path}: neither {CLOUD_TOPIC} (pairs mode) nor {MAP_TOPIC} (map mode) in the bag")
    if site is not None:
        return {"cloud_mode": "map", "cloud_topic": cloud, "topics": [IMAGE_TOPIC, INFO_TOPIC], "site": str(site)}
    return {"cloud_mode": mode, "cloud_topic": cloud, "topics": [IMAGE_TOPIC, INFO_TOPIC, cloud], "site": None}


def ground_truth(bag_path, layout: dict, params: LocalizerParams, site_points=None) -> dict[int, Truth]:
    """stamp -> Truth; the RMSE cloud is the scan, or the map (``site_points`` when given) seen from the true
    pose within the node's range. Frames pair as the node pairs them (its ``sync_slop_s``)."""
    out = {}
    for s in SampleSync(bag_path, cloud_topic=layout["cloud_topic"], slop_s=params.sync_slop_s):
        points = np.asarray(s.points if site_points is None else site_points, dtype=np.float64)
        assert s.T_cloud_cam is not None  # the ground truth topic is one of SampleSync's partners
        if s.from_map or site_points is not None:
            points = points[
                frustum_mask(
                    points, geo.invert(s.T_cloud_cam), s.K, s.camera.width, s.camera.height, params.map_max_range_m, 0.0
                )
            ]
        out[s.stamp_ns] = Truth(s.T_cloud_cam, points, s.cloud_frame)
    return out


@dataclass
class InitialPose:
    """An operator's initial pose for a replay: the camera pose, its frame, its 6x6 covariance there."""

    T_cloud_cam: np.ndarray
    frame_id: str
    covariance: np.ndarray


def initial_pose_from_truth(truth: dict[int, Truth], sigma_m: float, sigma_deg: float) -> InitialPose:
    """The first frame's ground truth as an initial pose with the given spread (``--initial-pose gt``: what
    an operator clicking in RViz would give, more precisely)."""
    if not truth:
        raise ValueError("--initial-pose gt: the bag has no frame with a ground-truth pose")
    first = truth[min(truth)]
    spread = [sigma_m**2] * 3 + [np.deg2rad(sigma_deg) ** 2] * 3
    return InitialPose(first.T_cloud_cam, first.cloud_frame, np.diag(spread))


@dataclass(frozen=True)
class OdometrySpec:
    """``--odometry gt-drift[:TRANS_PCT:ROT_DEG_PER_M]``: odometry made from the ground truth with a seeded
    random-walk drift (``localization.odometry.drifting_odometry``)."""

    drift_pct: float = 2.0
    drift_deg_per_m: float = 1.0
    seed: int = 0

    @classmethod
    def parse(cls, text: str) -> OdometrySpec:
        name, *numbers = text.split(":")
        if name != "gt-drift" or len(numbers) not in (0, 2):
            raise ValueError(f"--odometry {text!r}: expected gt-drift or gt-drift:TRANS_PCT:ROT_DEG_PER_M")
        try:
            values = [float(n) for n in numbers]
        except ValueError:
            raise ValueError(f"--odometry {text!r}: TRANS_PCT and ROT_DEG_PER_M must be numbers") from None
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise ValueError(f"--odometry {text!r}: TRANS_PCT and ROT_DEG_PER_M must be finite and >= 0")
        return cls(values[0], values[1]) if values else cls()

    def noise_parameters(self) -> dict[str, str]:
        """The node's odom_alpha1..4 for this odometry's own noise: its translation error is drift_pct % of the
        distance per axis (alpha3 = that fraction squared), its rotation error drift_deg_per_m per metre
        (alpha2, in rad^2 per m^2); no error grows with rotation alone (alpha1 = alpha4 = 0)."""
        alpha2, alpha3 = np.radians(self.drift_deg_per_m) ** 2, (self.drift_pct / 100.0) ** 2
        return {"odom_alpha1": "0", "odom_alpha2": f"{alpha2:.6g}", "odom_alpha3": f"{alpha3:.6g}", "odom_alpha4": "0"}

    def odometry(self, truth: dict[int, Truth]) -> dict[int, np.ndarray]:
        """stamp -> T_odom_cam for every frame with ground truth."""
        from ca_i2p_core.localization.odometry import drifting_odometry

        stamps = sorted(truth)
        poses = drifting_odometry(
            [truth[s].T_cloud_cam for s in stamps], self.drift_pct, self.drift_deg_per_m, self.seed
        )
        return dict(zip(stamps, poses, strict=True))


def with_odometry_tf(bag_path, odometry: dict[int, np.ndarray], odom_frame: str, out_dir) -> Path:
    """A copy of the bag with /tf holding odom_frame -> the image's frame at each image stamp (written just
    before the image, as a robot's odometry is on /tf before its camera's frame), for the node over DDS."""
    from msg_tools.bag_writer import BagWriter, qos
    from msg_tools.poses import transform_stamped
    from msg_tools.typestore import make, stamp_to_ns

    path = Path(out_dir) / f"{Path(bag_path).name}_odometry"
    with BagReader(bag_path) as bag, BagWriter(path, "none") as out:
        tfs = {}  # image log time -> its TFMessage
        for m in bag.messages([IMAGE_TOPIC]):
            stamp = stamp_to_ns(m.msg.header.stamp)
            if stamp in odometry:
                tf = transform_stamped(odometry[stamp], odom_frame, m.msg.header.frame_id, stamp)
                tfs[m.log_time_ns] = make("tf2_msgs/msg/TFMessage", transforms=[tf])
        topics = _add_topics(bag, out)
        out.add_topic(TF_TOPIC, "tf2_msgs/msg/TFMessage", qos())
        for m in bag.messages(topics, decode=False):
            if m.topic == IMAGE_TOPIC and m.log_time_ns in tfs:
                out.write(TF_TOPIC, m.log_time_ns - 1, tfs[m.log_time_ns])
            out.write(m.topic, m.log_time_ns, m.msg)
    return path


def run_direct(
    bag_path,
    layout: dict,
    params: LocalizerParams,
    initial: InitialPose | None = None,
    odometry: dict[int, np.ndarray] | None = None,
) -> tuple[dict, int, int, list]:
    """The node's processing on every synchronized frame of the bag, in order, in this process, with
    ``initial`` set before the first frame and ``odometry`` (stamp -> T_odom_cam) as the node reads it from
    /tf. Returns (results by stamp, frames played, frames failed, outcomes)."""
    from ca_i2p_core.localization.frame import Frame, camera_image
    from ca_i2p_core.localization.localizer_core import LocalizerCore
    from ca_i2p_core.registrar import Registrar

    core = LocalizerCore(Registrar.from_checkpoint(params.checkpoint or None, device=params.device), params)
    if layout.get("site"):
        core.load_map_file(layout["site"])
    results, failed, played, outcomes, current_map = {}, 0, 0, [], None
    for s in SampleSync(bag_path, cloud_topic=layout["cloud_topic"], slop_s=params.sync_slop_s):
        played += 1
        if s.from_map and not layout.get("site") and s.points is not current_map:
            core.set_map(np.asarray(s.points, dtype=np.float64), s.cloud_frame)
            current_map = s.points
        if initial is not None and played == 1:
            core.set_initial_pose(initial.T_cloud_cam, initial.frame_id, initial.covariance)
        image, K = camera_image(s.image, s.camera, params.rectified)
        frame = Frame(
            s.stamp_ns,
            image,
            K,
            s.camera.width,
            s.camera.height,
            None if s.from_map or layout.get("site") else np.asarray(s.points, dtype=np.float64),
            s.cloud_frame,
            odometry=None if odometry is None else odometry.get(s.stamp_ns),
        )
        start = time.perf_counter()
        out = core.process(frame)
        outcomes.append(out)
        if out.success:
            results[s.stamp_ns] = Result(s.stamp_ns, out.T_cloud_cam, time.perf_counter() - start)
        else:
            failed += 1
    return results, played, failed, outcomes


def _outcome_rows(outcomes: list) -> list:
    """The messages the node would have published for these outcomes (``--direct`` has no node)."""
    from msg_tools.poses import pose_stamped, pose_with_covariance_stamped
    from msg_tools.typestore import make

    rows = []
    for out in outcomes:
        rows.append((f"{NODE}/status", out.stamp_ns, make("std_msgs/msg/String", data=out.state)))
        if out.success:
            rows.append((f"{NODE}/pose", out.stamp_ns, pose_stamped(out.T_cloud_cam, out.cloud_frame, out.stamp_ns)))
            rows.append(
                (
                    f"{NODE}/pose_with_covariance",
                    out.stamp_ns,
                    pose_with_covariance_stamped(out.T_cloud_cam, out.covariance, out.cloud_frame, out.stamp_ns),
                )
            )
    return rows


def write_record(path, bag_path, recorded: list, outcomes: list) -> None:
    """The node's outputs (``recorded`` (topic, stamp, msg) rows from DDS, or ``outcomes`` of ``--direct``)
    beside the bag's ground truth, in one MCAP bag (Foxglove shows both trajectories)."""
    from msg_tools.bag_writer import BagWriter, qos

    rows = list(recorded) + _outcome_rows(outcomes)
    with BagReader(bag_path) as bag:
        gt = [(GT_TOPIC, m.log_time_ns, m.msg) for m in bag.messages([GT_TOPIC], decode=False)]
    rows = sorted(rows + gt, key=lambda r: r[1])
    with BagWriter(path) as out:
        for topic in sorted({r[0] for r in rows}):
            latched = topic.endswith(("pose_with_covariance", "status"))
            out.add_topic(
                topic, RECORD_TYPES[topic], qos(reliable=True, transient_local=latched, depth=1 if latched else 10)
            )
        for topic, stamp, msg in rows:
            out.write(topic, stamp, msg)
