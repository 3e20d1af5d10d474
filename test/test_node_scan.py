"""The localizer as a real process on real DDS, scan mode, fed frames of bags/redkitchen_pairs.

One node for the module (its own ROS_DOMAIN_ID, loopback discovery); the tests run in order:
status and diagnostics, images without camera_info, bad input (each followed by a good frame),
dropping instead of queueing, reset, and — with the shipped checkpoint — poses, TF and covariance.
"""
from __future__ import annotations

import copy

import numpy as np
import pytest

from _dds import NodeProcess, Peer, bag_frames, shipped_checkpoint, new_domain, pose_error, stamp_ns, wait_until

IMAGE, INFO, CLOUD = "/camera/color/image_raw", "/camera/color/camera_info", "/cloud/points"
NODE = "/ca_i2p_localizer"
S = 1_000_000_000
BASE_STAMP = 1_800_000_000 * S           # test frames get fresh stamps from here on


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from std_msgs.msg import String
    from ca_i2p_ros import qos
    domain = new_domain()
    node = NodeProcess(domain, {"input_qos": "reliable", "tf_mode": "map_camera"},
                       {"image": IMAGE, "camera_info": INFO, "points": CLOUD}, log_dir=tmp_path_factory.mktemp("scan"))
    peer = Peer(domain)
    n = peer.node
    pubs = {IMAGE: n.create_publisher(Image, IMAGE, qos.reliable(5)),
            INFO: n.create_publisher(CameraInfo, INFO, qos.reliable(5)),
            CLOUD: n.create_publisher(PointCloud2, CLOUD, qos.reliable(5)),
            "initialpose": n.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.INITIAL_POSE)}
    got = {"pose": [], "status": [], "diag": []}
    n.create_subscription(PoseStamped, f"{NODE}/pose", got["pose"].append, qos.POSE)
    n.create_subscription(String, f"{NODE}/status", lambda m: got["status"].append(m.data), qos.STATUS)

    def on_diag(msg):
        for st in msg.status:
            if st.hardware_id == NODE:
                got["diag"].append({kv.key: kv.value for kv in st.values} | {"_message": st.message})
    n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.DIAGNOSTICS)
    wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 60,
               "the node's subscriptions to match (discovery)", peer.spin, node.proc)
    state = {"node": node, "peer": peer, "pubs": pubs, "got": got, "frames": bag_frames("redkitchen_pairs"),
             "next": 0}
    yield state
    peer.close()
    assert node.stop() == 0, node.log()[-3000:]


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


def _processed(env, stamp: int, timeout: float = 60) -> dict:
    """Wait until the node's diagnostics say it finished the frame with this stamp."""
    return wait_until(lambda: next((d for d in reversed(env["got"]["diag"]) if d["last_stamp_ns"] == str(stamp)),
                                   None), timeout, f"the node to process the frame stamped {stamp}",
                      env["peer"].spin, env["node"].proc)


def _good_frame(env, index: int = 0) -> tuple[int, dict]:
    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][index], stamp)
    _publish(env, msgs)
    return stamp, _processed(env, stamp)


def test_status_is_latched_and_diagnostics_report_the_node(env):
    got = env["got"]
    wait_until(lambda: got["status"], 20, "the latched ~/status", env["peer"].spin)
    assert got["status"][0] == "not_initialized"
    diag = wait_until(lambda: got["diag"][-1] if got["diag"] else None, 10, "/diagnostics", env["peer"].spin)
    for key in ("state", "rate_hz", "latency_s", "inliers", "frames_dropped", "last_success_age_s",
                "image_rate_hz", "camera_info_rate_hz", "points_rate_hz", "frames_received"):
        assert key in diag
    assert diag["state"] == "not_initialized" and diag["last_success_age_s"] == "never"


def test_images_without_camera_info_are_reported(env):
    stamp0 = _next_stamp(env)
    for k in range(12):                             # more than sync_queue_size
        msgs = _restamped(env["frames"][0], stamp0 + k * S // 100)
        _publish(env, msgs, topics=(IMAGE,))
    wait_until(lambda: "but nothing yet on /camera/color/camera_info" in env["node"].log(), 30,
               "the warning about missing camera_info", env["peer"].spin, env["node"].proc)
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


BAD = {
    "empty cloud": (lambda env: _bad_cloud(env, np.zeros((0, 3))), "no finite points"),
    "cloud of NaNs": (lambda env: _bad_cloud(env, np.full((5000, 3), np.nan)), "no finite points"),
    "5M-point cloud": (lambda env: _bad_cloud(env, np.random.default_rng(0).uniform(-3, 3, (5_000_000, 3))
                                              .astype(np.float32)), "more than max_cloud_points"),
    "image size differs from camera_info": (lambda env: _bad_image(env, "rgb8", 320, 240, 3),
                                            "image is 320x240 but camera_info says 640x480"),
    "unsupported encoding": (lambda env: _bad_image(env, "yuv422", 640, 480, 2), "unknown image encoding 'yuv422'"),
    "image stamp 0": (lambda env: _restamped(env["frames"][1], 0), "image with stamp 0 ignored"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_is_reported_and_the_next_good_frame_is_processed(env, case):
    make, expected = BAD[case]
    poses_before, log_before = len(env["got"]["pose"]), len(env["node"].log())
    _publish(env, make(env))
    wait_until(lambda: expected in env["node"].log()[log_before:], 60, f"the warning {expected!r}",
               env["peer"].spin, env["node"].proc)
    assert len(env["got"]["pose"]) == poses_before, "a pose was published for bad input"
    stamp, diag = _good_frame(env)
    assert not any(stamp_ns(p) != stamp for p in env["got"]["pose"][poses_before:]), "a pose for the bad frame"
    if diag["last_reason"]:                       # processed but not localized: the model's reason, not bad input
        assert expected not in diag["last_reason"]


def test_zero_quaternion_initial_pose_is_refused(env):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "world"
    msg.pose.pose.orientation.w = 0.0
    log_before = len(env["node"].log())
    env["pubs"]["initialpose"].publish(msg)
    wait_until(lambda: "/initialpose ignored" in env["node"].log()[log_before:] and "zero" in env["node"].log(), 30,
               "the warning about the zero quaternion", env["peer"].spin, env["node"].proc)
    _good_frame(env)


def test_only_the_newest_frame_is_processed_the_rest_are_dropped_and_counted(env):
    stamps = [_next_stamp(env) for _ in range(6)]
    for k, stamp in enumerate(stamps):              # far faster than the node registers (~0.5 s a frame)
        _publish(env, _restamped(env["frames"][k % 4], stamp))
    diag = _processed(env, stamps[-1], timeout=90)  # the last frame is never dropped: nothing replaces it
    received = int(diag["frames_received"])
    accounted = sum(int(diag[k]) for k in ("frames_localized", "frames_failed", "frames_dropped", "frames_unsynced"))
    assert accounted == received
    assert int(diag["frames_dropped"]) + int(diag["frames_unsynced"]) >= 3


def test_reset_returns_to_not_initialized(env):
    from std_srvs.srv import Trigger
    n, peer = env["peer"].node, env["peer"]
    client = n.create_client(Trigger, f"{NODE}/reset")
    wait_until(lambda: client.service_is_ready(), 30, "the ~/reset service", peer.spin)
    future = client.call_async(Trigger.Request())
    wait_until(future.done, 30, "the ~/reset response", peer.spin)
    assert future.result().success
    wait_until(lambda: env["got"]["status"] and env["got"]["status"][-1] == "not_initialized", 10,
               "~/status not_initialized after the reset", peer.spin)


def test_poses_carry_the_image_stamp_and_are_within_10cm_with_tf_and_covariance(env):
    shipped_checkpoint()
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import TFMessage
    n, peer, got = env["peer"].node, env["peer"], env["got"]
    tfs = []
    n.create_subscription(TFMessage, "/tf", tfs.append, qos.TF)
    errors = []
    for k, frame in enumerate(env["frames"]):
        stamp = _next_stamp(env)
        msgs = _restamped(frame, stamp)
        _publish(env, msgs)
        _processed(env, stamp)
        pose = next((p for p in got["pose"] if stamp_ns(p) == stamp), None)
        assert pose is not None, f"no pose for frame {k}"
        assert pose.header.frame_id == msgs[CLOUD].header.frame_id
        errors.append(pose_error(pose, "redkitchen_pairs", stamp_ns(frame[IMAGE])))
    assert max(rmse for rmse, _ in errors) < 0.10, f"(RMSE, camera position error) per frame: {errors}"
    wait_until(lambda: any(t.transforms[0].child_frame_id == "camera_color_optical_frame" for t in tfs), 10,
               "/tf map_camera", peer.spin)
    late = []
    n.create_subscription(PoseWithCovarianceStamped, f"{NODE}/pose_with_covariance", late.append,
                          qos.POSE_WITH_COVARIANCE)
    wait_until(lambda: late, 10, "the latched ~/pose_with_covariance for a late subscriber", peer.spin)
    cov = np.asarray(late[0].pose.covariance).reshape(6, 6)
    assert np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)
