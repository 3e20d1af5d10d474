"""Dataset -> rosbag2 MCAP bag (``ca-i2p bag convert``).

Per image, all with the image's stamp: ``/camera/color/image_raw`` (rgb8), ``/camera/color/camera_info``,
``/camera/depth/image_raw`` (``--with-depth``: 16UC1 mm, aligned with the colour image, same camera
info), the cloud, and ``/ground_truth/pose`` (PoseStamped: the camera optical frame in the cloud's frame,
i.e. the inverse of ``cloud_to_image``).

Clouds:
- ``--mode pairs`` on a sequence (7scenes, rgbdv2, frames): each image's own fragment on ``/cloud/points``,
  fused on the fly from the image's frame and the frames following it (``DataConfig.fragment_frames``
  frames inside ``--frames``, every ``fragment_pixel_stride``-th depth pixel, ``fragment_voxel`` grid;
  ``build_pairs.fuse_fragment``), in the dataset's world frame (frame id ``world``);
- ``--mode pairs`` on ``--dataset pairs``: each record of a ``ca-i2p build-pairs`` metadata file, its
  cloud in its own frame (frame id ``fragment``), ground truth from the record's ``cloud_to_image``;
- ``--mode map``: one map on ``/map/points`` (frame ``map`` = the dataset's world frame, reliable +
  transient-local) fused from every frame in ``--frames`` (``BagConfig.map_pixel_stride``, voxel grid of
  ``BagConfig.map_voxel``, coloured from the images), written before the first image with its stamp.

Stamps: frame index i of a sequence is stamped ``epoch + i / frame_rate`` (record k of a pairs file:
``epoch + k / frame_rate``); nothing depends on the clock, so a conversion is reproducible byte for byte.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import BagConfig, DataConfig
from ca_i2p_core.data.attribution import attribution, attributions
from ca_i2p_core.data.build_pairs import as_ranges, in_ranges
from ca_i2p_core.data.pairs import read_metadata
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_writer import BagWriter, qos
from msg_tools.camera_info import CameraModel, make_camera_info
from msg_tools.errors import BagError
from msg_tools.images import numpy_to_image
from msg_tools.pointcloud import numpy_to_cloud
from msg_tools.poses import pose_stamped
from msg_tools.topics import (
    CAMERA_FRAME,
    CLOUD_TOPIC,
    DEPTH_TOPIC,
    FRAGMENT_FRAME,
    GT_TOPIC,
    IMAGE_TOPIC,
    INFO_TOPIC,
    MAP_FRAME,
    MAP_TOPIC,
    TOPIC_TYPES,
    WORLD_FRAME,
)

DATASETS = ("7scenes", "rgbdv2", "frames", "pairs")
MODES = ("pairs", "map")


@dataclass
class ConvertOptions:
    dataset: str
    root: str
    out: str
    metadata: str | None = None  # --dataset pairs: the build-pairs metadata .pkl
    frames: tuple | list | None = None  # (A, B) or [(A, B), ...] frame ranges (one record range for --dataset pairs)
    stride: int | None = None  # an image at frames A, A+K, ...; None: DataConfig.image_stride (pairs), 1 (map)
    mode: str = "pairs"
    compression: str = "zstd"
    with_depth: bool = False
    force: bool = False
    scene: str | None = None  # 7scenes: redkitchen; rgbdv2: 1; frames: required
    sequence: str | None = None  # 7scenes: seq-01; frames: the scene's only sequence
    calibration: str = "none"  # 7scenes colour calibration (see SevenScenes)
    depth_scale: float | None = None  # frames: depth PNG units a metre (None: DataConfig.frames_depth_scale)


@dataclass
class View:
    """One image to write: what the bag needs of a frame or of a pair."""

    stamp_ns: int
    image: np.ndarray
    K: np.ndarray
    T_cloud_cam: np.ndarray
    depth: np.ndarray | None
    points: np.ndarray | None = None  # pairs mode: the image's own cloud


def stamp_ns(index: int, cfg: BagConfig) -> int:
    return int(cfg.epoch_sec) * NS_PER_S + int(round(index * NS_PER_S / cfg.frame_rate))


def open_sequence(opts: ConvertOptions, data_cfg: DataConfig):
    from ca_i2p_core.data import FramesSequence, RGBDScenesV2, SevenScenes
    from ca_i2p_core.data.frames_layout import scene_sequences

    if opts.dataset == "7scenes":
        return SevenScenes(opts.root, opts.scene or "redkitchen", opts.sequence or "seq-01", opts.calibration, data_cfg)
    if opts.dataset == "rgbdv2":
        return RGBDScenesV2(opts.root, opts.scene or 1, data_cfg)
    if not opts.scene:
        raise BagError("--dataset frames needs --scene (a folder of --root with camera-intrinsics.txt)")
    sequence = opts.sequence
    if sequence is None:
        seqs = [q for _, q in scene_sequences(opts.root, [opts.scene])]
        if len(seqs) != 1:
            raise BagError(f"{opts.root}/{opts.scene} has sequences {seqs}: name one with --sequence")
        sequence = seqs[0]
    return FramesSequence(opts.root, opts.scene, sequence, data_cfg, opts.depth_scale)


def select(indices: list[int], frames: tuple | list | None, stride: int) -> tuple[list[int], list[int]]:
    """(every existing frame in the ranges [A, B), ..., the image frames: those at A, A + K, A + 2K, ... of
    each range that exist)."""
    ranges = as_ranges(frames) or [(indices[0], indices[-1] + 1)]
    pool = in_ranges(indices, ranges)
    text = ",".join(f"{a}:{b}" for a, b in ranges)
    if not pool:
        raise BagError(f"no frames in --frames {text} (the source has {indices[0]}..{indices[-1]})")
    chosen = [i for a, b in ranges for i in pool if a <= i < b and (i - a) % stride == 0]
    if not chosen:
        raise BagError(f"no frame at A + k x {stride} in --frames {text}; frames there: {pool[:10]}...")
    return pool, chosen


def depth_mm(depth_m: np.ndarray) -> np.ndarray:
    mm = np.round(np.asarray(depth_m, dtype=np.float64) * 1000.0)
    mm[~np.isfinite(mm) | (mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def fuse_map(source, members: list[int], cfg: BagConfig, progress: bool) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 world points and (N, 3) uint8 colours of the frames' depth on a voxel grid."""
    points, colours = [], []
    for i in tqdm(members, desc="fuse map", disable=not progress, leave=False):
        frame = source.frame(i)
        cam = frame.points(cfg.map_pixel_stride)
        points.append(geo.transform(frame.pose, cam))
        colours.append(frame.point_colors(cam).astype(np.float32))
    pts, rgb = geo.voxel_downsample(np.concatenate(points), cfg.map_voxel, np.concatenate(colours))
    return pts.astype(np.float32), np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def sequence_views(
    source, chosen: list[int], pool: list[int], mode: str, with_depth: bool, data_cfg: DataConfig, cfg: BagConfig
):
    from ca_i2p_core.data.build_pairs import fuse_fragment

    for i in chosen:
        frame = source.frame(i)
        view = View(stamp_ns(i, cfg), frame.color, frame.K, frame.pose, frame.depth_in_color() if with_depth else None)
        if mode == "pairs":
            members = [j for j in pool if i <= j < i + data_cfg.fragment_frames]
            local, T_world_first = fuse_fragment(source, members, data_cfg, data_cfg.fragment_voxel)
            view.points = geo.transform(T_world_first, local.astype(np.float64)).astype(np.float32)
        yield view


def pair_views(opts: ConvertOptions, cfg: BagConfig):
    from ca_i2p_core.data import load_pair

    if not opts.metadata:
        raise BagError("--dataset pairs needs --metadata PAIRS.pkl (written by ca-i2p build-pairs)")
    records = read_metadata(opts.metadata)
    root = Path(opts.root)
    if records and not (root / records[0]["scene_name"]).is_dir() and (root / "data").is_dir():
        root = root / "data"  # --root given as build-pairs' --out
    ranges = as_ranges(opts.frames)
    if ranges and len(ranges) > 1:
        raise BagError("--dataset pairs takes one --frames range A:B of records")
    lo, hi = ranges[0] if ranges else (0, len(records))
    keys = list(range(len(records)))[lo:hi][:: opts.stride or 1]
    if not keys:
        raise BagError(f"{opts.metadata}: no records in --frames {lo}:{hi} ({len(records)} records)")
    for k in keys:
        pair = load_pair(root, records[k])
        yield View(
            stamp_ns(k, cfg),
            pair.image,
            pair.K,
            geo.invert(pair.cloud_to_image),
            pair.depth if opts.with_depth else None,
            pair.points,
        )


def convert(
    opts: ConvertOptions, cfg: BagConfig | None = None, data_cfg: DataConfig | None = None, progress: bool = True
) -> dict:
    """Write the bag; returns a summary (counts per topic, size, seconds)."""
    cfg, data_cfg = cfg or BagConfig(), data_cfg or DataConfig()
    if opts.dataset not in DATASETS:
        raise BagError(f"unknown dataset {opts.dataset!r}; expected one of {DATASETS}")
    if opts.mode not in MODES:
        raise BagError(f"unknown mode {opts.mode!r}; expected one of {MODES}")
    if opts.dataset == "pairs" and opts.mode == "map":
        raise BagError("--mode map fuses a sequence's frames: use --dataset 7scenes, rgbdv2 or frames")
    stride = opts.stride or (data_cfg.image_stride if opts.mode == "pairs" else 1)
    if stride < 1:
        raise BagError(f"--stride must be >= 1, got {stride}")
    started = time.perf_counter()
    if opts.dataset == "pairs":
        views, n_views, map_cloud = pair_views(opts, cfg), None, None
        source_attribution = "; ".join(attributions(read_metadata(opts.metadata))) if opts.metadata else ""
        cloud_frame, source_text = FRAGMENT_FRAME, f"pairs {opts.metadata}"
    else:
        source = open_sequence(opts, data_cfg)
        pool, chosen = select(source.indices, opts.frames, stride)
        map_cloud = fuse_map(source, pool, cfg, progress) if opts.mode == "map" else None
        views, n_views = sequence_views(source, chosen, pool, opts.mode, opts.with_depth, data_cfg, cfg), len(chosen)
        cloud_frame = MAP_FRAME if opts.mode == "map" else WORLD_FRAME
        calibration = getattr(source, "calibration", "registered")
        source_attribution = attribution(opts.dataset, source.scene)
        source_text = (
            f"{opts.dataset} {source.scene}/{getattr(source, 'sequence', '')} frames "
            f"{pool[0]}:{pool[-1] + 1} stride {stride} calibration {calibration}"
        )
    custom = {
        "ca_i2p.source": f"{source_text}, mode {opts.mode}",
        "ca_i2p.command": "ca-i2p bag convert",
        "ca_i2p.attribution": source_attribution,
    }
    sensor = qos(depth=cfg.sensor_qos_depth)
    with BagWriter(opts.out, opts.compression, opts.force, custom) as bag:
        bag.add_topic(IMAGE_TOPIC, TOPIC_TYPES[IMAGE_TOPIC], sensor)
        bag.add_topic(INFO_TOPIC, TOPIC_TYPES[INFO_TOPIC], sensor)
        if opts.with_depth:
            bag.add_topic(DEPTH_TOPIC, TOPIC_TYPES[DEPTH_TOPIC], sensor)
        if map_cloud is not None:
            bag.add_topic(MAP_TOPIC, TOPIC_TYPES[MAP_TOPIC], qos(transient_local=True, depth=cfg.map_qos_depth))
        else:
            bag.add_topic(CLOUD_TOPIC, TOPIC_TYPES[CLOUD_TOPIC], sensor)
        bag.add_topic(GT_TOPIC, TOPIC_TYPES[GT_TOPIC], sensor)
        first = True
        for view in tqdm(views, total=n_views, desc=f"bag {Path(opts.out).name}", disable=not progress):
            t = view.stamp_ns
            if first and map_cloud is not None:
                bag.write(MAP_TOPIC, t, numpy_to_cloud(map_cloud[0], MAP_FRAME, t, rgb=map_cloud[1]))
            first = False
            h, w = view.image.shape[:2]
            bag.write(IMAGE_TOPIC, t, numpy_to_image(view.image, "rgb8", CAMERA_FRAME, t))
            bag.write(INFO_TOPIC, t, make_camera_info(CameraModel(view.K, w, h, frame_id=CAMERA_FRAME), t))
            if view.depth is not None:
                bag.write(DEPTH_TOPIC, t, numpy_to_image(depth_mm(view.depth), "16UC1", CAMERA_FRAME, t))
            if view.points is not None:
                bag.write(CLOUD_TOPIC, t, numpy_to_cloud(view.points, cloud_frame, t))
            bag.write(GT_TOPIC, t, pose_stamped(view.T_cloud_cam, cloud_frame, t))
        counts = dict(bag.counts)
    return {
        "bag": str(opts.out),
        "counts": counts,
        "seconds": time.perf_counter() - started,
        "size_bytes": sum(p.stat().st_size for p in Path(opts.out).iterdir()),
        "map_points": None if map_cloud is None else len(map_cloud[0]),
    }
