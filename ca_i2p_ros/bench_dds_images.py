"""How many 640x480 rgb8 images a best-effort (sensor-data) subscriber receives over real DDS.

Runs a publisher and a subscriber as two processes on their own ROS_DOMAIN_ID, once per setup:
stock Fast DDS, config/fastdds_profile.xml on the subscriber only, and the profile on both ends;
each with loopback-only discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, as the tests run) and
with the default discovery range. Prints a table of received / sent.

    ca-i2p bench dds-images [--frames 300] [--rate 30]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ca_i2p_core.cli.numbers import positive_float, positive_int

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / "config" / "fastdds_profile.xml"
WIDTH, HEIGHT = 640, 480


def _node(name: str):
    import rclpy

    rclpy.init()
    return rclpy, rclpy.create_node(name)


def _wait(rclpy, node, condition, timeout: float, what: str):
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise SystemExit(f"timed out after {timeout:.0f} s waiting for {what}")
        rclpy.spin_once(node, timeout_sec=0.05)


def subscriber(args) -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import UInt32

    rclpy, node = _node("bench_image_sub")
    received, done = [], []
    node.create_subscription(
        Image, "/bench/image", lambda m: received.append(m.header.stamp.nanosec), qos_profile_sensor_data
    )
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(UInt32, "/bench/done", lambda m: done.append(m.data), latched)
    _wait(rclpy, node, lambda: done, args.frames / args.rate + 60, "the publisher to finish")
    # images still in flight when "done" arrived: drain until nothing new comes for 0.5 s
    last, quiet_since = len(received), time.monotonic()
    while time.monotonic() - quiet_since < 0.5:
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(received) != last:
            last, quiet_since = len(received), time.monotonic()
    print(json.dumps({"sent": done[0], "received": len(set(received))}), flush=True)
    rclpy.shutdown()


def publisher(args) -> None:
    import numpy as np
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import Image
    from std_msgs.msg import UInt32

    rclpy, node = _node("bench_image_pub")
    pub = node.create_publisher(Image, "/bench/image", qos_profile_sensor_data)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    done = node.create_publisher(UInt32, "/bench/done", latched)
    msg = Image(height=HEIGHT, width=WIDTH, encoding="rgb8", step=WIDTH * 3)
    msg.data = np.random.default_rng(0).integers(0, 255, HEIGHT * WIDTH * 3, dtype=np.uint8).tobytes()
    _wait(
        rclpy,
        node,
        lambda: pub.get_subscription_count() > 0 and done.get_subscription_count() > 0,
        30,
        "the subscriber to match",
    )
    period, start = 1.0 / args.rate, time.monotonic()
    for i in range(args.frames):
        msg.header.stamp.nanosec = i
        pub.publish(msg)
        time.sleep(max(0.0, start + (i + 1) * period - time.monotonic()))
    done.publish(UInt32(data=args.frames))
    _wait(rclpy, node, lambda: done.get_subscription_count() == 0, 30, "the subscriber to leave")
    rclpy.shutdown()


def run_setup(args, domain: int, sub_profile: bool, pub_profile: bool, localhost: bool) -> dict:
    base = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=tempfile.mkdtemp(prefix="bench_dds_"))
    base.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
    base.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
    if localhost:
        base["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    def env(with_profile):
        return dict(base, FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE)) if with_profile else base

    common = [sys.executable, "-m", __name__, "--frames", str(args.frames), "--rate", str(args.rate)]
    sub = subprocess.Popen(common + ["--role", "sub"], env=env(sub_profile), stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen(common + ["--role", "pub"], env=env(pub_profile))
    out, _ = sub.communicate(timeout=args.frames / args.rate + 120)
    pub.wait(timeout=60)
    if sub.returncode != 0 or pub.returncode != 0:
        raise SystemExit(f"benchmark processes failed (subscriber rc {sub.returncode}, publisher rc {pub.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=positive_int, default=300)
    parser.add_argument("--rate", type=positive_float, default=30.0, help="images per second")
    parser.add_argument("--role", choices=["sub", "pub"], help=argparse.SUPPRESS)  # the two processes


def run(args: argparse.Namespace) -> int:
    if args.role == "sub":
        subscriber(args)
        return 0
    if args.role == "pub":
        publisher(args)
        return 0
    setups = [("stock", False, False), ("profile on subscriber", True, False), ("profile on both ends", True, True)]
    rows = []
    domain = 100 + os.getpid() % 50
    for localhost in (True, False):
        for name, sub_profile, pub_profile in setups:
            r = run_setup(args, domain, sub_profile, pub_profile, localhost)
            rows.append((name, "LOCALHOST" if localhost else "default", r["received"], r["sent"]))
            domain += 1
    print(
        f"\n{WIDTH}x{HEIGHT} rgb8 ({WIDTH * HEIGHT * 3 / 1e6:.2f} MB), best-effort sensor-data QoS, "
        f"{args.frames} images at {args.rate:g} Hz"
    )
    print(f"{'setup':<24}{'discovery':<12}{'received':>10}{'lost':>8}")
    for name, disc, got, sent in rows:
        print(f"{name:<24}{disc:<12}{got:>6}/{sent:<4}{100 * (sent - got) / sent:>7.1f}%")
    return 0


if __name__ == "__main__":  # a subscriber or publisher process started by run_setup
    _parser = argparse.ArgumentParser()
    add_arguments(_parser)
    sys.exit(run(_parser.parse_args()))
