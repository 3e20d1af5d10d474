"""The localizer as a real process on real DDS, scan mode, fed frames of bags/redkitchen_pairs.

One node for the module (its own ROS_DOMAIN_ID, loopback discovery): status and diagnostics, bad input
(each followed by a good frame), dropping instead of queueing, reset, and — with the shipped checkpoint —
poses, TF, covariance and the per-stage times. Each test asserts on what changed after its own action
(counters as differences, the log after a mark, diagnostics published after the action), so none
relies on what an earlier test did; the warning about images without camera_info, which only a node
that never had camera_info gives, has a node of its own.
"""

from __future__ import annotations

import copy
import re
import time

import numpy as np
import pytest
from _dds import (
    NodeProcess,
    Peer,
    bag_frames,
    new_domain,
    next_diagnostics,
    pose_error,
    shipped_checkpoint,
    stamp_ns,
    wait_until,
    watch_diagnostics,
)

from ca_i2p_core.registrar import PRIOR_STAGE, STAGES

IMAGE, INFO, CLOUD = "/camera/color/image_raw", "/camera/color/camera_info", "/cloud/points"
NODE = "/ca_i2p_localizer"
S = 1_000_000_000
# test frames get fresh stamps from here on: the wall clock at import (a stamp ahead of the node's clock by
# more than max_future_stamp_s is refused, so fresh stamps must not run ahead of real time)
BASE_STAMP = time.time_ns() // S * S
COUNTERS = (
    "frames_received",
    "frames_localized",
    "frames_failed",
    "frames_dropped",
    "frames_unsynced",
    "frames_bad_input",
)


def _start(log_dir, **params) -> dict:
    """A scan-mode node on a domain of its own, and the test's peer with its publishers and subscriptions."""
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from std_msgs.msg import String

    from ca_i2p_ros import qos

    domain = new_domain()
    node = NodeProcess(
        domain,
        {"input_qos": "reliable", "tf_mode": "map_camera", "diagnostics_period_s": 0.2} | params,
        {"image": IMAGE, "camera_info": INFO, "points": CLOUD},
        log_dir=log_dir,
    )
    peer = Peer(domain)
    n = peer.node
    pubs = {
        IMAGE: n.create_publisher(Image, IMAGE, qos.reliable(5)),
        INFO: n.create_publisher(CameraInfo, INFO, qos.reliable(5)),
        CLOUD: n.create_publisher(PointCloud2, CLOUD, qos.reliable(5)),
        "initialpose": n.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.INITIAL_POSE),
    }
    got = {"pose": [], "status": [], "diag": watch_diagnostics(peer, NODE)}
    n.create_subscription(PoseStamped, f"{NODE}/pose", got["pose"].append, qos.POSE)
    n.create_subscription(String, f"{NODE}/status", lambda m: got["status"].append(m.data), qos.STATUS)
    wait_until(
        lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
        60,
        "the node's subscriptions to match (discovery)",
        peer.spin,
        node.proc,
    )
    # what the node says before any frame: the latched status and its first diagnostics
    wait_until(lambda: got["status"] and got["diag"], 30, "the latched ~/status and /diagnostics", peer.spin, node.proc)
    return {"node": node, "peer": peer, "pubs": pubs, "got": got, "next": 0}


def _stop(env) -> None:
    env["peer"].close()
    assert env["node"].stop() == 0, env["node"].log()[-3000:]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    # input_timeout_s 0: the module's tests pause between frames; test_input_timeout has a node of its own
    state = _start(tmp_path_factory.mktemp("scan"), input_timeout_s=0.0) | {"frames": bag_frames("redkitchen_pairs")}
    yield state
    _stop(state)


@pytest.fixture
def fresh(tmp_path):
    """A node of its own that has received nothing yet (default input_timeout_s)."""
    state = _start(tmp_path) | {"frames": bag_frames("redkitchen_pairs")[:1]}
    yield state
    _stop(state)


def _restamped(msgs: dict, stamp: int) -> dict:
    out = {}
    for topic, msg in msgs.items():
        m = copy.deepcopy(msg)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(stamp, S)
        out[topic] = m
    return out


def _next_stamp(env) -> int:
    env["next"] += 1
    return BASE_STAMP + env["next"] * S // 10


def _publish(env, msgs: dict, topics=(INFO, CLOUD, IMAGE)) -> None:
    """Publish and wait until the node has acknowledged (reliable keep-last would otherwise overwrite)."""
    from rclpy.duration import Duration

    for t in topics:
        if t in msgs:
            env["pubs"][t].publish(msgs[t])
            assert env["pubs"][t].wait_for_all_acked(Duration(seconds=30)), f"{t} not acknowledged by the node"


def _diag(env, predicate=lambda d: True, what: str = "diagnostics", timeout: float = 30) -> dict:
    return next_diagnostics(env["got"]["diag"], env["peer"], env["node"].proc, predicate, timeout, what)


def _processed(env, stamp: int, timeout: float = 60) -> dict:
    """Wait until the node's diagnostics say it finished the frame with this stamp."""
    return wait_until(
        lambda: next((d for d in reversed(env["got"]["diag"]) if d["last_stamp_ns"] == str(stamp)), None),
        timeout,
        f"the node to process the frame stamped {stamp}",
        env["peer"].spin,
        env["node"].proc,
    )


def _pose(env, stamp: int, timeout: float = 10):
    """The pose published for this stamp (it follows the diagnostics that count it within moments)."""
    return wait_until(
        lambda: next((p for p in env["got"]["pose"] if stamp_ns(p) == stamp), None),
        timeout,
        f"a pose stamped {stamp}",
        env["peer"].spin,
        env["node"].proc,
    )


def _counts(diag: dict) -> dict:
    return {k: int(diag[k]) for k in COUNTERS}


def _delta(after: dict, before: dict) -> dict:
    """How the counters changed from ``before`` to ``after`` (diagnostics or counts)."""
    return {k: int(after[k]) - int(before[k]) for k in COUNTERS}


def _idle_counts(env) -> dict:
    """The counters now; every test waits for its frames, so nothing is in flight."""
    return _counts(_diag(env, what="diagnostics before the test's input"))


def _good_frame(env, index: int = 0) -> tuple[int, dict]:
    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][index], stamp)
    _publish(env, msgs)
    return stamp, _processed(env, stamp)


def test_status_is_latched_and_diagnostics_report_the_node(env):
    from std_msgs.msg import String

    from ca_i2p_ros import qos

    got, peer = env["got"], env["peer"]
    first = got["diag"][0]  # the module's node published these before any frame reached it
    assert got["status"][0] == "not_initialized"
    for key in (
        "state",
        "rate_hz",
        "latency_s",
        "inliers",
        "frames_dropped",
        "last_success_age_s",
        "image_rate_hz",
        "camera_info_rate_hz",
        "points_rate_hz",
        *COUNTERS,
    ):
        assert key in first, key
    assert first["state"] == "not_initialized" and first["last_success_age_s"] == "never", first
    assert first["cloud_mode"] == "scan" and first["last_stamp_ns"] == "0", first
    assert set(_counts(first).values()) == {0}, first
    assert "map_points" not in first and "search" not in first, "map-mode keys in scan mode"
    # a subscriber that joins late gets the current state at once (transient local)
    late: list = []
    sub = peer.node.create_subscription(String, f"{NODE}/status", lambda m: late.append(m.data), qos.STATUS)
    try:
        wait_until(lambda: late, 10, "the latched ~/status for a late subscriber", peer.spin, env["node"].proc)
        assert late == [got["status"][-1]]
        assert late[0] == _diag(env)["state"]
    finally:
        peer.node.destroy_subscription(sub)


def test_images_without_camera_info_are_reported(fresh):
    env = fresh
    mark = env["node"].mark()
    stamp0 = _next_stamp(env)
    for k in range(12):  # more than sync_queue_size (10)
        _publish(env, _restamped(env["frames"][0], stamp0 + k * S // 100), topics=(IMAGE,))
    wait_until(
        lambda: "images but nothing yet on" in env["node"].log_since(mark),
        30,
        "the warning about missing camera_info",
        env["peer"].spin,
        env["node"].proc,
    )
    assert (
        "11 images but nothing yet on /camera/color/camera_info, /cloud/points: images are not processed "
        "without them" in env["node"].log_since(mark)
    ), env["node"].log_since(mark)
    diag = _diag(env, lambda d: d["frames_received"] == "12", "diagnostics counting the 12 images")
    # the two oldest fell out of the 10-image queue unpaired; the other ten wait; none was registered
    assert _counts(diag) == dict.fromkeys(COUNTERS, 0) | {"frames_received": 12, "frames_unsynced": 2}, diag
    assert diag["state"] == "not_initialized" and diag["last_stamp_ns"] == "0", diag
    assert not env["got"]["pose"]


def test_camera_info_stamped_far_from_its_images_is_warned_about(fresh):
    """camera_info 5 s off its images: nothing pairs; the node says so in its log and in /diagnostics (WARN)."""
    env = fresh
    mark = env["node"].mark()
    stamp0 = _next_stamp(env)
    for k in range(14):  # more than sync_queue_size (10): images fall out of the queue unpaired
        msgs = _restamped(env["frames"][0], stamp0 + k * S // 10)
        msgs[INFO] = _restamped({INFO: env["frames"][0][INFO]}, stamp0 + k * S // 10 - 5 * S)[INFO]
        _publish(env, msgs)
    diag = _diag(env, lambda d: "images do not pair" in d["_message"], "diagnostics saying the images do not pair")
    # 5 s, or 4.9 s when an image's camera_info came before it and the status went out in between
    away = r"nearest camera_info (5\.0|4\.9)00 s away"
    assert re.search(away, diag["_message"]) and diag["state"] == "not_initialized", diag
    log = env["node"].log_since(mark)
    assert re.search(r"images dropped: images do not pair \(sync_slop_s 0\.02\): " + away, log), log
    assert not env["got"]["pose"]


def _bad_cloud(env, points: np.ndarray) -> dict:
    from msg_tools.pointcloud import numpy_to_cloud

    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][1], stamp)
    msgs[CLOUD] = numpy_to_cloud(points, frame_id="world", stamp_ns=stamp, flavor="rclpy")
    return msgs


def _bad_image(env, encoding: str, width: int, height: int, bytes_per_pixel: int) -> dict:
    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][1], stamp)
    img = msgs[IMAGE]
    img.encoding, img.width, img.height, img.step = encoding, width, height, width * bytes_per_pixel
    img.data = bytes(width * height * bytes_per_pixel)
    return msgs


# case: (make the messages, the warning, whether the frame reaches the worker and becomes the last outcome).
# The node logs one kind of warning at most every WARN_THROTTLE_S: the two clouds with no finite points
# (the same warning) are first and last, and the second waits out the window if the first was too recent.
BAD = {
    "empty cloud": (lambda env: _bad_cloud(env, np.zeros((0, 3))), "no finite points", True),
    "image size differs from camera_info": (
        lambda env: _bad_image(env, "rgb8", 320, 240, 3),
        "image is 320x240 but camera_info says 640x480",
        True,
    ),
    "5M-point cloud": (
        lambda env: _bad_cloud(env, np.random.default_rng(0).uniform(-3, 3, (5_000_000, 3)).astype(np.float32)),
        "point cloud has 5000000 points, more than max_cloud_points",
        True,
    ),
    "unsupported encoding": (
        lambda env: _bad_image(env, "yuv422", 640, 480, 2),
        "unknown image encoding 'yuv422'",
        True,
    ),
    "image stamp 0": (lambda env: _restamped(env["frames"][1], 0), "image with stamp 0.000 s ignored", False),
    "image stamped a minute ahead": (
        lambda env: _restamped(env["frames"][1], time.time_ns() // S * S + 60 * S),
        "ahead of this node's clock ignored",
        False,
    ),
    "cloud of NaNs": (lambda env: _bad_cloud(env, np.full((5000, 3), np.nan)), "no finite points", True),
}


_warned_at: dict[str, float] = {}  # expected warning -> when the test saw it (after the node logged it)


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_reported_and_the_next_good_frame_is_processed(env, case):
    from ca_i2p_core.localization.warn_throttle import WARN_THROTTLE_S

    make, expected, outcome = BAD[case]
    if expected in _warned_at:  # the same warning within the window would be throttled, by design
        wait_until(
            lambda: time.monotonic() > _warned_at[expected] + WARN_THROTTLE_S,
            2 * WARN_THROTTLE_S,
            f"the throttle window of {expected!r} to pass",
            env["peer"].spin,
        )
    before = _diag(env, what="diagnostics before the bad input")  # every test waits for its frames: all counted
    poses_before, mark = len(env["got"]["pose"]), env["node"].mark()
    msgs = make(env)
    _publish(env, msgs)
    wait_until(
        lambda: expected in env["node"].log_since(mark),
        60,
        f"the warning {expected!r}",
        env["peer"].spin,
        env["node"].proc,
    )
    _warned_at[expected] = time.monotonic()
    bad = _diag(env, lambda d: int(d["frames_bad_input"]) > int(before["frames_bad_input"]), "the bad input counted")
    assert _delta(bad, before) == dict.fromkeys(COUNTERS, 0) | {
        "frames_received": 1,
        "frames_failed": 1,
        "frames_bad_input": 1,
    }, bad
    if outcome:  # the frame reached the worker: it is the last outcome, with the reason
        assert bad["last_stamp_ns"] == str(stamp_ns(msgs[IMAGE])) and expected in bad["last_reason"], bad
    else:  # refused on arrival: the last outcome is still the one before
        assert (bad["last_stamp_ns"], bad["last_reason"]) == (before["last_stamp_ns"], before["last_reason"]), bad
    assert len(env["got"]["pose"]) == poses_before, "a pose was published for bad input"

    stamp, good = _good_frame(env)
    assert _delta(good, bad)["frames_received"] == 1 and _delta(good, bad)["frames_bad_input"] == 0, good
    assert good["last_reason"] == "", f"the good frame after {case} was not localized: {good}"
    assert stamp_ns(_pose(env, stamp)) == stamp
    assert all(stamp_ns(p) == stamp for p in env["got"]["pose"][poses_before:]), "a pose for the bad frame"


def test_zero_quaternion_initial_pose_is_refused(env):
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "world"
    msg.pose.pose.orientation.w = 0.0
    mark = env["node"].mark()
    env["pubs"]["initialpose"].publish(msg)
    expected = "/initialpose ignored: geometry_msgs/msg/PoseWithCovarianceStamped: quaternion [0.0, 0.0, 0.0, 0.0] "
    wait_until(
        lambda: expected in env["node"].log_since(mark),
        30,
        "the warning about the zero quaternion",
        env["peer"].spin,
        env["node"].proc,
    )
    assert "has zero (or non-finite) norm" in env["node"].log_since(mark)
    assert "initial pose set" not in env["node"].log_since(mark)
    assert _diag(env)["prior"] != "initialpose", "the refused pose became the prior"
    stamp, diag = _good_frame(env)  # the node goes on
    assert diag["last_reason"] == "" and diag["prior"] != "initialpose", diag


def test_only_the_newest_frame_is_processed_the_rest_are_dropped_and_counted(env):
    before = _idle_counts(env)
    poses_before = len(env["got"]["pose"])
    stamps = [_next_stamp(env) for _ in range(6)]
    for k, stamp in enumerate(stamps):  # far faster than the node registers (~0.5 s a frame)
        _publish(env, _restamped(env["frames"][k % 4], stamp))
    _processed(env, stamps[-1], timeout=90)  # the last frame is never dropped: nothing replaces it
    diag = _diag(env, what="diagnostics after the last frame")  # one that surely counts all six
    delta = _delta(diag, before)
    registered = delta["frames_localized"] + delta["frames_failed"]
    skipped = delta["frames_dropped"] + delta["frames_unsynced"]
    assert delta["frames_received"] == 6 and registered + skipped == 6, delta
    assert skipped >= 3 and delta["frames_bad_input"] == 0, delta
    posed = wait_until(
        lambda: [stamp_ns(p) for p in env["got"]["pose"][poses_before:]] or None,
        10,
        "the poses of the registered frames",
        env["peer"].spin,
    )
    assert len(posed) == delta["frames_localized"] and set(posed) <= set(stamps), (posed, delta)


def test_reset_returns_to_not_initialized(env):
    from std_srvs.srv import Trigger

    n, peer = env["peer"].node, env["peer"]
    if _diag(env)["state"] == "not_initialized":  # run alone or first: get out of not_initialized
        _good_frame(env)
    before = _diag(env)
    assert before["state"] in ("tracking", "lost") and before["prior"] == "last_pose", before
    client = n.create_client(Trigger, f"{NODE}/reset")
    wait_until(lambda: client.service_is_ready(), 30, "the ~/reset service", peer.spin)
    statuses = len(env["got"]["status"])
    future = client.call_async(Trigger.Request())
    wait_until(future.done, 30, "the ~/reset response", peer.spin)
    assert future.result().success
    wait_until(
        lambda: "not_initialized" in env["got"]["status"][statuses:],
        10,
        "~/status not_initialized after the reset",
        peer.spin,
    )
    after = _diag(env)
    assert after["state"] == "not_initialized" and after["prior"] == "none", after
    assert _counts(after) == _counts(before), "a reset is not a frame"


def test_resets_during_frames_keep_the_accounting_exact(env):
    """Frames sent and reset at once (queued, being registered or done): every frame ends in one counter;
    received = localized + failed + dropped + unsynced + reset_discarded."""
    from std_srvs.srv import Trigger

    peer = env["peer"]
    client = peer.node.create_client(Trigger, f"{NODE}/reset")
    wait_until(lambda: client.service_is_ready(), 30, "the ~/reset service", peer.spin)
    keys = (*COUNTERS, "frames_reset_discarded")
    before = _diag(env, what="diagnostics before the frames")
    for k in range(3):
        _publish(env, _restamped(env["frames"][k], _next_stamp(env)))
        future = client.call_async(Trigger.Request())
        wait_until(future.done, 30, "the ~/reset response", peer.spin)

    def settled(d):
        c = {k: int(d[k]) - int(before[k]) for k in keys}
        return (
            c["frames_received"] == 3
            and sum(c[k] for k in keys if k not in ("frames_received", "frames_bad_input")) == 3
        )

    after = _diag(env, settled, "every frame counted once", timeout=60)
    assert int(after["frames_bad_input"]) == int(before["frames_bad_input"]), after


def test_poses_carry_the_image_stamp_and_are_within_10cm_with_tf_and_covariance(env):
    shipped_checkpoint()
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import TFMessage

    n, peer = env["peer"].node, env["peer"]
    tfs: list = []
    tf_sub = n.create_subscription(TFMessage, "/tf", tfs.append, qos.TF)
    wait_until(lambda: tf_sub.get_publisher_count() > 0, 30, "/tf to match", peer.spin, env["node"].proc)
    errors, poses = [], []
    for k, frame in enumerate(env["frames"]):
        stamp = _next_stamp(env)
        msgs = _restamped(frame, stamp)
        _publish(env, msgs)
        diag = _processed(env, stamp)
        assert diag["last_reason"] == "", f"no pose for frame {k}: {diag['last_reason']}"
        pose = _pose(env, stamp)
        assert pose.header.frame_id == msgs[CLOUD].header.frame_id
        poses.append(pose)
        errors.append(pose_error(pose, "redkitchen_pairs", stamp_ns(frame[IMAGE])))
    assert len(errors) == 4
    assert max(rmse for rmse, _ in errors) < 0.10, f"(RMSE, camera position error) per frame: {errors}"

    # map_camera: one transform per pose, map (the cloud's frame) -> the image's frame, the same pose
    for pose in poses:
        tf = wait_until(
            lambda p=pose: next((t.transforms[0] for t in tfs if stamp_ns(t.transforms[0]) == stamp_ns(p)), None),
            10,
            f"/tf stamped {stamp_ns(pose)}",
            peer.spin,
        )
        assert (tf.header.frame_id, tf.child_frame_id) == ("world", "camera_color_optical_frame")
        t, q = tf.transform.translation, tf.transform.rotation
        p, o = pose.pose.position, pose.pose.orientation
        assert np.allclose([t.x, t.y, t.z, q.w, q.x, q.y, q.z], [p.x, p.y, p.z, o.w, o.x, o.y, o.z], atol=1e-9)

    late: list = []
    n.create_subscription(
        PoseWithCovarianceStamped, f"{NODE}/pose_with_covariance", late.append, qos.POSE_WITH_COVARIANCE
    )
    wait_until(lambda: late, 10, "the latched ~/pose_with_covariance for a late subscriber", peer.spin)
    assert len(late) == 1 and stamp_ns(late[0]) == stamp_ns(poses[-1]), "latched: the last pose only"
    cov = np.asarray(late[0].pose.covariance).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)

    # per-stage registration times over the processed frames (the last 100)
    diag = _diag(env, what="diagnostics after the last frame")
    times = {k: v for k, v in diag.items() if k.startswith("time_")}
    for stage in ("pnp", "point_backbone", "total"):
        assert f"time_{stage}_median_s" in times and f"time_{stage}_p90_s" in times, f"{stage}: {sorted(times)}"
    known = (*STAGES, PRIOR_STAGE)  # the prior gate's time once the node tracks
    assert set(times) <= {f"time_{s}_{q}_s" for s in known for q in ("median", "p90")}, sorted(times)
    for key in (k for k in times if k.endswith("_median_s")):
        median, p90 = float(times[key]), float(times[key.replace("_median_s", "_p90_s")])
        assert 0 <= median <= p90, f"{key}: {median}, p90 {p90}"
    for stage in ("pnp", "point_backbone", "total"):  # printed to 0.1 ms: these take far longer
        assert float(times[f"time_{stage}_median_s"]) > 0, times
    assert float(times["time_pnp_median_s"]) < float(times["time_total_median_s"]), times


def test_input_timeout_makes_tracking_lost_and_diagnostics_stale(fresh):
    """Images stop while tracking: after input_timeout_s (2 s, wall clock) the state is lost (latched
    ~/status) and /diagnostics says STALE with the input's age; the next frame tracks again."""
    shipped_checkpoint()
    env = fresh
    stamp, diag = _good_frame(env)
    assert diag["state"] == "tracking", diag
    assert env["got"]["status"][-1] == "tracking"
    stale = _diag(env, lambda d: d["state"] == "lost", "diagnostics after the input timeout", timeout=20)
    assert float(stale["input_age_s"]) > 2.0 and "no image for" in stale["_message"], stale
    wait_until(lambda: env["got"]["status"][-1] == "lost", 10, "~/status lost", env["peer"].spin, env["node"].proc)
    _, again = _good_frame(env)
    assert again["state"] == "tracking" and float(again["input_age_s"]) < 2.0, again


def test_auto_tf_mode_republishes_map_to_odom_future_dated(tmp_path):
    """tf_mode auto (the default) on a robot with odometry: REP-105 map -> odom, republished at
    tf_publish_rate (10 Hz) with stamps transform_tolerance_s (1 s) ahead, composing to the camera pose."""
    shipped_checkpoint()
    from scipy.spatial.transform import Rotation

    from ca_i2p_core import geometry as geo
    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import TFMessage
    from msg_tools.poses import pose_to_matrix, transform_stamped

    env = _start(tmp_path, tf_mode="auto", publish_odometry="true", publish_path="true") | {
        "frames": bag_frames("redkitchen_pairs")[:1]
    }
    try:
        n, peer = env["peer"].node, env["peer"]
        from geometry_msgs.msg import PoseWithCovarianceStamped

        tfs: list = []
        n.create_subscription(TFMessage, "/tf", lambda m: tfs.append((time.time_ns(), m)), qos.TF)
        from nav_msgs.msg import Odometry, Path

        track: dict = {"odometry": [], "path": []}
        n.create_subscription(Odometry, f"{NODE}/odometry", track["odometry"].append, qos.POSE)
        n.create_subscription(Path, f"{NODE}/path", track["path"].append, qos.POSE_WITH_COVARIANCE)
        base_poses: list = []
        n.create_subscription(
            PoseWithCovarianceStamped, f"{NODE}/base_pose_with_covariance", base_poses.append, qos.POSE_WITH_COVARIANCE
        )
        static = n.create_publisher(TFMessage, "/tf_static", qos.TF_STATIC)
        dynamic = n.create_publisher(TFMessage, "/tf", qos.TF)
        camera = env["frames"][0][IMAGE].header.frame_id
        T_base_cam = geo.make_pose(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True).as_matrix(), [0.1, 0, 0.5])
        T_odom_base = geo.make_pose(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [1.0, -2.0, 0.0])
        wait_until(
            lambda: static.get_subscription_count() > 0 and dynamic.get_subscription_count() > 0,
            30,
            "the node's /tf subscriptions",
            peer.spin,
            env["node"].proc,
        )
        static.publish(TFMessage(transforms=[transform_stamped(T_base_cam, "base_link", camera, 0, "rclpy")]))
        stamp = _next_stamp(env)
        dynamic.publish(
            TFMessage(
                transforms=[
                    transform_stamped(T_odom_base, "odom", "base_link", s, "rclpy") for s in (stamp - S, stamp + S)
                ]
            )
        )
        msgs = _restamped(env["frames"][0], stamp)
        _publish(env, msgs)
        pose = _pose(env, stamp, timeout=60)
        first = len(tfs)
        wait_until(lambda: len(tfs) >= first + 15, 10, "republished map -> odom", peer.spin, env["node"].proc)
        got = [(t, m.transforms[0]) for t, m in tfs[first:] if m.transforms[0].child_frame_id == "odom"]
        assert len(got) >= 15 and all(tf.header.frame_id == pose.header.frame_id for _, tf in got)
        span = (got[-1][0] - got[0][0]) / S
        assert 5 <= (len(got) - 1) / span <= 15, f"{len(got)} map -> odom in {span:.2f} s"  # ~10 Hz
        ahead = [(stamp_ns(tf) - t) / S for t, tf in got]
        assert all(0.7 < a < 1.1 for a in ahead), ahead  # future-dated by ~1 s (less the delivery delay)
        T_map_odom = pose_to_matrix(got[-1][1])
        np.testing.assert_allclose(T_map_odom @ T_odom_base @ T_base_cam, pose_to_matrix(pose), atol=1e-4)
        # the robot's pose, as amcl_pose: the camera pose moved by the static base -> camera
        wait_until(lambda: base_poses, 10, "~/base_pose_with_covariance", peer.spin, env["node"].proc)
        base = base_poses[-1]
        assert stamp_ns(base) == stamp and base.header.frame_id == pose.header.frame_id
        np.testing.assert_allclose(pose_to_matrix(base) @ T_base_cam, pose_to_matrix(pose), atol=1e-4)
        cov = np.asarray(base.pose.covariance).reshape(6, 6)
        assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0), cov
        # publish_odometry / publish_path: the same pose as nav_msgs types, the twist marked unknown
        wait_until(lambda: track["odometry"] and track["path"], 10, "~/odometry and ~/path", peer.spin)
        odom, path = track["odometry"][-1], track["path"][-1]
        assert stamp_ns(odom) == stamp and odom.child_frame_id == camera and odom.twist.covariance[0] == -1.0
        np.testing.assert_allclose(pose_to_matrix(odom.pose), pose_to_matrix(pose), atol=1e-6)
        assert len(path.poses) == 1 and stamp_ns(path.poses[0]) == stamp
    finally:
        _stop(env)


def test_auto_tf_mode_never_gives_the_optical_frame_a_second_parent(tmp_path):
    """A camera driver's static camera_link -> optical frame and no odometry: tf_mode auto publishes
    map -> camera_link (the root of the camera's tree), never map -> the optical frame."""
    shipped_checkpoint()
    from scipy.spatial.transform import Rotation

    from ca_i2p_core import geometry as geo
    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import TFMessage
    from msg_tools.poses import pose_to_matrix, transform_stamped

    env = _start(tmp_path, tf_mode="auto") | {"frames": bag_frames("redkitchen_pairs")[:1]}
    try:
        n, peer = env["peer"].node, env["peer"]
        tfs: list = []
        n.create_subscription(TFMessage, "/tf", tfs.append, qos.TF)
        static = n.create_publisher(TFMessage, "/tf_static", qos.TF_STATIC)
        wait_until(lambda: static.get_subscription_count() > 0, 30, "the node's /tf_static", peer.spin)
        camera = env["frames"][0][IMAGE].header.frame_id
        T_link_optical = geo.make_pose(
            Rotation.from_euler("xyz", [-90, 0, -90], degrees=True).as_matrix(), [0, 0.02, 0]
        )
        static.publish(TFMessage(transforms=[transform_stamped(T_link_optical, "camera_link", camera, 0, "rclpy")]))
        stamp = _next_stamp(env)
        _publish(env, _restamped(env["frames"][0], stamp))
        pose = _pose(env, stamp, timeout=60)
        wait_until(lambda: tfs, 10, "the node's /tf", peer.spin, env["node"].proc)
        children = {t.child_frame_id for m in tfs for t in m.transforms}
        assert children == {"camera_link"}, children  # the optical frame keeps its one parent, camera_link
        T_map_link = pose_to_matrix(tfs[-1].transforms[0])
        np.testing.assert_allclose(T_map_link @ T_link_optical, pose_to_matrix(pose), atol=1e-4)
    finally:
        _stop(env)


def test_scan_mode_poses_are_moved_into_the_map_frame_they_claim(tmp_path):
    """map_frame site in scan mode (the sample scans are in world): the pose is T_site_world (static /tf) times
    the pose in the scan's frame, published in site; before that transform exists, no pose (a relabelled one
    would be wrong)."""
    shipped_checkpoint()
    from scipy.spatial.transform import Rotation

    from ca_i2p_core import geometry as geo
    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import TFMessage
    from msg_tools.poses import pose_to_matrix, transform_stamped

    env = _start(tmp_path, map_frame="site", tf_mode="none") | {"frames": bag_frames("redkitchen_pairs")[:1]}
    try:
        n, peer = env["peer"].node, env["peer"]
        frame = env["frames"][0]
        scan_frame = frame[CLOUD].header.frame_id
        mark = env["node"].mark()
        stamp = _next_stamp(env)
        _publish(env, _restamped(frame, stamp))
        wait_until(
            lambda: "map_frame 'site': no transform from the scan's frame 'world'" in env["node"].log_since(mark),
            60,
            "the warning that the scan's frame is not in TF",
            peer.spin,
            env["node"].proc,
        )
        assert not env["got"]["pose"]
        static = n.create_publisher(TFMessage, "/tf_static", qos.TF_STATIC)
        wait_until(lambda: static.get_subscription_count() > 0, 30, "the node's /tf_static", peer.spin)
        T_site_world = geo.make_pose(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [10.0, -3.0, 0.5])
        static.publish(TFMessage(transforms=[transform_stamped(T_site_world, "site", scan_frame, 0, "rclpy")]))
        stamp = _next_stamp(env)
        _publish(env, _restamped(frame, stamp))
        pose = _pose(env, stamp, timeout=60)
        truth = T_site_world @ pose_to_matrix(frame["/ground_truth/pose"].pose)
        assert pose.header.frame_id == "site" and scan_frame == "world"
        assert np.linalg.norm(pose_to_matrix(pose)[:3, 3] - truth[:3, 3]) < 0.15
    finally:
        _stop(env)


def test_stamps_going_back_clear_the_tracking_state(fresh):
    """A bag played again (stamps 5 s back): the TF buffer and the tracker are cleared with a warning, as
    tf2 does on a time jump, and the frame is processed from not_initialized."""
    shipped_checkpoint()
    env = fresh
    stamp, diag = _good_frame(env)
    assert diag["state"] == "tracking", diag
    mark, statuses = env["node"].mark(), len(env["got"]["status"])
    back = stamp - 5 * S
    _publish(env, _restamped(env["frames"][0], back))
    again = _processed(env, back)
    log = env["node"].log_since(mark)
    assert "time jumped back 5.0 s (image stamps): TF buffer and tracking state cleared" in log, log
    assert env["got"]["status"][statuses:][:1] == ["not_initialized"], env["got"]["status"][statuses:]
    assert again["state"] == "tracking", again  # registered anew, without the old state


def test_initial_pose_parameters_set_the_prior_at_activation(tmp_path):
    """set_initial_pose with initial_pose.* (amcl's parameters): the pose of base_frame, here a bare camera
    (tf_mode map_camera, no base -> camera), so base_frame is the camera's REP-103 body frame; applied
    once the first image names the camera frame, with the parameters' spread."""
    env = _start(
        tmp_path,
        input_timeout_s=0.0,
        set_initial_pose=True,
        **{"initial_pose.x": 0.5, "initial_pose.y": -0.25, "initial_pose.z": 1.25, "initial_pose.yaw": 0.3},
        **{"initial_pose.sigma_xy": 0.2},
    )
    try:
        assert _diag(env)["prior"] == "none", "before the first image the camera frame is unknown"
        env["frames"] = bag_frames("redkitchen_pairs")
        mark = env["node"].mark()
        stamp = _next_stamp(env)
        _publish(env, _restamped(env["frames"][0], stamp))
        _processed(env, stamp)
        log = env["node"].log_since(mark)
        assert "initial pose set: camera at [0.5, -0.25, 1.25] in '' (position sigma 0.200 m)" in log, log
    finally:
        _stop(env)
