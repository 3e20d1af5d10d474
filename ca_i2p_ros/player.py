"""Play a rosbag2 bag onto DDS from an rclpy node (rosbag2_py and `ros2 bag play` are not on PyPI).

Messages go out as their recorded CDR bytes (no decode / re-encode), on publishers with each topic's
recorded offered QoS, in log-time order, paced by log time / ``rate``, with ``/clock`` published from
the bag's time so that nodes with ``use_sim_time`` see the recording's clock.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability, QosReliability
from rosgraph_msgs.msg import Clock

from ca_i2p_core.units import NS_PER_S
from ca_i2p_ros import qos as node_qos
from msg_tools.bag_reader import BagReader
from msg_tools.typestore import message_class, time_msg


def header_stamp_ns(cdr: bytes) -> int:
    """The std_msgs/Header stamp of a CDR message whose first field is a header (no full decode)."""
    little = cdr[1] == 1  # encapsulation: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", cdr, 4)
    return sec * NS_PER_S + nanosec


def rclpy_qos(offered: list) -> QoSProfile:
    """The first offered rosbags Qos of a topic as an rclpy profile (reliable volatile 10 if none)."""
    if not offered:
        return node_qos.reliable(10)
    q = offered[0]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(q.depth), 1),
        reliability=(
            ReliabilityPolicy.BEST_EFFORT if q.reliability == QosReliability.BEST_EFFORT else ReliabilityPolicy.RELIABLE
        ),
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL
            if q.durability == QosDurability.TRANSIENT_LOCAL
            else DurabilityPolicy.VOLATILE
        ),
    )


@dataclass
class Played:
    counts: dict = field(default_factory=dict)  # topic -> messages published
    image_stamps: list = field(default_factory=list)  # header stamps of the images, in play order


class BagPlayer:
    def __init__(
        self, node, bag_path, topics: list[str], image_topic: str, remap: dict | None = None, clock: bool = True
    ):
        self.node, self.bag = node, BagReader(bag_path)
        self.image_topic, self.topics = image_topic, list(topics)
        info = {t: self.bag.require(t) for t in self.topics}
        remap = remap or {}
        self.publishers = {
            t: node.create_publisher(message_class(i.msgtype, "rclpy"), remap.get(t, t), rclpy_qos(i.offered_qos))
            for t, i in info.items()
        }
        self.clock = node.create_publisher(Clock, "/clock", node_qos.reliable(10)) if clock else None

    def matched(self, topics=None) -> bool:
        return all(self.publishers[t].get_subscription_count() > 0 for t in (topics or self.topics))

    def _clock(self, t_ns: int) -> None:
        if self.clock is not None:
            self.clock.publish(Clock(clock=time_msg(t_ns, "rclpy")))

    def play(
        self,
        rate: float = 1.0,
        after_group: Callable[[int], None] | None = None,
        spin: Callable[[float], None] | None = None,
        on_image: Callable[[int], None] | None = None,
    ) -> Played:
        """Publish everything. ``on_image(stamp)`` runs just before an image is published;
        ``after_group(image_stamp)`` after the last message of each log-time group that holds an image
        (``--fast`` waits there for the node); ``spin(seconds)`` is how the player waits between
        messages (so the caller's subscriptions keep being served)."""
        played = Played(counts={t: 0 for t in self.topics})
        wait = spin or time.sleep
        start_wall: float | None = None
        start_bag, pending_image = 0, None
        messages = self.bag.messages(self.topics, decode=False)
        current = next(messages, None)
        while current is not None:
            following = next(messages, None)
            if start_wall is None:
                start_wall, start_bag = time.monotonic(), current.log_time_ns
            elif rate > 0 and after_group is None:
                due = start_wall + (current.log_time_ns - start_bag) / NS_PER_S / rate
                while time.monotonic() < due:
                    wait(min(0.01, due - time.monotonic()))
            self._clock(current.log_time_ns)
            raw = bytes(current.msg)
            if current.topic == self.image_topic:
                pending_image = header_stamp_ns(raw)
                played.image_stamps.append(pending_image)
                if on_image is not None:
                    on_image(pending_image)
            self.publishers[current.topic].publish(raw)
            played.counts[current.topic] += 1
            group_ends = following is None or following.log_time_ns != current.log_time_ns
            if group_ends and pending_image is not None and after_group is not None:
                after_group(pending_image)
                pending_image = None
            elif group_ends:
                pending_image = None
            current = following
        return played

    def close(self) -> None:
        for pub in self.publishers.values():
            self.node.destroy_publisher(pub)
        if self.clock is not None:
            self.node.destroy_publisher(self.clock)
        self.bag.close()
