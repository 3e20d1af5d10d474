"""Without tf2_msgs (no ROS install and no generated copy) the node warns once and publishes poses only."""

from __future__ import annotations

import os

from _dds import NodeProcess, Peer, bag_frames, new_domain, stamp_ns, wait_until

NODE = "/ca_i2p_localizer"
WARNING = "tf2_msgs is not installed"


def test_missing_tf2_msgs_warns_once_and_keeps_the_pose_outputs(tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from std_srvs.srv import Trigger

    from ca_i2p_ros import qos

    hide = tmp_path / "hide" / "tf2_msgs"
    hide.mkdir(parents=True)
    (hide / "__init__.py").write_text("raise ImportError('tf2_msgs hidden by the test')\n")
    domain = new_domain()
    pythonpath = os.pathsep.join([str(tmp_path / "hide"), os.environ.get("PYTHONPATH", "")])
    node = NodeProcess(domain, {"input_qos": "reliable"}, log_dir=tmp_path, extra_env={"PYTHONPATH": pythonpath})
    peer = Peer(domain)
    n = peer.node
    try:
        poses: list = []
        n.create_subscription(PoseStamped, f"{NODE}/pose", poses.append, qos.POSE)
        pubs = {
            topic: n.create_publisher(cls, topic, qos.reliable(5))
            for topic, cls in (("/camera_info", CameraInfo), ("/points", PointCloud2), ("/image", Image))
        }
        reset = n.create_client(Trigger, f"{NODE}/reset")
        # the reset service is created after every output: once it is seen, a /tf publisher would be too
        wait_until(
            lambda: reset.service_is_ready() and all(p.get_subscription_count() for p in pubs.values()),
            60,
            "the node's ~/reset service and input subscriptions",
            peer.spin,
            node.proc,
        )
        log = node.log()  # the node's whole life so far: the warning belongs to its start-up
        assert log.count(WARNING) == 1, log
        assert n.count_publishers("/tf") == 0
        assert n.count_publishers(f"{NODE}/pose") == 1 and n.count_publishers(f"{NODE}/pose_with_covariance") == 1

        mark = node.mark()
        frame = bag_frames("redkitchen_pairs")[0]
        for topic, bag_topic in (
            ("/camera_info", "/camera/color/camera_info"),
            ("/points", "/cloud/points"),
            ("/image", "/camera/color/image_raw"),
        ):
            pubs[topic].publish(frame[bag_topic])
            assert pubs[topic].wait_for_all_acked(Duration(seconds=30)), f"{topic} not acknowledged"
        stamp = stamp_ns(frame["/camera/color/image_raw"])
        pose = wait_until(
            lambda: next((p for p in poses if stamp_ns(p) == stamp), None),
            60,
            "a pose for the frame",
            peer.spin,
            node.proc,
        )
        assert pose.header.frame_id == frame["/cloud/points"].header.frame_id
        after = node.log_since(mark)
        assert WARNING not in after and "message failed" not in after, after
    finally:
        peer.close()
        assert node.stop() == 0, node.log()[-2000:]
