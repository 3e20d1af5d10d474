"""Helpers for the node tests on real DDS: a private domain per test module, the localizer as a
subprocess (stopped with SIGINT), a test-side rclpy node, and waiting for conditions (never sleeps)."""
from __future__ import annotations

import functools
import itertools
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
BAGS = REPO / "bags"
PROFILE = REPO / "config" / "fastdds_profile.xml"
_domains = itertools.count()


def shipped_checkpoint() -> Path:
    """The shipped checkpoint. Accuracy tests hold it to fixed bars on the sample bags; they never skip
    on what the checkpoint says about itself."""
    from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT
    assert DEFAULT_CHECKPOINT.is_file(), f"the package ships {DEFAULT_CHECKPOINT}; it is missing"
    return DEFAULT_CHECKPOINT


def new_domain() -> int:
    """A ROS_DOMAIN_ID unique to this test process (and to each call in it)."""
    return 1 + (os.getpid() * 7 + next(_domains)) % 100


def dds_env(domain: int) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE), OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="ca_i2p_test_log_"))
    return env


def wait_until(condition, timeout: float, what: str, spin=None, proc=None):
    end = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the node exited (code {proc.returncode}) while waiting for {what}")
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        if spin is not None:
            spin(0.05)
        else:
            time.sleep(0.05)


class NodeProcess:
    """``ca_i2p_localizer`` as a subprocess; its log goes to a file the tests read."""

    def __init__(self, domain: int, params: dict, remaps: dict | None = None, lifecycle: bool = False,
                 log_dir: Path | None = None):
        self.log_path = Path(log_dir or tempfile.mkdtemp(prefix="ca_i2p_node_")) / "node.log"
        cmd = [sys.executable, "-m", "ca_i2p_ros.localizer"] + (["--lifecycle"] if lifecycle else []) + ["--ros-args"]
        for k, v in params.items():
            cmd += ["-p", f"{k}:={v}"]
        for k, v in (remaps or {}).items():
            cmd += ["-r", f"{k}:={v}"]
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(cmd, env=dds_env(domain), stdout=self._log, stderr=subprocess.STDOUT)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


class Peer:
    """A test-side rclpy node in its own context (so each module can have its own domain)."""

    def __init__(self, domain: int, name: str = "ca_i2p_test"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE))
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def bag_frames(name: str):
    """The rclpy messages of a sample bag, per image: {topic: message} in time order."""
    from rclpy.serialization import deserialize_message
    from msg_tools.bag_reader import BagReader
    from msg_tools.typestore import message_class
    frames, by_stamp = [], {}
    with BagReader(BAGS / name) as bag:
        types = {t: i.msgtype for t, i in bag.topics.items()}
        for m in bag.messages(decode=False):
            msg = deserialize_message(bytes(m.msg), message_class(types[m.topic], "rclpy"))
            by_stamp.setdefault(m.log_time_ns, {})[m.topic] = msg
    for stamp in sorted(by_stamp):
        frames.append(by_stamp[stamp])
    return frames


def stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@functools.lru_cache(maxsize=None)
def _truth(name: str) -> dict:
    from ca_i2p_core.localization.params import LocalizerParams
    from msg_tools.replay import bag_layout, ground_truth
    return ground_truth(BAGS / name, bag_layout(BAGS / name), LocalizerParams())


def pose_error(pose_msg, bag: str, image_stamp: int) -> tuple[float, float]:
    """(RMSE over the frame's cloud, camera position error) in metres, against the bag's ground truth for
    the image stamped ``image_stamp`` in the bag. "Within 10 cm" is the RMSE, the paper's registration
    criterion and ``ca-i2p replay``'s RR (the same cloud: the scan, or the map seen from the true pose)."""
    from ca_i2p_core import geometry as geo
    from ca_i2p_core.metrics.registration import registration_rmse
    from msg_tools.poses import pose_to_matrix
    truth = _truth(bag)[image_stamp]
    T_gt, T = truth.T_cloud_cam, pose_to_matrix(pose_msg)
    return (registration_rmse(truth.points, geo.invert(T_gt), geo.invert(T)),
            float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3])))
