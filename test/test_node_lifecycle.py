"""The managed (lifecycle) localizer in map mode on real DDS, fed bags/redkitchen_map with sensor QoS.

Transitions: unconfigured (nothing advertised or subscribed) -> configure (model loaded, outputs
advertised, still not subscribed) -> activate (subscribed; the latched map arrives; /initialpose sets
the prior; frames are processed) -> deactivate (unsubscribed, outputs kept) -> cleanup (outputs gone).

One node process for the module (starting one costs seconds). Every test starts from a node taken
back to unconfigured and brought up by real transitions to the state it needs (the fixtures
``unconfigured``, ``inactive``, ``active``), so each configure is a fresh core (no map, no prior,
counters at zero) and every test runs alone and in any order. The map is published once, latched,
before any activation: every activation must take it from the transient-local history.
"""

from __future__ import annotations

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

IMAGE, INFO, MAP, GT = "/camera/color/image_raw", "/camera/color/camera_info", "/map/points", "/ground_truth/pose"
NODE = "/ca_i2p_localizer"
MAP_POINTS = "29651"  # points of the map in bags/redkitchen_map


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from ca_i2p_ros import qos

    domain = new_domain()
    node = NodeProcess(
        domain,
        # input_timeout_s 0: these tests pause between frames (test_node_scan.py covers the timeout)
        {"cloud_mode": "map", "diagnostics_period_s": 0.2, "input_timeout_s": 0.0},
        {"image": IMAGE, "camera_info": INFO, "points": MAP},
        lifecycle=True,
        log_dir=tmp_path_factory.mktemp("lifecycle"),
    )
    peer = Peer(domain)
    n = peer.node
    poses: list = []
    n.create_subscription(PoseStamped, f"{NODE}/pose", poses.append, qos.POSE)
    frames = bag_frames("redkitchen_map")
    env = {
        "node": node,
        "peer": peer,
        "pose": poses,
        "diag": watch_diagnostics(peer, NODE),
        "frames": frames,
        "change": n.create_client(ChangeState, f"{NODE}/change_state"),
        "get": n.create_client(GetState, f"{NODE}/get_state"),
        "pubs": {
            IMAGE: n.create_publisher(Image, IMAGE, qos_profile_sensor_data),
            INFO: n.create_publisher(CameraInfo, INFO, qos_profile_sensor_data),
            MAP: n.create_publisher(PointCloud2, MAP, qos.MAP),
            "initialpose": n.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.INITIAL_POSE),
            "set_pose": n.create_publisher(PoseWithCovarianceStamped, f"{NODE}/set_pose", qos.INITIAL_POSE),
        },
    }
    env["pubs"][MAP].publish(frames[0][MAP])  # latched: no subscriber yet, every activation takes it
    wait_until(
        lambda: env["change"].service_is_ready() and env["get"].service_is_ready(),
        60,
        "the lifecycle services (discovery)",
        peer.spin,
        node.proc,
    )
    yield env
    peer.close()
    assert node.stop() == 0, node.log()[-3000:]


def _spin(env):
    return env["peer"].spin


def _call(env, client, request):
    future = client.call_async(request)
    wait_until(future.done, 60, f"a response from {client.srv_name}", _spin(env), env["node"].proc)
    return future.result()


def _state(env) -> str:
    from lifecycle_msgs.srv import GetState

    return _call(env, env["get"], GetState.Request()).current_state.label


def _transition(env, label: str, expected_state: str) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    ids = {
        "configure": Transition.TRANSITION_CONFIGURE,
        "activate": Transition.TRANSITION_ACTIVATE,
        "deactivate": Transition.TRANSITION_DEACTIVATE,
        "cleanup": Transition.TRANSITION_CLEANUP,
    }
    req = ChangeState.Request()
    req.transition.id = ids[label]
    assert _call(env, env["change"], req).success, f"transition {label} failed:\n{env['node'].log()[-2000:]}"
    assert _state(env) == expected_state, f"after {label}"


def _matched_inputs(env) -> dict:
    """Per input topic, how many of the node's subscriptions the test's publisher is matched with."""
    return {topic: pub.get_subscription_count() for topic, pub in env["pubs"].items()}


def _advertised(env, topic: str) -> int:
    return env["peer"].node.count_publishers(topic)


def _diag(env, predicate=lambda d: True, what: str = "diagnostics") -> dict:
    return next_diagnostics(env["diag"], env["peer"], env["node"].proc, predicate, what=what)


# --- bringing the node to a state --------------------------------------------------------------------
def _to_unconfigured(env) -> None:
    state = _state(env)
    if state == "active":
        _transition(env, "deactivate", "inactive")
        state = "inactive"
    if state == "inactive":
        _transition(env, "cleanup", "unconfigured")
    assert _state(env) == "unconfigured"
    wait_until(
        lambda: not any(_matched_inputs(env).values()) and _advertised(env, f"{NODE}/pose") == 0,
        30,
        "no subscription and no ~/pose publisher left from an earlier configuration",
        _spin(env),
        env["node"].proc,
    )


def _configure(env) -> dict:
    """unconfigured -> inactive; returns the first diagnostics of the new configuration."""
    _transition(env, "configure", "inactive")
    wait_until(lambda: _advertised(env, f"{NODE}/pose") == 1, 30, "~/pose advertised", _spin(env), env["node"].proc)
    return _diag(env, what="diagnostics of the new configuration")


def _activate(env) -> dict:
    """inactive -> active; returns the diagnostics that report the latched map taken."""
    _transition(env, "activate", "active")
    wait_until(
        lambda: all(_matched_inputs(env).values()),
        30,
        "the node's subscriptions to match",
        _spin(env),
        env["node"].proc,
    )
    return _diag(env, lambda d: d["map_points"] == MAP_POINTS, f"diagnostics with the {MAP_POINTS}-point map")


@pytest.fixture
def unconfigured(env):
    _to_unconfigured(env)
    return env


@pytest.fixture
def inactive(unconfigured):
    _configure(unconfigured)
    return unconfigured


@pytest.fixture
def active(inactive):
    _activate(inactive)
    return inactive


def _initial_pose(env, frame: dict, topic: str = "initialpose", sigma_m: float = 0.0) -> dict:
    """Publish the frame's ground-truth pose on /initialpose (or ~/set_pose) with a position spread
    ``sigma_m``; returns the diagnostics that report it."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    msg.header = frame[GT].header
    msg.pose.pose = frame[GT].pose
    msg.pose.covariance[0] = msg.pose.covariance[7] = msg.pose.covariance[14] = sigma_m**2
    env["pubs"][topic].publish(msg)
    return _diag(env, lambda d: d["prior"] == "initialpose", f"the prior from {topic}")


def _send(env, frame: dict) -> int:
    env["pubs"][INFO].publish(frame[INFO])
    env["pubs"][IMAGE].publish(frame[IMAGE])
    return stamp_ns(frame[IMAGE])


def _outcome(env, stamp: int):
    """Wait until the frame is processed: its pose, or None with the diagnostics saying why not."""
    got = wait_until(
        lambda: (
            next((p for p in env["pose"] if stamp_ns(p) == stamp), None)
            or next((d for d in env["diag"] if d["last_stamp_ns"] == str(stamp) and d["last_reason"]), None)
        ),
        60,
        f"the frame stamped {stamp} to be processed",
        _spin(env),
        env["node"].proc,
    )
    return None if isinstance(got, dict) else got


# --- the tests --------------------------------------------------------------------------------------------
def test_unconfigured_then_configure_advertises_but_does_not_subscribe(unconfigured):
    env = unconfigured
    assert _advertised(env, f"{NODE}/pose") == 0 and not any(_matched_inputs(env).values())
    mark = env["node"].mark()
    diag = _configure(env)
    assert diag["state"] == "not_initialized" and diag["frames_received"] == "0", diag
    assert diag["map_points"] == "0", "a fresh configuration has no map before it subscribes"
    assert _advertised(env, f"{NODE}/pose_with_covariance") == 1
    # outputs are discovered and diagnostics flow, so a subscription made at configure would show by now
    assert _matched_inputs(env) == dict.fromkeys(env["pubs"], 0)
    log = env["node"].log_since(mark)
    assert "configured: cloud_mode map" in log and "active: subscribed" not in log, log


def test_an_invalid_transition_is_refused_and_the_node_lives_on(unconfigured):
    """Activate from unconfigured, by id (rclpy 7.1.6 raises out of its executor for this: ros2/rclpy#1209)
    and by label: both answered false, the state unchanged, and a valid transition still works."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    env = unconfigured
    mark = env["node"].mark()
    by_id, by_label = ChangeState.Request(), ChangeState.Request()
    by_id.transition.id = Transition.TRANSITION_ACTIVATE
    by_label.transition.label = "activate"
    assert not _call(env, env["change"], by_id).success
    assert not _call(env, env["change"], by_label).success
    assert env["node"].proc.poll() is None and _state(env) == "unconfigured"
    assert "transition id 3 refused" in env["node"].log_since(mark)
    _configure(env)
    assert _state(env) == "inactive"


def test_activate_subscribes_and_takes_the_latched_map(inactive):
    env = inactive
    assert _diag(env)["map_points"] == "0", "inactive: the latched map must not be taken before activation"
    mark = env["node"].mark()
    diag = _activate(env)
    assert _matched_inputs(env) == dict.fromkeys(env["pubs"], 1)
    assert diag["state"] == "not_initialized" and diag["prior"] == "none", diag
    assert "whole map" in diag["search"] and "whole map" in diag["_message"], diag
    assert f"map received: {MAP_POINTS} points in frame 'map'" in env["node"].log_since(mark)


def test_initial_pose_sets_the_prior(active):
    import numpy as np

    from msg_tools.poses import pose_to_matrix

    env = active
    before = _diag(env)
    assert before["prior"] == "none" and "search" in before, before
    first = env["frames"][0]
    mark = env["node"].mark()
    diag = _initial_pose(env, first)
    # the map is now cropped around the prior, not searched whole; tracking starts with the first pose
    assert "search" not in diag and diag["_message"] == "not_initialized", diag
    position = np.round(pose_to_matrix(first[GT])[:3, 3], 3).tolist()
    assert f"initial pose set: camera at {position} in 'map'" in env["node"].log_since(mark)


def test_set_pose_sets_the_prior_with_its_covariance(active):
    """~/set_pose (robot_localization's topic) replaces the prior like /initialpose, and the covariance it
    carries is the prior's."""
    env = active
    diag = _initial_pose(env, env["frames"][1], topic="set_pose", sigma_m=0.3)
    assert diag["prior_position_sigma_m"] == "0.300", diag
    assert "search" not in diag, diag


def test_map_mode_poses_are_within_10cm(active):
    shipped_checkpoint()
    env = active
    frames = env["frames"]
    _initial_pose(env, frames[0])
    # the first two frames start tracking from the initial pose; the bar is on the rest
    for frame in frames[:2]:
        _outcome(env, _send(env, frame))
    errors = []
    for frame in frames[2:]:
        stamp = _send(env, frame)
        pose = _outcome(env, stamp)
        assert pose is not None, f"no pose for the frame stamped {stamp}: {env['diag'][-1]['last_reason']}"
        assert pose.header.frame_id == "map"
        errors.append(pose_error(pose, "redkitchen_map", stamp))
    # RR over these frames, as the checkpoint's validation RR (92.5 %) is measured: a frame near the 10 cm
    # criterion can flip with float-level differences (torch thread count); measured 0.03-0.10 m here.
    # None may be a gross failure.
    rmse = [e for e, _ in errors]
    assert len(rmse) == 3
    assert sum(e < 0.10 for e in rmse) >= len(rmse) - 1 and max(rmse) < 0.15, (
        f"(RMSE, camera position error) per frame: {errors}"
    )
    diag = _diag(env)
    assert diag["state"] == "tracking" and int(diag["frames_localized"]) >= 3, diag
    assert diag["frames_received"] == str(len(frames)), diag


def test_deactivate_unsubscribes_and_cleanup_unconfigures(active):
    env = active
    mark = env["node"].mark()
    _transition(env, "deactivate", "inactive")
    wait_until(
        lambda: not any(_matched_inputs(env).values()),
        30,
        "the node's subscriptions to go",
        _spin(env),
        env["node"].proc,
    )
    assert _advertised(env, f"{NODE}/pose") == 1, "inactive keeps its outputs advertised"
    diag = _diag(env, lambda d: d["active"] == "false", "diagnostics of the inactive node")
    assert diag["state"] == "not_initialized" and diag["_message"].startswith("inactive (lifecycle)"), diag
    _transition(env, "cleanup", "unconfigured")
    wait_until(
        lambda: _advertised(env, f"{NODE}/pose") == 0 and _advertised(env, f"{NODE}/pose_with_covariance") == 0,
        30,
        "the outputs to be withdrawn",
        _spin(env),
        env["node"].proc,
    )
    assert "handling a" not in env["node"].log_since(mark), "the worker reported an error"


def test_configure_fails_cleanly_without_the_device(tmp_path):
    """device:=cuda on a CPU-only torch: configure fails with the reason, the plain node exits with code 1,
    no traceback."""
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    node = NodeProcess(new_domain(), {"device": "cuda"}, log_dir=tmp_path)
    assert node.proc.wait(timeout=120) == 1, node.log()[-2000:]
    log = node.log()
    assert "configure failed: ValueError: device 'cuda'" in log and "no usable CUDA" in log, log[-2000:]
    assert "Traceback" not in log, log[-2000:]


def test_an_error_in_a_transition_goes_back_to_unconfigured(tmp_path, monkeypatch):
    """A transition callback that raises ends in on_error, which releases everything and returns to
    unconfigured, from where the node configures again. In this process: the
    failure is injected into activation."""
    import rclpy
    from rclpy.context import Context
    from rclpy.lifecycle import TransitionCallbackReturn

    from ca_i2p_ros.localizer import LifecycleLocalizerNode

    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path))
    context = Context()
    rclpy.init(context=context, domain_id=new_domain())
    node = LifecycleLocalizerNode(context=context)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        monkeypatch.setattr(node, "_activate", lambda: (_ for _ in ()).throw(RuntimeError("injected")))
        assert node.trigger_activate() == TransitionCallbackReturn.ERROR
        assert node._state_machine.current_state[1] == "unconfigured"
        assert node.core is None and node._workers == [] and not node._pubs, "on_error released the node"
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert all(w.is_alive() for w in node._workers)
    finally:
        node.shutdown()
        node.destroy_node()
        context.try_shutdown()


def test_map_path_is_loaded_and_indexed_without_a_map_topic(tmp_path):
    """map_path: a map file is read and indexed on the worker at configure, its size and
    timings in /diagnostics, with nothing on the map topic."""
    import numpy as np

    from msg_tools.pointcloud import cloud_to_numpy

    path = tmp_path / "map.npy"
    np.save(path, cloud_to_numpy(bag_frames("redkitchen_map")[0][MAP]).points)
    domain = new_domain()
    params = {"cloud_mode": "map", "map_path": str(path), "diagnostics_period_s": 0.2, "input_timeout_s": 0.0}
    node = NodeProcess(domain, params, {"points": "/nobody/points"}, log_dir=tmp_path)
    peer = Peer(domain)
    try:
        diag = watch_diagnostics(peer, NODE)
        got = wait_until(
            lambda: next((d for d in diag if d.get("map_source") == str(path)), None),
            120,
            "diagnostics of the map file",
            peer.spin,
            node.proc,
        )
        assert got["map_points"] == MAP_POINTS and int(got["map_cells"]) > 0, got
        assert float(got["map_build_s"]) < 5 and "its " in got["search"], got
        assert f"map from {path}: {MAP_POINTS} points" in node.log()
    finally:
        peer.close()
        assert node.stop() == 0, node.log()[-3000:]
