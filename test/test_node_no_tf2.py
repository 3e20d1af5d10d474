"""Without tf2_msgs (no ROS install and no generated copy) the node warns once and publishes poses only."""
from __future__ import annotations

import os
import subprocess
import sys

from _dds import Peer, dds_env, new_domain, wait_until


def test_missing_tf2_msgs_warns_once_and_keeps_the_pose_outputs(tmp_path):
    hide = tmp_path / "hide" / "tf2_msgs"
    hide.mkdir(parents=True)
    (hide / "__init__.py").write_text("raise ImportError('tf2_msgs hidden by the test')\n")
    domain = new_domain()
    env = dds_env(domain)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path / "hide"), env.get("PYTHONPATH", "")])
    log = tmp_path / "node.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "ca_i2p_ros.localizer"], env=env, stdout=out,
                                stderr=subprocess.STDOUT)
    peer = Peer(domain)
    try:
        wait_until(lambda: peer.node.count_publishers("/ca_i2p_localizer/pose") > 0, 60, "~/pose advertised",
                   peer.spin, proc)
        wait_until(lambda: "tf2_msgs is not installed" in log.read_text(), 30, "the tf2_msgs warning", peer.spin, proc)
        assert log.read_text().count("tf2_msgs is not installed") == 1
        assert peer.node.count_publishers("/tf") == 0
        assert peer.node.count_publishers("/ca_i2p_localizer/pose_with_covariance") == 1
    finally:
        peer.close()
        proc.send_signal(2)
        assert proc.wait(timeout=30) == 0, log.read_text()[-2000:]
