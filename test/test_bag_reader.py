"""Bag reading: truncated .mcap files, missing topics, bad messages inside a bag, and the stamp
synchronizer that feeds the replay evaluation."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, ReaderError

from ca_i2p.bag_samples import SampleSync
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_reader import BagReader
from msg_tools.bag_writer import BagWriter, qos
from msg_tools.camera_info import CameraModel, make_camera_info
from msg_tools.errors import BagTruncatedError, MessageError, MissingTopicError
from msg_tools.images import image_to_numpy, numpy_to_image
from msg_tools.pointcloud import numpy_to_cloud
from msg_tools.poses import pose_stamped, pose_to_matrix
from msg_tools.topics import CLOUD_TOPIC, GT_TOPIC, IMAGE_TOPIC, INFO_TOPIC, MAP_TOPIC, TOPIC_TYPES
from msg_tools.typestore import TYPESTORE

K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
T0 = 1_700_000_000 * NS_PER_S
PERIOD = NS_PER_S // 30


def image_of(i, shape=(24, 32)):
    return np.full(shape + (3,), i, np.uint8) + np.arange(shape[1], dtype=np.uint8)[None, :, None]


def write_stream(
    path, n=6, compression="zstd", map_mode=False, jitter=None, drop=(), image_shape=(24, 32), extra_image_topic=False
):
    """A bag like ``bag convert`` writes, synthetic: image i is uniform-ish grey i; pose i translates by i."""
    jitter = jitter or {}
    with BagWriter(path, compression) as bag:
        for topic in (IMAGE_TOPIC, INFO_TOPIC, GT_TOPIC):
            bag.add_topic(topic, TOPIC_TYPES[topic])
        cloud_topic = MAP_TOPIC if map_mode else CLOUD_TOPIC
        bag.add_topic(cloud_topic, TOPIC_TYPES[cloud_topic], qos(transient_local=map_mode, depth=1 if map_mode else 10))
        for i in range(n):
            t = T0 + i * PERIOD
            if map_mode and i in (0, n // 2):  # the map is replaced half way
                bag.write(MAP_TOPIC, t, numpy_to_cloud(np.full((10, 3), float(i)), "map", t))
            bag.write(IMAGE_TOPIC, t, numpy_to_image(image_of(i, image_shape), "rgb8", "cam", t))
            for topic, msg_of in (
                (
                    INFO_TOPIC,
                    lambda s: make_camera_info(CameraModel(K, image_shape[1], image_shape[0], frame_id="cam"), s),
                ),
                (GT_TOPIC, lambda s, i=i: pose_stamped(_pose(i), "map", s)),
                (CLOUD_TOPIC, lambda s, i=i: numpy_to_cloud(np.full((5, 3), float(i)), "map", s)),
            ):
                if (topic == CLOUD_TOPIC and map_mode) or (topic, i) in drop:
                    continue
                s = t + jitter.get((topic, i), 0)
                bag.write(topic, max(s, t), msg_of(s))
    return path


def _pose(i):
    T = np.eye(4)
    T[0, 3] = float(i)
    return T


def test_messages_by_topic_and_time(tmp_path):
    bag = write_stream(tmp_path / "b")
    with BagReader(bag) as reader:
        assert reader.topics[IMAGE_TOPIC].count == 6 and reader.message_count == 24
        assert reader.start_ns == T0 and reader.duration_ns == 5 * PERIOD
        poses = [m for m in reader.messages([GT_TOPIC], start_ns=T0 + 2 * PERIOD, stop_ns=T0 + 4 * PERIOD)]
        assert [m.log_time_ns for m in poses] == [T0 + 2 * PERIOD, T0 + 3 * PERIOD]
        assert [pose_to_matrix(m.msg)[0, 3] for m in poses] == [2.0, 3.0]
        with pytest.raises(MissingTopicError, match=r"no topic /tf in the bag; it has /camera/color/camera_info"):
            list(reader.messages(["/tf"]))
        with pytest.raises(ValueError, match="carries sensor_msgs/msg/Image, expected sensor_msgs/msg/CameraInfo"):
            reader.require(IMAGE_TOPIC, "sensor_msgs/msg/CameraInfo")


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_truncated_mcap_reads_messages_before_the_cut_then_fails_clearly(tmp_path, compression):
    bag = write_stream(tmp_path / "b", n=30, compression=compression, image_shape=(240, 320))  # 230 kB images
    mcap = bag / "b.mcap"
    with BagReader(bag) as reader:
        full = [(m.topic, m.log_time_ns, bytes(m.msg)) for m in reader.messages(decode=False)]
    data = mcap.read_bytes()
    cut = int(len(data) * 0.6)
    mcap.write_bytes(data[:cut])
    with pytest.raises(ReaderError), Reader(bag) as r:  # rosbags alone gives up on the whole file
        list(r.messages())
    reader = BagReader(bag)
    assert reader.truncated and "truncated" in reader.truncation
    got = []
    with pytest.raises(
        BagTruncatedError,
        match=r"b\.mcap ends .* at byte \d+, after \d+ complete messages: "
        r"the \.mcap is truncated",
    ) as err:
        for m in reader.messages():
            got.append(m)
    assert f"after {len(got)} complete messages" in str(err.value)
    assert 0 < len(got) < len(full)
    assert [(m.topic, m.log_time_ns) for m in got] == [(t, s) for t, s, _ in full[: len(got)]]
    images = [m for m in got if m.topic == IMAGE_TOPIC]
    for k, m in enumerate(images):
        np.testing.assert_array_equal(image_to_numpy(m.msg), image_of(k, (240, 320)))
    if compression == "none":
        # independent count: every message whose CDR bytes lie wholly before the cut is read
        ends = [data.find(raw) + len(raw) for _, _, raw in full]
        assert all(e > len(raw) for e, (_, _, raw) in zip(ends, full, strict=True))
        assert len(got) == sum(e <= cut for e in ends)
    else:
        assert len(got) >= 3 * len(full) // 10  # at least the complete chunks of the first 60 %
    assert reader.topics[IMAGE_TOPIC].count == len(images)
    mcap.write_bytes(data[:5])
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(BagReader(bag).messages())


def test_missing_and_bad_messages_name_topic_and_message(tmp_path):
    bag = write_stream(tmp_path / "b")
    with pytest.raises(MissingTopicError, match=r"no topic /depth \(sensor_msgs/msg/Image\)"):
        SampleSync(bag, depth_topic="/depth")
    bad = tmp_path / "bad"
    Image = TYPESTORE.types["sensor_msgs/msg/Image"]
    with BagWriter(bad, "none") as w:
        for topic in (IMAGE_TOPIC, INFO_TOPIC, GT_TOPIC, CLOUD_TOPIC):
            w.add_topic(topic, TOPIC_TYPES[topic])
        good = numpy_to_image(image_of(0), "rgb8", "cam", T0)
        w.write(IMAGE_TOPIC, T0, Image(good.header, 24, 32, "yuv422", 0, 96, good.data))
        w.write(INFO_TOPIC, T0, make_camera_info(CameraModel(K, 32, 24), T0))
        w.write(GT_TOPIC, T0, pose_stamped(np.eye(4), "map", T0))
        w.write(CLOUD_TOPIC, T0, numpy_to_cloud(np.zeros((3, 3)), "map", T0))
    with pytest.raises(
        MessageError,
        match=r"sample at stamp \d+ ns \(image on /camera/color/image_raw\):.*"
        r"unknown image encoding 'yuv422'",
    ):
        list(SampleSync(bad))
    with pytest.raises(MessageError, match="could not decode 7 CDR bytes as sensor_msgs/msg/Image"):
        from msg_tools.typestore import deserialize

        deserialize(b"\x00\x01\x00\x00abc", "sensor_msgs/msg/Image")


def test_sync_pairs_by_stamp_within_tolerance(tmp_path):
    tol = int(LocalizerParams().sync_slop_s * NS_PER_S)  # the node's own pairing slop
    jitter = {(INFO_TOPIC, 1): tol // 2, (GT_TOPIC, 2): tol * 3, (CLOUD_TOPIC, 3): tol - 1}
    bag = write_stream(tmp_path / "b", n=6, jitter=jitter, drop={(INFO_TOPIC, 4)})
    sync = SampleSync(bag)
    samples = list(sync)
    assert [s.stamp_ns for s in samples] == [T0 + i * PERIOD for i in (0, 1, 3, 5)]
    assert sync.stats == {"images": 6, "samples": 4, f"no {INFO_TOPIC}": 1, f"no {CLOUD_TOPIC}": 0, f"no {GT_TOPIC}": 1}
    for s in samples:
        i = (s.stamp_ns - T0) // PERIOD
        np.testing.assert_array_equal(s.image, image_of(i))
        assert s.points.shape == (5, 3) and np.all(s.points == i) and not s.from_map
        assert s.T_cloud_cam[0, 3] == i and s.cloud_to_image[0, 3] == -i
        np.testing.assert_array_equal(s.K, K)


def test_sync_map_mode_gives_each_image_the_current_map(tmp_path):
    bag = write_stream(tmp_path / "b", n=6, map_mode=True)
    samples = list(SampleSync(bag))
    assert len(samples) == 6 and all(s.from_map for s in samples)
    assert [float(s.points[0, 0]) for s in samples] == [0, 0, 0, 3, 3, 3]
    assert samples[0].points is samples[1].points and not samples[0].points.flags.writeable
    # a bag without the map's QoS (e.g. a bare .mcap) is still treated as latched by topic name
    shutil.copy(bag / "b.mcap", tmp_path / "bare.mcap")
    assert [float(s.points[0, 0]) for s in SampleSync(tmp_path / "bare.mcap")] == [0, 0, 0, 3, 3, 3]
