"""Real-frame checks of the 7-Scenes and RGB-D Scenes V2 loaders and of the pair layout."""

import shutil

import cv2
import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import DataConfig
from ca_i2p_core.data import (
    DataError,
    FramesSequence,
    RGBDScenesV2,
    SevenScenes,
    load_pair,
    read_metadata,
    write_metadata,
)
from ca_i2p_core.data.sevenscenes import SCENES, split_sequences


def reprojection_error(fi, fj) -> float:
    """Median 3D distance between frame i's depth moved into frame j and frame j's depth there."""
    p = geo.transform(geo.invert(fj.pose) @ fi.pose, fi.points())
    dj = fj.depth_in_color()
    uv, z = geo.project(p, fj.K)
    ok = geo.in_image(uv, dj.shape[1], dj.shape[0]) & (z > 0)
    pix = np.round(uv[ok]).astype(int)
    has = dj[pix[:, 1], pix[:, 0]] > 0
    q, _ = geo.backproject(dj, fj.K, pix[has])
    assert has.sum() > 50000
    return float(np.median(np.linalg.norm(p[ok][has] - q, axis=1)))


@pytest.mark.parametrize("calibration", ["none", "community"])
def test_sevenscenes_frame_shapes_units_and_pose(sevenscenes_root, calibration):
    seq = SevenScenes(sevenscenes_root, "redkitchen", "seq-01", calibration=calibration)
    assert len(seq) == 700 and seq.indices[0] == 0
    f0, f30 = seq.frame(0), seq.frame(30)
    assert f0.color.shape == (480, 640, 3) and f0.color.dtype == np.uint8
    assert f0.depth.shape == (480, 640) and f0.depth.dtype == np.float32
    valid = f0.depth[f0.depth > 0]
    assert 0.3 < np.median(valid) < 4.0 and valid.max() <= 6.0  # metres, not millimetres
    assert 0.5 < (f0.depth > 0).mean() < 1.0
    assert f0.calibration == calibration
    assert f0.K[0, 0] == (585.0 if calibration == "none" else 525.0) and f0.K_depth[0, 0] == 585.0
    geo.validate_pose(f0.pose, atol=1e-3)  # the release stores rotations to ~1e-4
    assert reprojection_error(f0, f30) < 0.02


def test_sevenscenes_community_moves_depth_into_colour_camera(sevenscenes_root):
    f = SevenScenes(sevenscenes_root, calibration="community").frame(0)
    assert np.allclose(f.depth_to_color[:3, 3], [-0.025, 0, 0])
    reg = f.depth_in_color()
    assert reg.shape == (480, 640) and 0.4 < (reg > 0).mean() < (f.depth > 0).mean() + 0.01


def test_point_colours_are_the_pixels_the_points_project_to(sevenscenes_root):
    """The map bag's colours (``fuse_map``): each point takes the colour of the pixel it falls on, and a
    point outside the image (or behind the camera) is black rather than a wrapped-around pixel."""
    f = SevenScenes(sevenscenes_root, calibration="community").frame(0)
    cam = f.points(4)
    uv, _ = geo.project(cam, f.K)
    inside = geo.in_image(uv, 640, 480)
    assert inside.mean() > 0.9
    u, v = np.round(uv[inside]).astype(int).T
    rgb = f.point_colors(cam)
    np.testing.assert_array_equal(rgb[inside], f.color[v, u])
    off = np.array([[0.0, 0.0, -1.0], [100.0, 0.0, 1.0]])  # behind the camera; far right of the image
    np.testing.assert_array_equal(f.point_colors(off), np.zeros((2, 3), np.uint8))


def test_sevenscenes_official_split():
    assert set(SCENES) == {"chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"}
    assert split_sequences("redkitchen", "train") == [
        "seq-01",
        "seq-02",
        "seq-05",
        "seq-07",
        "seq-08",
        "seq-11",
        "seq-13",
    ]
    assert split_sequences("heads", "test") == ["seq-01"]
    for scene in SCENES:
        assert not set(split_sequences(scene, "train")) & set(split_sequences(scene, "test"))


def test_rgbdv2_frame_shapes_units_and_pose(rgbdv2_root):
    scene = RGBDScenesV2(rgbdv2_root, "scene_01")
    assert scene.indices == [0, 50, 100, 150, 200] and len(scene.poses) == 888
    f0, f50 = scene.frame(0), scene.frame(50)
    assert np.allclose(f0.pose, np.eye(4), atol=1e-6)
    assert f0.depth.dtype == np.float32 and f0.depth.shape == (480, 640)
    assert 0.3 < np.median(f0.depth[f0.depth > 0]) < 4.0  # 0.1 mm units -> metres
    assert reprojection_error(f0, f50) < 0.02


def test_rgbdv2_wrong_depth_scale_breaks_reprojection(rgbdv2_root):
    # max depth raised so that the 10x too far depth is not simply dropped
    scene = RGBDScenesV2(rgbdv2_root, 1, cfg=DataConfig(max_depth=100.0), depth_scale=1000.0)
    assert reprojection_error(scene.frame(0), scene.frame(50)) > 0.05


@pytest.mark.parametrize(
    "scene, sequence, shape, fx, first",
    [
        ("hololens", "seq-000", (360, 540), 495.5677570093, 3),
        ("bundlefusion-apt0", "seq-01", (480, 640), 582.871, 0),
    ],
)
def test_frames_layout_loader_shapes_units_and_reprojection(frames_root, scene, sequence, shape, fx, first):
    seq = FramesSequence(frames_root, scene, sequence)
    assert seq.indices[0] == first and seq.calibration == "registered"
    assert abs(seq.K[0, 0] - fx) < 1e-6  # read from the scene's camera-intrinsics.txt
    fa, fb = seq.frame(seq.indices[10]), seq.frame(seq.indices[11])
    assert fa.color.shape == shape + (3,) and fa.depth.shape == shape and fa.depth.dtype == np.float32
    assert 0.3 < np.median(fa.depth[fa.depth > 0]) < 4.0 and fa.dataset == "frames"
    assert np.array_equal(fa.K, fa.K_depth) and np.array_equal(fa.depth_in_color(), fa.depth)  # registered
    assert reprojection_error(fa, fb) < 0.02
    # the check can fail: neighbouring frames' ground truth with 5 cm along the optical axis is off
    fb.pose = fb.pose @ geo.make_pose(np.eye(3), [0, 0, 0.05])
    assert reprojection_error(fa, fb) > 0.03


def test_frames_layout_gaps_depth_scale_and_errors(frames_root, tmp_path):
    assert 237 not in FramesSequence(frames_root, "hololens", "seq-000").indices  # the source's gap is kept
    wrong = FramesSequence(
        frames_root, "bundlefusion-apt0", "seq-01", cfg=DataConfig(max_depth=100.0), depth_scale=100.0
    )
    right = FramesSequence(frames_root, "bundlefusion-apt0", "seq-01")
    assert np.allclose(wrong.depth(5)[right.depth(5) > 0], 10 * right.depth(5)[right.depth(5) > 0], rtol=1e-5)
    (tmp_path / "room" / "seq-a").mkdir(parents=True)
    with pytest.raises(DataError, match=r"room/seq-a: no frames"):
        FramesSequence(tmp_path, "room", "seq-a")
    for p in (frames_root / "bundlefusion-apt0" / "seq-01").glob("frame-000000.*"):
        shutil.copy(p, tmp_path / "room" / "seq-a" / p.name)
    with pytest.raises(DataError, match=r"room/camera-intrinsics\.txt: camera intrinsics file not found"):
        FramesSequence(tmp_path, "room", "seq-a")
    with pytest.raises(DataError, match=r"depth scale -1.0"):
        FramesSequence(frames_root, "hololens", "seq-000", depth_scale=-1)


def _copy_seq(src_root, dst_root, frames):
    dst = dst_root / "redkitchen" / "seq-01"
    dst.mkdir(parents=True)
    for i in frames:
        for p in (src_root / "redkitchen" / "seq-01").glob(f"frame-{i:06d}.*"):
            shutil.copy(p, dst / p.name)
    return dst


def test_bad_frame_files_name_the_file(sevenscenes_root, tmp_path):
    dst = _copy_seq(sevenscenes_root, tmp_path, [0, 1, 2, 3])
    seq = SevenScenes(tmp_path, "redkitchen", "seq-01")
    (dst / "frame-000001.depth.png").unlink()
    with pytest.raises(DataError, match=r"frame-000001\.depth\.png: depth image not found"):
        seq.frame(1)
    cv2.imwrite(str(dst / "frame-000002.depth.png"), np.zeros((480, 640), np.uint8))
    with pytest.raises(DataError, match=r"frame-000002\.depth\.png: depth image is uint8.*expected.*uint16"):
        seq.frame(2)
    cv2.imwrite(str(dst / "frame-000003.depth.png"), np.zeros((240, 320), np.uint16))
    with pytest.raises(DataError, match=r"frame-000003\.depth\.png: depth image is 320x240, expected 640x480"):
        seq.frame(3)
    T = np.loadtxt(dst / "frame-000000.pose.txt")
    T[:3, :3] *= 1.1
    np.savetxt(dst / "frame-000000.pose.txt", T)
    with pytest.raises(DataError, match=r"frame-000000\.pose\.txt: pose: not orthonormal"):
        seq.frame(0)
    (tmp_path / "redkitchen" / "seq-02").mkdir()
    with pytest.raises(DataError, match=r"seq-02: no frames"):
        SevenScenes(tmp_path, "redkitchen", "seq-02")


def test_metadata_round_trip_and_missing_cloud(tmp_path, sevenscenes_root):
    seq = SevenScenes(sevenscenes_root)
    f = seq.frame(0)
    data = tmp_path / "data"
    (data / "redkitchen").mkdir(parents=True)
    np.savetxt(data / "redkitchen" / "camera-intrinsics.txt", f.K)
    shutil.copy(f.color_path, data / "redkitchen" / "img.color.jpg")
    cv2.imwrite(str(data / "redkitchen" / "img.depth.png"), np.round(f.depth * 1000).astype(np.uint16))
    np.save(data / "redkitchen" / "cloud.npy", f.points(8).astype(np.float32))
    rec = dict(
        scene_name="redkitchen",
        image_file="redkitchen/img.color.jpg",
        depth_file="redkitchen/img.depth.png",
        cloud_file="redkitchen/cloud.npy",
        overlap=1.0,
        cloud_to_image=np.eye(4),
    )
    write_metadata(tmp_path / "metadata" / "test.pkl", [rec])
    [back] = read_metadata(tmp_path / "metadata" / "test.pkl")
    pair = load_pair(data, back)
    assert pair.image.shape == (480, 640, 3) and pair.points.dtype == np.float32 and pair.points.shape[1] == 3
    assert np.abs(pair.depth - f.depth).max() < 1e-3 and pair.K[0, 0] == 585.0 and pair.scene == "redkitchen"
    with pytest.raises(DataError, match=r"missing\.npy: point cloud \(\.npy\) not found"):
        load_pair(data, dict(back, cloud_file="redkitchen/missing.npy"))
    with pytest.raises(DataError, match=r"missing keys \['overlap'\]"):
        write_metadata(tmp_path / "bad.pkl", [{k: v for k, v in rec.items() if k != "overlap"}])
