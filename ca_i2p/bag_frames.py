"""Posed RGB-D frames from a recording, for ``ca-i2p map build --bag``: colour (Image or CompressedImage),
its camera_info, a depth image registered to it, and the camera's pose from a PoseStamped topic or /tf.

Pairing is the node's (``ApproximateSync``, in order): each image with the nearest camera_info, depth and
pose within ``slop_s``. Depth must be registered to the colour image: the same size and the same frame id
(a depth camera's own image is refused, naming the topic). With ``--pose-topic`` the pose is the message's
(its frame id must be ``map_frame``); with ``/tf`` it is ``map_frame`` -> the image's frame id at the
image's stamp, interpolated (no extrapolation). Only the frames in flight are held (with /tf, those waiting for
their stamp's transform).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from ca_i2p.bag_samples import depth_metres
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.localization.tf_buffer import TransformBuffer, TransformError
from ca_i2p_core.site.build import SiteFrame
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_reader import BagReader
from msg_tools.camera_info import camera_info_to_model
from msg_tools.errors import MessageError
from msg_tools.images import compressed_to_numpy, image_to_rgb, to_rgb
from msg_tools.poses import pose_to_matrix
from msg_tools.typestore import stamp_to_ns

TF_TOPICS = ("/tf", "/tf_static")
QUEUE = 256  # messages kept per topic while an image waits for its partners
TF_CACHE_S = 3600.0  # the whole recording's transforms: a bag is read once, in order


class BagFrames:
    """``for frame in BagFrames(bag, ...)``: SiteFrames in stamp order; ``stats`` counts what was skipped."""

    def __init__(
        self,
        bag,
        image_topic: str,
        info_topic: str,
        depth_topic: str,
        pose_topic: str | None = None,
        map_frame: str = "map",
        slop_s: float = 0.02,
    ):
        self.bag = bag if isinstance(bag, BagReader) else BagReader(bag)
        self.image_topic, self.info_topic, self.depth_topic = image_topic, info_topic, depth_topic
        self.pose_topic, self.map_frame = pose_topic, map_frame
        self.compressed = self.bag.require(image_topic).msgtype == "sensor_msgs/msg/CompressedImage"
        if not self.compressed:
            self.bag.require(image_topic, "sensor_msgs/msg/Image")
        self.bag.require(info_topic, "sensor_msgs/msg/CameraInfo")
        self.bag.require(depth_topic, "sensor_msgs/msg/Image")
        if pose_topic:
            self.bag.require(pose_topic, "geometry_msgs/msg/PoseStamped")
        elif "/tf" not in self.bag.topics:
            self.bag.require("/tf", "tf2_msgs/msg/TFMessage")  # names what is missing
        self.slop_ns = int(slop_s * NS_PER_S)
        self.stats = {"images": 0, "frames": 0, "no pose": 0}

    def __len__(self) -> int:
        return self.bag.topics[self.image_topic].count

    def __iter__(self) -> Iterator[SiteFrame]:
        partners = [self.info_topic, self.depth_topic] + ([self.pose_topic] if self.pose_topic else [])
        sync = ApproximateSync(self.image_topic, partners, self.slop_ns, queue_size=QUEUE, newest_only=False)
        tf = TransformBuffer(TF_CACHE_S)
        tf_topics = [t for t in TF_TOPICS if t in self.bag.topics and not self.pose_topic]
        pending: list[dict] = []  # /tf poses: synced frames wait until the transforms reach their stamp
        newest_tf = -1
        for m in self.bag.messages(sorted({self.image_topic, *partners, *tf_topics})):
            if m.topic in TF_TOPICS:
                for t in m.msg.transforms:
                    stamp = stamp_to_ns(t.header.stamp)
                    tf.set(t.header.frame_id, t.child_frame_id, stamp, pose_to_matrix(t), m.topic == "/tf_static")
                    if m.topic == "/tf":
                        newest_tf = max(newest_tf, stamp)
            else:
                if m.topic == self.image_topic:
                    self.stats["images"] += 1
                pending += sync.add(m.topic, stamp_to_ns(m.msg.header.stamp), m.msg)
            while pending and (self.pose_topic or pending[0]["stamp_ns"] <= newest_tf):
                frame = self._frame(pending.pop(0), tf)
                if frame is not None:
                    yield frame
        for found in pending + sync.flush():  # the recording's end: what the transforms can still place
            frame = self._frame(found, tf)
            if frame is not None:
                yield frame

    def _frame(self, found: dict, tf: TransformBuffer) -> SiteFrame | None:
        image, info, depth = found[self.image_topic], found[self.info_topic], found[self.depth_topic]
        stamp = found["stamp_ns"]
        where = f"{self.bag.path}: image on {self.image_topic} at stamp {stamp} ns"
        if depth.header.frame_id != image.header.frame_id:
            raise MessageError(
                f"{where}: depth on {self.depth_topic} is in frame {depth.header.frame_id!r}, the image in "
                f"{image.header.frame_id!r}; expected depth registered to the colour image (aligned_depth_to_color)"
            )
        rgb = to_rgb(*compressed_to_numpy(image)) if self.compressed else image_to_rgb(image)
        if self.pose_topic:
            pose = found[self.pose_topic]
            if pose.header.frame_id != self.map_frame:
                raise MessageError(
                    f"{where}: the pose on {self.pose_topic} is in frame {pose.header.frame_id!r}; expected the "
                    f"map frame {self.map_frame!r} (--map-frame)"
                )
            T = pose_to_matrix(pose)
        else:
            try:
                T = tf.lookup(self.map_frame, image.header.frame_id, stamp)
            except TransformError:
                self.stats["no pose"] += 1  # before the first or after the last transform: not a keyframe
                return None
        self.stats["frames"] += 1
        cam = camera_info_to_model(info)
        return SiteFrame(rgb, depth_metres(depth), cam.K, np.asarray(T, dtype=np.float64), f"{where}")
