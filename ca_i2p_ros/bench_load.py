"""The localizer under sustained load: images at 30 Hz for 60 s over real DDS.

Starts ``ca_i2p_localizer`` (scan mode, sensor-data QoS, the shipped checkpoint) as a process on its
own ROS_DOMAIN_ID and plays the frames of bags/redkitchen_pairs to it in a loop, each image with its
camera_info and scan cloud, restamped to the wall clock. Every ``--every`` seconds it prints the
node's resident memory (from /proc), processing rate and latency (from /diagnostics); at the end,
once the node is idle, it checks the accounting identity

    frames_received = localized + failed + dropped + unsynced + reset_discarded

    ca-i2p bench load [--rate 30] [--seconds 60] [--every 5] [--bag bags/redkitchen_pairs]
"""

from __future__ import annotations

import argparse
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ca_i2p_core.cli.numbers import positive_float
from msg_tools.bag_reader import BagReader

ROOT = Path(__file__).resolve().parents[1]
BAG = ROOT / "bags" / "redkitchen_pairs"
IMAGE, INFO, CLOUD = "/camera/color/image_raw", "/camera/color/camera_info", "/cloud/points"
NODE = "/ca_i2p_localizer"
COUNTS = ("frames_localized", "frames_failed", "frames_dropped", "frames_unsynced", "frames_reset_discarded")


def frames(bag_path: str) -> list[dict]:
    """The bag's messages per image as CDR bytes: [{topic: bytes}] in time order."""
    groups: dict = {}
    with BagReader(bag_path) as bag:
        for m in bag.messages([IMAGE, INFO, CLOUD], decode=False):
            groups.setdefault(m.log_time_ns, {})[m.topic] = bytes(m.msg)
    return [groups[t] for t in sorted(groups) if len(groups[t]) == 3]


def restamped(cdr: bytes, stamp_ns: int) -> bytes:
    """A CDR message whose first field is a std_msgs/Header, with its stamp replaced (no decode)."""
    out = bytearray(cdr)
    struct.pack_into("<iI" if cdr[1] == 1 else ">iI", out, 4, stamp_ns // 10**9, stamp_ns % 10**9)
    return bytes(out)


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def start_node(domain: int, log: Path) -> subprocess.Popen:
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(ROOT / "config" / "fastdds_profile.xml"),
        ROS_LOG_DIR=tempfile.mkdtemp(prefix="bench_load_"),
    )
    params = {"tf_mode": "map_camera", "diagnostics_period_s": 1.0, "input_timeout_s": 0.0}
    cmd = [sys.executable, "-m", "ca_i2p_ros.localizer", "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    cmd += ["-r", f"image:={IMAGE}", "-r", f"camera_info:={INFO}", "-r", f"points:={CLOUD}"]
    return subprocess.Popen(cmd, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)


class Peer:
    def __init__(self, domain: int):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image, PointCloud2

        from ca_i2p_ros import qos

        os.environ.update(
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            FASTRTPS_DEFAULT_PROFILES_FILE=str(ROOT / "config" / "fastdds_profile.xml"),
        )
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_load", context=self.context)
        types = {IMAGE: Image, INFO: CameraInfo, CLOUD: PointCloud2}
        self.pubs = {t: self.node.create_publisher(c, t, qos_profile_sensor_data) for t, c in types.items()}
        self.diag: dict = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.hardware_id == NODE:
                self.diag = {kv.key: kv.value for kv in st.values}

    def spin(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def wait(self, condition, timeout: float, what: str, proc: subprocess.Popen) -> None:
        end = time.monotonic() + timeout
        while not condition():
            if proc.poll() is not None:
                raise SystemExit(f"the node exited (code {proc.returncode}) while waiting for {what}")
            if time.monotonic() > end:
                raise SystemExit(f"timed out after {timeout:.0f} s waiting for {what}")
            self.spin(0.05)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def play(peer: Peer, proc: subprocess.Popen, data: list[dict], args) -> tuple[int, list]:
    rows, sent = [], 0
    start = time.monotonic()
    next_row = start + args.every
    while time.monotonic() - start < args.seconds:
        stamp = time.time_ns()
        for topic in (INFO, CLOUD, IMAGE):  # the image last: it is what the node pairs on
            peer.pubs[topic].publish(restamped(data[sent % len(data)][topic], stamp))
        sent += 1
        due = start + sent / args.rate
        while time.monotonic() < due:
            peer.spin(max(0.0, min(0.005, due - time.monotonic())))
        if time.monotonic() >= next_row:
            d = peer.diag
            rows.append(
                (
                    time.monotonic() - start,
                    rss_mb(proc.pid),
                    d.get("rate_hz", "?"),
                    d.get("latency_median_s", "?"),
                    d.get("time_total_median_s", "?"),
                )
            )
            t, rss, hz, latency, total = rows[-1]
            print(f"  t {t:5.0f} s  rss {rss:6.0f} MB  processed {hz} Hz  latency median {latency} s  reg. {total} s")
            next_row += args.every
    return sent, rows


def settle(peer: Peer, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until the node is idle: its counters unchanged over two diagnostics periods."""
    deadline, previous = time.monotonic() + timeout, None
    while True:
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            peer.spin(0.05)
        counts = {k: peer.diag.get(k) for k in ("frames_received", *COUNTS)}
        if counts == previous:
            return
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit("the node did not go idle after the load")
        previous = counts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=positive_float, default=30.0, help="images per second")
    parser.add_argument("--seconds", type=positive_float, default=60.0)
    parser.add_argument("--every", type=positive_float, default=5.0, help="seconds between table rows")
    parser.add_argument("--bag", default=str(BAG), help="a scan-mode bag of `ca-i2p bag convert` (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    data = frames(args.bag)
    domain = 150 + os.getpid() % 50
    log = Path(tempfile.mkdtemp(prefix="bench_load_")) / "node.log"
    proc = start_node(domain, log)
    peer = Peer(domain)
    try:
        peer.wait(lambda: all(p.get_subscription_count() for p in peer.pubs.values()), 120, "matching", proc)
        peer.wait(lambda: bool(peer.diag), 60, "the node's diagnostics", proc)
        rss_idle = rss_mb(proc.pid)
        print(f"node ready (log {log}): {rss_idle:.0f} MB resident; {len(data)} frames looped at {args.rate:g} Hz")
        sent, rows = play(peer, proc, data, args)
        settle(peer, proc)
        d = peer.diag
        received = int(d["frames_received"])
        parts = {k: int(d[k]) for k in COUNTS}
        rss = [r[1] for r in rows]
        print(f"\nsent {sent} images in {args.seconds:g} s; the node received {received} (best effort)")
        print(" + ".join(f"{k[7:]} {v}" for k, v in parts.items()) + f" = {sum(parts.values())}")
        print(f"accounting identity: {'exact' if sum(parts.values()) == received else 'BROKEN'}")
        print(f"resident memory: idle {rss_idle:.0f} MB, under load {min(rss):.0f}-{max(rss):.0f} MB")
        return 0 if sum(parts.values()) == received else 1
    finally:
        peer.close()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
