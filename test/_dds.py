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
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE),
        OMP_NUM_THREADS="1",
        PYTHONUNBUFFERED="1",
    )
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
    """``ca_i2p_localizer`` as a subprocess; its log goes to a file the tests read.

    A log check looks only at what was written after the action that should cause it:
    ``mark = node.mark()`` before the action, ``node.log_since(mark)`` after."""

    def __init__(
        self,
        domain: int,
        params: dict,
        remaps: dict | None = None,
        lifecycle: bool = False,
        log_dir: Path | None = None,
        extra_env: dict | None = None,
        executable: list[str] | None = None,
    ):
        """``executable``: how to start the node (default: this interpreter's ``-m ca_i2p_ros.localizer``)."""
        self.log_path = Path(log_dir or tempfile.mkdtemp(prefix="ca_i2p_node_")) / "node.log"
        cmd = executable or [sys.executable, "-m", "ca_i2p_ros.localizer"]
        cmd = cmd + (["--lifecycle"] if lifecycle else []) + ["--ros-args"]
        for k, v in params.items():
            cmd += ["-p", f"{k}:={v}"]
        for k, v in (remaps or {}).items():
            cmd += ["-r", f"{k}:={v}"]
        with open(self.log_path, "wb") as log:  # the child writes it; the test reads the file
            self.proc = subprocess.Popen(
                cmd, env=dds_env(domain) | (extra_env or {}), stdout=log, stderr=subprocess.STDOUT
            )

    def log(self) -> str:
        """The whole log (for failure messages)."""
        return self.log_path.read_bytes().decode(errors="replace")

    def mark(self) -> int:
        """Where the log ends now: pass it to ``log_since`` after the action."""
        return self.log_path.stat().st_size

    def log_since(self, mark: int) -> str:
        return self.log_path.read_bytes()[mark:].decode(errors="replace")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


TEST_WRITER = """  <data_writer profile_name="ca_i2p_test_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
"""


@functools.cache
def peer_profile() -> Path:
    """The shipped Fast DDS profile, plus a 50 ms heartbeat for the test's own writers. A reliable
    writer learns that a reader has a sample (``wait_for_all_acked``) from the reader's acknowledgement,
    which Fast DDS asks for with every heartbeat: every 3 s by default, so each acknowledged publish
    took 3 s. The node under test keeps the shipped profile."""
    text = PROFILE.read_text()
    assert text.count("</profiles>") == 1, f"{PROFILE}: expected one <profiles> element"
    path = Path(tempfile.mkdtemp(prefix="ca_i2p_dds_")) / "peer_profile.xml"
    path.write_text(text.replace("</profiles>", TEST_WRITER + "</profiles>"))
    return path


class Peer:
    """A test-side rclpy node in its own context (so each module can have its own domain), with the
    ``peer_profile``."""

    def __init__(self, domain: int, name: str = "ca_i2p_test"):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", FASTRTPS_DEFAULT_PROFILES_FILE=str(peer_profile()))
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


def watch_diagnostics(peer: Peer, hardware_id: str) -> list[dict]:
    """Subscribe to /diagnostics; returns the list each status of ``hardware_id`` is appended to, in
    arrival order, as {key: value} plus ``_message`` and ``_stamp_ns`` (the array's header stamp: when
    the node published it, on the system clock)."""
    from diagnostic_msgs.msg import DiagnosticArray

    from ca_i2p_ros import qos

    got: list[dict] = []

    def on_diag(msg):
        stamp = stamp_ns(msg)
        for st in msg.status:
            if st.hardware_id == hardware_id:
                got.append({kv.key: kv.value for kv in st.values} | {"_message": st.message, "_stamp_ns": stamp})

    peer.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.DIAGNOSTICS)
    return got


def next_diagnostics(
    diag: list[dict], peer: Peer, proc, predicate=lambda d: True, timeout: float = 30, what: str = "diagnostics"
) -> dict:
    """The first diagnostics status published after this call that satisfies ``predicate`` (by its
    stamp, not its arrival: one published earlier may still be waiting for the test to spin)."""
    since = time.time_ns()
    return wait_until(
        lambda: next((d for d in diag if d["_stamp_ns"] >= since and predicate(d)), None),
        timeout,
        f"{what}, published after now",
        peer.spin,
        proc,
    )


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


@functools.cache
def _truth(name: str) -> dict:
    from ca_i2p.replay_source import bag_layout, ground_truth
    from ca_i2p_core.localization.params import LocalizerParams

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
    return (
        registration_rmse(truth.points, geo.invert(T_gt), geo.invert(T)),
        float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3])),
    )
