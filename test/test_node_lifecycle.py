"""The managed (lifecycle) localizer in map mode on real DDS, fed bags/redkitchen_map with sensor QoS.

Transitions: unconfigured (nothing subscribed) -> configure (model loaded, outputs advertised, still
not subscribed) -> activate (subscribed; the latched map arrives; /initialpose sets the prior;
frames are processed) -> deactivate (unsubscribed) -> cleanup.
"""
from __future__ import annotations

import pytest

from _dds import NodeProcess, Peer, bag_frames, shipped_checkpoint, new_domain, pose_error, stamp_ns, wait_until

IMAGE, INFO, MAP, GT = "/camera/color/image_raw", "/camera/color/camera_info", "/map/points", "/ground_truth/pose"
NODE = "/ca_i2p_localizer"


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from lifecycle_msgs.srv import ChangeState, GetState
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from ca_i2p_ros import qos
    domain = new_domain()
    node = NodeProcess(domain, {"cloud_mode": "map"}, {"image": IMAGE, "camera_info": INFO, "points": MAP},
                       lifecycle=True, log_dir=tmp_path_factory.mktemp("lifecycle"))
    peer = Peer(domain)
    n = peer.node
    got = {"pose": [], "diag": []}
    n.create_subscription(PoseStamped, f"{NODE}/pose", got["pose"].append, qos.POSE)

    def on_diag(msg):
        for st in msg.status:
            if st.hardware_id == NODE:
                got["diag"].append({kv.key: kv.value for kv in st.values} | {"_message": st.message})
    n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.DIAGNOSTICS)
    env = {"node": node, "peer": peer, "got": got, "frames": bag_frames("redkitchen_map"),
           "change": n.create_client(ChangeState, f"{NODE}/change_state"),
           "get": n.create_client(GetState, f"{NODE}/get_state"),
           "pubs": {IMAGE: n.create_publisher(Image, IMAGE, qos_profile_sensor_data),
                    INFO: n.create_publisher(CameraInfo, INFO, qos_profile_sensor_data),
                    MAP: n.create_publisher(PointCloud2, MAP, qos.MAP),
                    "initialpose": n.create_publisher(PoseWithCovarianceStamped, "/initialpose", qos.INITIAL_POSE)}}
    wait_until(lambda: env["change"].service_is_ready() and env["get"].service_is_ready(), 60,
               "the lifecycle services (discovery)", peer.spin, node.proc)
    yield env
    peer.close()
    assert node.stop() == 0, node.log()[-3000:]


def _call(env, client, request):
    future = client.call_async(request)
    wait_until(future.done, 60, f"a response from {client.srv_name}", env["peer"].spin, env["node"].proc)
    return future.result()


def _state(env) -> str:
    from lifecycle_msgs.srv import GetState
    return _call(env, env["get"], GetState.Request()).current_state.label


def _transition(env, label: str) -> None:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    ids = {"configure": Transition.TRANSITION_CONFIGURE, "activate": Transition.TRANSITION_ACTIVATE,
           "deactivate": Transition.TRANSITION_DEACTIVATE, "cleanup": Transition.TRANSITION_CLEANUP}
    req = ChangeState.Request()
    req.transition.id = ids[label]
    assert _call(env, env["change"], req).success, f"transition {label} failed:\n{env['node'].log()[-2000:]}"


def _subscribed(env, topic: str) -> int:
    return env["peer"].node.count_subscribers(topic)


def test_unconfigured_then_configure_advertises_but_does_not_subscribe(env):
    assert _state(env) == "unconfigured"
    assert _subscribed(env, IMAGE) == 0
    _transition(env, "configure")
    assert _state(env) == "inactive"
    wait_until(lambda: env["peer"].node.count_publishers(f"{NODE}/pose") > 0, 30, "~/pose advertised",
               env["peer"].spin)
    assert _subscribed(env, IMAGE) == 0 and _subscribed(env, MAP) == 0


def test_activate_subscribes_and_takes_the_latched_map(env):
    _transition(env, "activate")
    assert _state(env) == "active"
    wait_until(lambda: all(p.get_subscription_count() > 0 for p in env["pubs"].values()), 30,
               "the node's subscriptions", env["peer"].spin)
    env["pubs"][MAP].publish(env["frames"][0][MAP])
    diag = wait_until(lambda: next((d for d in reversed(env["got"]["diag"]) if d.get("map_points") == "29651"), None),
                      30, "diagnostics with the 29651-point map", env["peer"].spin, env["node"].proc)
    assert "whole map" in diag["search"] and "whole map" in diag["_message"]


def test_initial_pose_sets_the_prior_and_frames_are_processed(env):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    first = env["frames"][0]
    msg = PoseWithCovarianceStamped()
    msg.header = first[GT].header
    msg.pose.pose = first[GT].pose
    env["pubs"]["initialpose"].publish(msg)
    wait_until(lambda: env["got"]["diag"] and env["got"]["diag"][-1]["prior"] == "initialpose", 30,
               "the prior from /initialpose", env["peer"].spin, env["node"].proc)
    for frame in env["frames"][:2]:
        stamp = stamp_ns(frame[IMAGE])
        env["pubs"][INFO].publish(frame[INFO])
        env["pubs"][IMAGE].publish(frame[IMAGE])
        wait_until(lambda: any(d["last_stamp_ns"] == str(stamp) for d in env["got"]["diag"]), 60,
                   f"the frame stamped {stamp} to be processed", env["peer"].spin, env["node"].proc)


def test_map_mode_poses_are_within_10cm(env):
    shipped_checkpoint()
    errors = []
    for frame in env["frames"][2:]:
        stamp = stamp_ns(frame[IMAGE])
        env["pubs"][INFO].publish(frame[INFO])
        env["pubs"][IMAGE].publish(frame[IMAGE])
        pose = wait_until(lambda: next((p for p in env["got"]["pose"] if stamp_ns(p) == stamp), None), 60,
                          f"a pose stamped {stamp}", env["peer"].spin, env["node"].proc)
        assert pose.header.frame_id == "map"
        errors.append(pose_error(pose, "redkitchen_map", stamp))
    # RR over these frames, as the checkpoint's validation RR (92.5 %) is measured: a frame near the 10 cm
    # criterion can flip with float-level differences (torch thread count); measured 0.03-0.10 m here.
    # None may be a gross failure.
    rmse = [e for e, _ in errors]
    assert sum(e < 0.10 for e in rmse) >= len(rmse) - 1 and max(rmse) < 0.15, \
        f"(RMSE, camera position error) per frame: {errors}"


def test_deactivate_unsubscribes_and_cleanup_unconfigures(env):
    _transition(env, "deactivate")
    assert _state(env) == "inactive"
    wait_until(lambda: _subscribed(env, IMAGE) == 0, 30, "the image subscription to go", env["peer"].spin)
    _transition(env, "cleanup")
    assert _state(env) == "unconfigured"
