"""`ca-i2p bag convert` on real 7-Scenes frames: the bag reads back the same with rosbags, with the
independent mcap + mcap-ros2-support reader and with rclpy's CDR; metadata.yaml is right; the ground
truth lands where the dataset's depth says; conversion is deterministic."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from ca_i2p.bag_samples import SampleSync
from ca_i2p.cli import main as ca_i2p
from ca_i2p_core import geometry as geo
from ca_i2p_core.config import BagConfig, DataConfig
from ca_i2p_core.data import SevenScenes
from ca_i2p_core.data.build_pairs import BuildOptions, build
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_reader import BagReader
from msg_tools.camera_info import camera_info_to_model
from msg_tools.convert import ConvertOptions, convert
from msg_tools.errors import BagError
from msg_tools.images import image_to_numpy
from msg_tools.pointcloud import cloud_to_numpy
from msg_tools.poses import pose_to_matrix
from msg_tools.topics import (
    CAMERA_FRAME,
    CLOUD_TOPIC,
    DEPTH_TOPIC,
    GT_TOPIC,
    IMAGE_TOPIC,
    INFO_TOPIC,
    MAP_TOPIC,
    TOPIC_TYPES,
)
from msg_tools.typestore import deserialize, stamp_to_ns

CFG = BagConfig()


SAMPLE_CALIBRATION = "community"  # as `make bags`: the shipped checkpoint's calibration


def seven(root, out, **kw):
    return ConvertOptions(dataset="7scenes", root=str(root), out=str(out), **kw)


@pytest.fixture(scope="module")
def bags(tmp_path_factory, sevenscenes_root):
    tmp = tmp_path_factory.mktemp("bags")
    pairs = convert(
        seven(sevenscenes_root, tmp / "pairs", frames=(600, 650), stride=25, mode="pairs", with_depth=True),
        progress=False,
    )
    map_ = convert(
        seven(
            sevenscenes_root, tmp / "map", frames=(600, 640), stride=20, mode="map", with_depth=True, compression="none"
        ),
        progress=False,
    )
    return {"pairs": Path(pairs["bag"]), "map": Path(map_["bag"])}


def frame_of(stamp_ns: int) -> int:
    return int(round((stamp_ns - CFG.epoch_sec * NS_PER_S) * CFG.frame_rate / NS_PER_S))


def test_metadata_yaml_lists_every_topic_with_count_qos_and_jazzy_hash(bags):
    share = Path(sys.prefix) / "share"  # where the ROS wheels install <pkg>/msg/<Name>.json
    for mode, bag in bags.items():
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
        assert meta["relative_file_paths"] == [f"{bag.name}.mcap"] and (bag / f"{bag.name}.mcap").is_file()
        listed = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
        with BagReader(bag) as reader:
            counted = {}
            for m in reader.messages(decode=False):
                counted[m.topic] = counted.get(m.topic, 0) + 1
        assert {t: e["message_count"] for t, e in listed.items()} == counted
        assert meta["message_count"] == sum(counted.values())
        images = 2 if mode == "map" else 2
        assert counted[IMAGE_TOPIC] == counted[INFO_TOPIC] == counted[DEPTH_TOPIC] == counted[GT_TOPIC] == images
        assert counted.get(MAP_TOPIC, 0) == (1 if mode == "map" else 0)
        assert counted.get(CLOUD_TOPIC, 0) == (0 if mode == "map" else images)
        for topic, entry in listed.items():
            tm = entry["topic_metadata"]
            assert tm["type"] == TOPIC_TYPES[topic]
            pkg, _, name = tm["type"].split("/")
            installed = json.loads((share / pkg / "msg" / f"{name}.json").read_text())
            assert tm["type_description_hash"] == installed["type_hashes"][0]["hash_string"]  # rclpy's own hash
            (q,) = tm["offered_qos_profiles"]
            assert q["reliability"] == "reliable" and q["history"] == "keep_last"
            assert q["durability"] == ("transient_local" if topic == MAP_TOPIC else "volatile")


def test_stamps_are_the_frame_times_from_the_fixed_epoch(bags):
    with BagReader(bags["pairs"]) as reader:
        stamps = [(m.topic, m.log_time_ns, stamp_to_ns(m.msg.header.stamp)) for m in reader.messages()]
    epoch = CFG.epoch_sec * NS_PER_S
    assert {s for t, _, s in stamps if t == IMAGE_TOPIC} == {
        epoch + 20 * NS_PER_S,
        epoch + int(round(625 * NS_PER_S / 30)),
    }
    assert all(log == stamp for _, log, stamp in stamps)  # every message logged at its header stamp
    with BagReader(bags["map"]) as reader:
        first = next(iter(reader.messages()))
    assert first.topic == MAP_TOPIC and first.msg.header.frame_id == "map"


def _mcap_ros2_messages(bag: Path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(bag / f"{bag.name}.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(ch.topic, m.log_time, msg) for _, ch, m, msg in reader.iter_decoded_messages(log_time_order=True)]


def _same(topic, a, b):
    """a, b: the same message from two readers (any flavour); compared through msg_tools' converters."""
    assert stamp_to_ns(a.header.stamp) == stamp_to_ns(b.header.stamp) and a.header.frame_id == b.header.frame_id
    msgtype = TOPIC_TYPES[topic]
    if msgtype.endswith("Image"):
        assert (a.encoding, a.step) == (b.encoding, b.step)
        np.testing.assert_array_equal(image_to_numpy(a), image_to_numpy(b))
    elif msgtype.endswith("PointCloud2"):
        ca, cb = cloud_to_numpy(a, rgb=topic == MAP_TOPIC), cloud_to_numpy(b, rgb=topic == MAP_TOPIC)
        np.testing.assert_array_equal(ca.points, cb.points)
        if topic == MAP_TOPIC:
            np.testing.assert_array_equal(ca.rgb, cb.rgb)
    elif msgtype.endswith("CameraInfo"):
        ma, mb = camera_info_to_model(a), camera_info_to_model(b)
        np.testing.assert_array_equal(ma.K, mb.K)
        np.testing.assert_array_equal(ma.P, mb.P)
        assert (ma.width, ma.height, ma.distortion_model) == (mb.width, mb.height, mb.distortion_model)
    else:
        np.testing.assert_array_equal(pose_to_matrix(a), pose_to_matrix(b))


def test_rosbags_and_mcap_ros2_read_the_same_messages(bags):
    for bag in bags.values():
        with BagReader(bag) as reader:
            ours = [(m.topic, m.log_time_ns, m.msg) for m in reader.messages()]
        theirs = _mcap_ros2_messages(bag)
        assert [(t, s) for t, s, _ in ours] == [(t, s) for t, s, _ in theirs]
        for (topic, _, a), (_, _, b) in zip(ours, theirs, strict=True):
            _same(topic, a, b)


def test_rclpy_deserializes_the_cdr(bags):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    classes = {
        "sensor_msgs/msg/Image": Image,
        "sensor_msgs/msg/CameraInfo": CameraInfo,
        "sensor_msgs/msg/PointCloud2": PointCloud2,
        "geometry_msgs/msg/PoseStamped": PoseStamped,
    }
    for bag in bags.values():
        with BagReader(bag) as reader:
            raw = list(reader.messages(decode=False))
            decoded = list(reader.messages())
        for r, d in zip(raw, decoded, strict=True):
            msg = deserialize_message(r.msg, classes[r.msgtype])
            assert type(msg).__module__.startswith(r.msgtype.split("/")[0])
            _same(r.topic, msg, d.msg)


def _projection_errors(sample, depth, T_cloud_cam):
    """(3D error of cloud points that project onto valid depth and are not occluded, NN distance of the
    depth's back-projection to the cloud), in metres."""
    cam = geo.transform(geo.invert(T_cloud_cam), sample.points.astype(np.float64))
    uv, z = geo.project(cam, sample.K)
    inside = geo.in_image(uv, sample.camera.width, sample.camera.height) & (z > 0)
    u, v = np.round(uv[inside]).astype(int).T
    d = depth[v, u]
    seen = d > 0
    pix = np.stack([u[seen], v[seen]], axis=1)
    back, _ = geo.backproject(depth, sample.K, pix)
    err = np.linalg.norm(cam[inside][seen] - back, axis=1)
    # a point behind the surface the depth sees is occluded, not wrong: only those in front or near count
    visible = cam[inside][seen][:, 2] < d[seen] + 0.10
    pts, _ = geo.backproject(depth, sample.K)
    nn = cKDTree(cam).query(pts[::5])[0]
    return err[visible], nn


def test_ground_truth_lands_where_the_dataset_depth_says(bags, sevenscenes_root):
    seq = SevenScenes(sevenscenes_root, "redkitchen", "seq-01")
    for mode, bag in bags.items():
        samples = list(SampleSync(bag, depth_topic=DEPTH_TOPIC))
        assert len(samples) == 2
        for s in samples:
            frame = seq.frame(frame_of(s.stamp_ns))
            assert s.camera.frame_id == CAMERA_FRAME and s.cloud_frame == ("map" if mode == "map" else "world")
            np.testing.assert_array_equal(s.image, frame.color)
            np.testing.assert_allclose(s.K, frame.K)
            depth = frame.depth_in_color()
            assert np.abs(s.depth - depth).max() <= 0.0005 + 1e-6  # 16UC1 millimetres
            err, nn = _projection_errors(s, depth, s.T_cloud_cam)
            assert len(err) > 0.5 * len(s.points)
            assert np.median(err) < 0.02 and np.median(nn) < 0.02, (mode, np.median(err), np.median(nn))
            # the check can fail: 5 cm along the optical axis breaks it
            shifted = s.T_cloud_cam @ geo.make_pose(np.eye(3), [0, 0, 0.05])
            err, nn = _projection_errors(s, depth, shifted)
            assert np.median(err) > 0.02 and np.median(nn) > 0.02


def test_rgbd_scenes_v2_bag(tmp_path, rgbdv2_root):
    """The second dataset: frames 0, 50, ..., 200 exist; stride 25 counts frame numbers, so all five are images."""
    from ca_i2p_core.data import RGBDScenesV2

    summary = convert(
        ConvertOptions(dataset="rgbdv2", root=str(rgbdv2_root), out=str(tmp_path / "v2"), stride=25, with_depth=True),
        progress=False,
    )
    assert summary["counts"][IMAGE_TOPIC] == 5
    scene = RGBDScenesV2(rgbdv2_root, 1)
    for s in SampleSync(tmp_path / "v2", depth_topic=DEPTH_TOPIC):
        frame = scene.frame(frame_of(s.stamp_ns))
        np.testing.assert_allclose(s.T_cloud_cam, frame.pose, atol=1e-9)
        err, nn = _projection_errors(s, frame.depth_in_color(), s.T_cloud_cam)
        assert np.median(err) < 0.02 and np.median(nn) < 0.02


def test_frames_layout_bag(tmp_path, frames_root):
    """HoloLens frames 3.. (540x360, its own K): the bag's camera and ground truth match the frames."""
    from ca_i2p_core.data import FramesSequence

    summary = convert(
        ConvertOptions(
            dataset="frames",
            root=str(frames_root),
            scene="hololens",
            out=str(tmp_path / "holo"),
            frames=(3, 30),
            stride=12,
            with_depth=True,
        ),
        progress=False,
    )
    assert summary["counts"][IMAGE_TOPIC] == 3
    custom = yaml.safe_load((tmp_path / "holo" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert "DeepVideoMVS" in custom["custom_data"]["ca_i2p.attribution"]
    seq = FramesSequence(frames_root, "hololens", "seq-000")
    for s in SampleSync(tmp_path / "holo", depth_topic=DEPTH_TOPIC):
        frame = seq.frame(frame_of(s.stamp_ns))
        assert s.image.shape == (360, 540, 3) and (s.camera.width, s.camera.height) == (540, 360)
        np.testing.assert_allclose(s.K, frame.K)
        np.testing.assert_allclose(s.T_cloud_cam, frame.pose, atol=1e-9)
        err, nn = _projection_errors(s, frame.depth, s.T_cloud_cam)
        assert np.median(err) < 0.02 and np.median(nn) < 0.02
    with pytest.raises(BagError, match="needs --scene"):
        convert(ConvertOptions(dataset="frames", root=str(frames_root), out=str(tmp_path / "x")), progress=False)


def test_pairs_metadata_bag_uses_the_records_ground_truth(tmp_path, sevenscenes_root):
    out = tmp_path / "built"
    records, _ = build(
        BuildOptions(
            dataset="7scenes",
            root=str(sevenscenes_root),
            out=str(out),
            scenes=["redkitchen"],
            frames=(600, 650),
            frames_per_fragment=25,
            image_stride=25,
            name="val",
        ),
        progress=False,
    )
    summary = convert(
        ConvertOptions(
            dataset="pairs", root=str(out), out=str(tmp_path / "bag"), metadata=str(out / "metadata" / "val.pkl")
        ),
        progress=False,
    )
    assert summary["counts"][CLOUD_TOPIC] == len(records) > 0
    samples = list(SampleSync(tmp_path / "bag"))
    assert len(samples) == len(records)
    for s, r in zip(samples, records, strict=True):
        assert s.cloud_frame == "fragment"
        np.testing.assert_allclose(s.cloud_to_image, r["cloud_to_image"], atol=1e-9)
        np.testing.assert_array_equal(s.points, np.load(out / "data" / r["cloud_file"]))


def test_conversion_is_deterministic_and_refuses_to_overwrite(bags, sevenscenes_root, tmp_path, capsys):
    again = tmp_path / "pairs"
    args = [
        "bag",
        "convert",
        "--dataset",
        "7scenes",
        "--root",
        str(sevenscenes_root),
        "--frames",
        "600:650",
        "--stride",
        "25",
        "--with-depth",
        "--quiet",
        "--out",
        str(again),
    ]
    assert ca_i2p(args) == 0
    original = bags["pairs"]
    assert (again / "pairs.mcap").read_bytes() == (original / "pairs.mcap").read_bytes()
    assert (again / "metadata.yaml").read_text() == (original / "metadata.yaml").read_text()
    capsys.readouterr()
    assert ca_i2p(args) == 2
    assert "exists; refusing to overwrite" in capsys.readouterr().err
    assert ca_i2p(args + ["--force"]) == 0
    not_a_bag = tmp_path / "notes"
    not_a_bag.mkdir()
    (not_a_bag / "keep.txt").write_text("mine")
    assert ca_i2p(args[:-1] + [str(not_a_bag), "--force"]) == 2
    assert "not a rosbag2 directory" in capsys.readouterr().err and (not_a_bag / "keep.txt").exists()
    assert ca_i2p(["bag", "convert", "--dataset", "pairs", "--root", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "--metadata" in capsys.readouterr().err


def test_bag_info_prints_topics_types_counts(bags, capsys):
    assert ca_i2p(["bag", "info", str(bags["map"])]) == 0
    out = capsys.readouterr().out
    assert "Messages:          9" in out and "Chunk compression: none" in out
    assert f"Topic: {MAP_TOPIC}" in out and "Count: 1 | QoS: reliable, transient_local, depth 1" in out
    assert "sensor_msgs/msg/Image | Count: 2" in out and "Duration:          0.666666667s" in out


def _assert_same_content(fresh: Path, committed: Path) -> None:
    """The same messages at the same times: images and camera_info byte for byte; poses and clouds up to
    the last bits of float arithmetic, which differ between CPUs (a fused cloud may gain or lose a point
    on a voxel boundary)."""
    with BagReader(fresh) as a, BagReader(committed) as b:
        pairs = list(zip(a.messages(decode=False), b.messages(decode=False), strict=True))
    for m, n in pairs:
        assert (m.topic, m.log_time_ns) == (n.topic, n.log_time_ns), "run `make bags` and commit"
        x, y = deserialize(bytes(m.msg), m.msgtype), deserialize(bytes(n.msg), n.msgtype)
        if m.topic == CLOUD_TOPIC:
            p, q = cloud_to_numpy(x).points, cloud_to_numpy(y).points
            assert abs(len(p) - len(q)) <= 0.001 * len(q), "run `make bags` and commit"
            # a voxel that gains or loses a depth point moves its mean, by less than the voxel
            d = cKDTree(q).query(p)[0]
            assert np.mean(d > 1e-5) < 0.02 and d.max() < DataConfig().fragment_voxel, "run `make bags` and commit"
        elif m.topic == GT_TOPIC:
            np.testing.assert_allclose(pose_to_matrix(x.pose), pose_to_matrix(y.pose), atol=1e-9)
        else:
            assert bytes(m.msg) == bytes(n.msg), f"{m.topic} differs: run `make bags` and commit"


def test_committed_sample_bags_are_current(sevenscenes_root, tmp_path):
    """bags/ is what `make bags` makes today: the pairs bag message by message, the map bag against the
    dataset."""
    committed = Path(__file__).resolve().parents[1] / "bags"
    fresh = convert(
        seven(
            sevenscenes_root,
            tmp_path / "redkitchen_pairs",
            frames=(600, 700),
            stride=25,
            mode="pairs",
            with_depth=True,
            scene="redkitchen",
            calibration=SAMPLE_CALIBRATION,
        ),
        progress=False,
    )
    _assert_same_content(Path(fresh["bag"]), committed / "redkitchen_pairs")
    assert sum(p.stat().st_size for p in committed.rglob("*") if p.is_file()) < 20e6
    seq = SevenScenes(sevenscenes_root, "redkitchen", "seq-01", calibration=SAMPLE_CALIBRATION)
    samples = list(SampleSync(committed / "redkitchen_map", depth_topic=DEPTH_TOPIC))
    assert [frame_of(s.stamp_ns) for s in samples] == [600, 620, 640, 660, 680]
    for s in samples[::2]:
        np.testing.assert_array_equal(s.image, seq.frame(frame_of(s.stamp_ns)).color)
        np.testing.assert_allclose(s.T_cloud_cam, seq.pose(frame_of(s.stamp_ns)), atol=1e-9)
        err, nn = _projection_errors(s, seq.frame(frame_of(s.stamp_ns)).depth_in_color(), s.T_cloud_cam)
        assert np.median(err) < 0.02 and np.median(nn) < 0.02
