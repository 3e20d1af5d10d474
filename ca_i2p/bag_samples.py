"""Synchronized samples from a bag for the replay evaluation: image + camera info + cloud (or the current
map) + ground truth (+ depth), paired by header stamp.

Pairing is the node's (``ca_i2p_core.localization.stamp_sync.ApproximateSync``, in order, nothing
superseded): per partner topic the message whose header stamp is nearest the image's, within the node's
``sync_slop_s`` unless told otherwise, so ``replay --direct`` and a replay over DDS pair the same frames.
A latched cloud topic (offered transient-local, e.g. ``/map/points``) is not paired by stamp: each image
gets the latest map received. Images missing a partner are skipped and counted in ``stats``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from rosbags.interfaces import QosDurability

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_reader import BagReader
from msg_tools.camera_info import CameraModel, camera_info_to_model
from msg_tools.errors import MessageError
from msg_tools.images import image_to_numpy, image_to_rgb
from msg_tools.pointcloud import cloud_to_numpy
from msg_tools.poses import pose_to_matrix
from msg_tools.topics import CLOUD_TOPIC, DEPTH_TOPIC, GT_TOPIC, IMAGE_TOPIC, INFO_TOPIC, MAP_TOPIC, TOPIC_TYPES
from msg_tools.typestore import stamp_to_ns

BAG_QUEUE = 256  # messages kept per topic while an image waits for its partners


@dataclass
class Sample:
    stamp_ns: int  # the image's header stamp
    image: np.ndarray  # (H, W, 3) uint8 RGB
    camera: CameraModel  # K, size, distortion of the image
    points: np.ndarray  # (N, 3) float32 finite points in ``cloud_frame``
    cloud_frame: str
    cloud_stamp_ns: int
    T_cloud_cam: np.ndarray | None  # ground truth: the camera optical frame's pose in the cloud frame
    depth: np.ndarray | None = None  # (H, W) float32 metres aligned with the image, 0 = invalid
    from_map: bool = False  # points are the (shared, read-only) current map
    messages: dict = field(default_factory=dict)  # topic -> the rosbags message used

    @property
    def K(self) -> np.ndarray:
        return self.camera.K

    @property
    def cloud_to_image(self) -> np.ndarray | None:
        """T_cam_cloud, the registration target (None without ground truth)."""
        return None if self.T_cloud_cam is None else geo.invert(self.T_cloud_cam)


def depth_metres(msg) -> np.ndarray:
    raw = image_to_numpy(msg)
    if msg.encoding in ("16UC1", "mono16"):
        return raw.astype(np.float32) / np.float32(1000.0)  # REP 118: uint16 millimetres
    if msg.encoding == "32FC1":
        return np.where(np.isfinite(raw), raw, 0.0).astype(np.float32)
    raise MessageError(f"depth image encoding {msg.encoding!r}; expected 16UC1 (mm) or 32FC1 (m)")


class SampleSync:
    """``for sample in SampleSync(bag): ...``; ``stats`` counts images, samples and skips by reason."""

    def __init__(
        self,
        bag,
        image_topic: str = IMAGE_TOPIC,
        info_topic: str = INFO_TOPIC,
        cloud_topic: str | None = None,
        gt_topic: str | None = GT_TOPIC,
        depth_topic: str | None = None,
        slop_s: float = LocalizerParams.sync_slop_s,
    ):
        self.bag = bag if isinstance(bag, BagReader) else BagReader(bag)
        topics = self.bag.topics
        if cloud_topic is None:
            cloud_topic = CLOUD_TOPIC if CLOUD_TOPIC in topics or MAP_TOPIC not in topics else MAP_TOPIC
        self.image_topic, self.info_topic, self.cloud_topic = image_topic, info_topic, cloud_topic
        self.gt_topic, self.depth_topic = gt_topic, depth_topic
        expected = {
            image_topic: TOPIC_TYPES[IMAGE_TOPIC],
            info_topic: TOPIC_TYPES[INFO_TOPIC],
            cloud_topic: TOPIC_TYPES[CLOUD_TOPIC],
        }
        if gt_topic:
            expected[gt_topic] = TOPIC_TYPES[GT_TOPIC]
        if depth_topic:
            expected[depth_topic] = TOPIC_TYPES[DEPTH_TOPIC]
        for topic, msgtype in expected.items():
            self.bag.require(topic, msgtype)
        info = topics[cloud_topic]
        self.latched = cloud_topic == MAP_TOPIC or any(
            q.durability == QosDurability.TRANSIENT_LOCAL for q in info.offered_qos
        )
        self.partners = [t for t in (info_topic, None if self.latched else cloud_topic, gt_topic, depth_topic) if t]
        self.slop_ns = int(slop_s * NS_PER_S)
        self.stats = {"images": 0, "samples": 0} | {f"no {t}": 0 for t in self.partners}
        if self.latched:
            self.stats[f"no {cloud_topic}"] = 0
        self._map_cache: tuple[object, np.ndarray] | None = None

    def __iter__(self) -> Iterator[Sample]:
        # a bag holds every message: queues long enough that no partner is evicted before its image pairs
        sync = ApproximateSync(self.image_topic, self.partners, self.slop_ns, queue_size=BAG_QUEUE, newest_only=False)
        current_map = None
        topics = [self.image_topic, self.cloud_topic] + self.partners
        for m in self.bag.messages(sorted(set(topics))):
            if self.latched and m.topic == self.cloud_topic:
                current_map = m.msg
                continue
            if m.topic == self.image_topic:
                self.stats["images"] += 1
            msg = (m.msg, current_map) if m.topic == self.image_topic else m.msg
            yield from self._samples(sync.add(m.topic, stamp_to_ns(m.msg.header.stamp), msg), sync)
        yield from self._samples(sync.flush(), sync)

    def _samples(self, sets: list[dict], sync: ApproximateSync) -> Iterator[Sample]:
        for topic in self.partners:
            self.stats[f"no {topic}"] = sync.missing[topic]
        for found in sets:
            image_msg, map_then = found.pop(self.image_topic)
            stamp = found.pop("stamp_ns")
            cloud_msg = map_then if self.latched else found[self.cloud_topic]
            if cloud_msg is None:
                self.stats[f"no {self.cloud_topic}"] += 1
                continue
            try:
                yield self._sample(stamp, image_msg, found, cloud_msg)
            except MessageError as err:
                raise MessageError(
                    f"{self.bag.path}: sample at stamp {stamp} ns (image on {self.image_topic}): {err}"
                ) from None

    def _cloud_points(self, cloud_msg) -> np.ndarray:
        if not self.latched:
            return cloud_to_numpy(cloud_msg, dtype=np.float32).points
        if self._map_cache is None or self._map_cache[0] is not cloud_msg:
            points = cloud_to_numpy(cloud_msg, dtype=np.float32).points
            points.setflags(write=False)  # shared by every sample of this map
            self._map_cache = (cloud_msg, points)
        return self._map_cache[1]

    def _sample(self, stamp: int, image_msg, found: dict, cloud_msg) -> Sample:
        camera = camera_info_to_model(found[self.info_topic])
        T = None
        if self.gt_topic:
            gt = found[self.gt_topic]
            if gt.header.frame_id != cloud_msg.header.frame_id:
                raise MessageError(
                    f"ground truth on {self.gt_topic} is in frame {gt.header.frame_id!r} but the "
                    f"cloud on {self.cloud_topic} is in {cloud_msg.header.frame_id!r}"
                )
            T = pose_to_matrix(gt)
        messages = {self.image_topic: image_msg, self.cloud_topic: cloud_msg} | found
        self.stats["samples"] += 1
        return Sample(
            stamp_ns=stamp,
            image=image_to_rgb(image_msg),
            camera=camera,
            points=self._cloud_points(cloud_msg),
            cloud_frame=str(cloud_msg.header.frame_id),
            cloud_stamp_ns=stamp_to_ns(cloud_msg.header.stamp),
            T_cloud_cam=T,
            depth=depth_metres(found[self.depth_topic]) if self.depth_topic else None,
            from_map=self.latched,
            messages=messages,
        )
