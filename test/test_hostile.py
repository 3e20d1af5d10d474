"""Hostile cases against a real node over DDS (scan mode, bags/redkitchen_pairs frames).

docs/reliability.md maps every case to its test (some live with the
part they exercise: lifecycle, bags, CLIs, training). Faults that no message can cause (an exception of
another type inside one frame, the worker thread dying) are injected into a node run in this process.
"""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest
from _dds import (
    Peer,
    bag_frames,
    new_domain,
    next_diagnostics,
    shipped_checkpoint,
    stamp_ns,
    wait_until,
    watch_diagnostics,
)
from test_node_scan import (
    CLOUD,
    IMAGE,
    INFO,
    NODE,
    _good_frame,
    _next_stamp,
    _pose,
    _processed,
    _publish,
    _restamped,
    _start,
    _stop,
)

from msg_tools.poses import pose_to_matrix


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    state = _start(tmp_path_factory.mktemp("hostile"), input_timeout_s=0.0) | {"frames": bag_frames("redkitchen_pairs")}
    yield state
    _stop(state)


def _bad_camera_info(env, model: str, d: list) -> tuple[int, dict]:
    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][0], stamp)
    msgs[INFO].distortion_model, msgs[INFO].d = model, [float(x) for x in d]
    return stamp, msgs


def test_case1_a_distortion_opencv_cannot_apply_fails_that_frame_only(env):
    """``distortion_model: foo`` with 2 coefficients stopped the worker for good, silently."""
    stamp, msgs = _bad_camera_info(env, "foo", [0.1, 0.2])
    poses = len(env["got"]["pose"])
    _publish(env, msgs)
    bad = _processed(env, stamp)
    assert "distortion model 'foo' with non-zero coefficients" in bad["last_reason"], bad
    assert len(env["got"]["pose"]) == poses, "a pose was published for the refused frame"
    stamp, good = _good_frame(env)
    assert good["last_reason"] == "" and good["_message"] == "tracking", good
    assert stamp_ns(_pose(env, stamp)) == stamp


def test_case8_different_errors_in_a_row_each_get_their_warning(env):
    """The throttle keyed on a 48-character prefix: five errors gave two log lines."""
    cases = [
        ("rational_polynomial", [0.1, 0.2, 0, 0, 0], "model 'rational_polynomial' takes 8 coefficients, got 5"),
        ("plumb_bob", [0.1, 0.2], "distortion model 'plumb_bob' takes 5 coefficients, got 2"),
        ("plumb_bob", [np.nan, 0, 0, 0, 0], "coefficients [nan, 0.0, 0.0, 0.0, 0.0]: expected finite"),
        ("plumb_bob", [5000.0, 0, 0, 0, 0], "coefficients [5000.0, 0.0, 0.0, 0.0, 0.0]: expected finite"),
        ("equidistant", [0.1, 0.2, 0.3], "distortion model 'equidistant' takes 4 coefficients, got 3"),
    ]
    mark = env["node"].mark()
    for model, d, _ in cases:
        stamp, msgs = _bad_camera_info(env, model, d)
        _publish(env, msgs)
        _processed(env, stamp)
    log = env["node"].log_since(mark)
    missing = [words for _, _, words in cases if words not in log]
    assert not missing, f"warnings swallowed: {missing}\n{log}"


def test_case3_a_2x_image_with_its_k_gives_the_same_pose_or_none(env):
    """A 1280x960 image with K scaled to match was registered 2.24 m off and published as good."""
    shipped_checkpoint()
    stamp, good = _good_frame(env)
    assert good["last_reason"] == "", good
    reference = pose_to_matrix(_pose(env, stamp))
    stamp = _next_stamp(env)
    msgs = _restamped(env["frames"][0], stamp)
    image, info = msgs[IMAGE], msgs[INFO]
    rgb = np.frombuffer(bytes(image.data), np.uint8).reshape(image.height, image.width, 3)
    big = cv2.resize(rgb, (2 * image.width, 2 * image.height), interpolation=cv2.INTER_LINEAR)
    image.height, image.width, image.step = big.shape[0], big.shape[1], big.shape[1] * 3
    image.data = big.tobytes()
    info.height, info.width = big.shape[0], big.shape[1]
    info.k = [2 * v if i in (0, 2, 4, 5) else v for i, v in enumerate(info.k)]
    info.p = [2 * v if i in (0, 2, 5, 6) else v for i, v in enumerate(info.p)]
    _publish(env, msgs)
    out = _processed(env, stamp)
    if out["last_reason"]:
        return  # no pose is an allowed answer; a wrong one is not
    moved = np.linalg.norm(pose_to_matrix(_pose(env, stamp))[:3, 3] - reference[:3, 3])
    assert moved < 0.05, f"the 1280x960 copy is {moved:.3f} m from the 640x480 pose"


# --- injected faults, in this process -------------------------------------------------------------------
@pytest.fixture
def inprocess(tmp_path, monkeypatch):
    """A LocalizerNode in this process, spun on a thread, and a peer publishing the bag's frames."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from ca_i2p_ros import qos
    from ca_i2p_ros.localizer import LocalizerNode

    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path))
    domain = new_domain()
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    params = {"input_qos": "reliable", "tf_mode": "map_camera", "diagnostics_period_s": 0.2, "input_timeout_s": 0.0}
    node = LocalizerNode(
        context=context,
        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
        cli_args=["--ros-args", "-r", f"image:={IMAGE}", "-r", f"camera_info:={INFO}", "-r", f"points:={CLOUD}"],
    )
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    peer = Peer(domain)
    pubs = {
        t: peer.node.create_publisher(c, t, qos.reliable(5))
        for t, c in ((IMAGE, Image), (INFO, CameraInfo), (CLOUD, PointCloud2))
    }
    got = {"pose": [], "diag": watch_diagnostics(peer, NODE)}
    peer.node.create_subscription(PoseStamped, f"{NODE}/pose", got["pose"].append, qos.POSE)
    wait_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 60, "matching", peer.spin)
    state = {"node": node, "peer": peer, "pubs": pubs, "got": got, "frames": bag_frames("redkitchen_pairs"), "next": 0}
    yield state
    peer.close()
    executor.shutdown()
    node.shutdown()
    node.destroy_node()
    context.try_shutdown()


def _send_and_wait(env, stamp_offset: int) -> dict:
    from rclpy.duration import Duration

    stamp = time.time_ns() // 10**9 * 10**9 + stamp_offset * 10**8
    msgs = _restamped(env["frames"][0], stamp)
    for topic in (INFO, *[t for t in msgs if t not in (INFO, IMAGE)], IMAGE):
        if topic in env["pubs"]:
            env["pubs"][topic].publish(msgs[topic])
            assert env["pubs"][topic].wait_for_all_acked(Duration(seconds=30))
    return wait_until(
        lambda: next((d for d in reversed(env["got"]["diag"]) if d["last_stamp_ns"] == str(stamp)), None),
        60,
        "the frame to be processed",
        env["peer"].spin,
    )


def test_case1_an_exception_of_any_type_fails_one_frame_and_the_next_localizes(inprocess):
    env, node = inprocess, inprocess["node"]
    shipped_checkpoint()
    real = node.core.process
    calls = []

    def failing_once(frame):
        calls.append(frame.stamp_ns)
        if len(calls) == 1:
            raise KeyError("injected")  # not a ValueError: the worker used to catch only those
        return real(frame)

    node.core.process = failing_once
    bad = _send_and_wait(env, 1)
    assert bad["last_reason"] == "internal error (KeyError): 'injected'" and bad["frames_failed"] == "1", bad
    good = _send_and_wait(env, 2)
    assert good["last_reason"] == "" and good["frames_localized"] == "1", good
    wait_until(lambda: env["got"]["pose"], 10, "the pose of the frame after the failure", env["peer"].spin)


def test_case1_a_dead_worker_is_reported_as_error(inprocess, monkeypatch):
    env, node = inprocess, inprocess["node"]

    class Stop(BaseException):  # not an Exception: nothing in the worker catches it
        pass

    def dying(timeout=0.5):
        raise Stop

    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the thread's death is the point
    monkeypatch.setattr(node._work_queue, "take", dying)
    wait_until(lambda: not node._workers[0].is_alive(), 10, "the worker to stop")
    diag = next_diagnostics(env["got"]["diag"], env["peer"], None, what="diagnostics after the worker died")
    assert diag["_message"] == "the registration worker thread has stopped: no frame is processed", diag
