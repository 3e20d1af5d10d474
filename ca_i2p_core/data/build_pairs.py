"""Image / point-cloud pairs from raw RGB-D sequences, written in the 2D3D-MATR layout (``pairs.py``).

Construction (design notes, "Benchmarks and metrics"): a *fragment* fuses N consecutive depth frames
(every k-th depth pixel back-projected, moved into the fragment's first colour camera, voxel-grid
downsampled); one *image* every S frames; every image is scored against every fragment of the same
sequence and a pair is kept when its overlap is at or above the threshold (0.5 7-Scenes, 0.3 RGB-D V2).

Overlap of a pair = share of the image's depth pixels (on a grid of every ``overlap_pixel_stride``-th
pixel, back-projected with the image's own depth) whose nearest fragment point in 3D lies within
``gt_dist_3d`` (3.75 cm) AND projects within ``gt_dist_2d`` (8 px) of the pixel: the pixel side of
the ground-truth rule in ``ground_truth.py``. With ``--frames A:B`` both the image and every frame of a
fragment lie in [A, B). A fragment window uses the frames of it that exist (RGB-D V2 in ../shared has
only every 50th frame) and is skipped when it has none.

Images are copied (byte for byte), depth is written as millimetre PNG aligned with the image under
the recorded K (the raw depth for calibration 'none'), clouds as float32 ``.npy``.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import AppearanceConfig, DataConfig
from ca_i2p_core.data import frames_layout, rgbdv2, sevenscenes
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data.frames import DataError, read_intrinsics_txt, write_depth_mm, write_intrinsics_txt
from ca_i2p_core.data.pairs import write_metadata

DATASETS = ("7scenes", "rgbdv2", "frames")
HIST_BINS = np.round(np.arange(0.0, 1.0001, 0.1), 2)


@dataclass
class BuildOptions:
    dataset: str
    root: str
    out: str
    scenes: list = field(default_factory=list)  # empty: every scene of the split found under root
    split: str = "all"
    frames: tuple | None = None  # [A, B) or None for all
    frames_per_fragment: int | None = None  # None: DataConfig.fragment_frames
    image_stride: int | None = None  # None: DataConfig.image_stride
    min_overlap: float | None = None  # None: the paper's threshold of the dataset
    voxel_size: float | None = None  # None: DataConfig.fragment_voxel
    calibration: str = "none"  # 7-Scenes only
    depth_scale: float | None = None  # frames layout only; None: DataConfig.frames_depth_scale
    name: str | None = None  # metadata/<name>.pkl; None: the split
    appearance: bool = False  # lift XFeat descriptors onto each fragment's points (point.appearance_input)


def parse_frames(text: str | None) -> tuple | None:
    """``A:B`` -> (A, B); None / "" -> None (all frames)."""
    ranges = parse_frame_ranges(text)
    if ranges is not None and len(ranges) > 1:
        raise DataError(f"--frames {text!r}: expected one range A:B here")
    return None if ranges is None else ranges[0]


def parse_frame_ranges(text: str | None) -> list[tuple[int, int]] | None:
    """``A:B[,C:D...]`` -> [(A, B), (C, D), ...] (frames A <= i < B, or C <= i < D, ...); None / "" -> None."""
    if text in (None, ""):
        return None
    ranges = []
    for part in str(text).split(","):
        try:
            a, b = (int(x) for x in part.split(":"))
        except ValueError:
            raise DataError(f"--frames {text!r}: expected A:B[,C:D...] with integers A < B") from None
        if not 0 <= a < b:
            raise DataError(f"--frames {text!r}: expected 0 <= A < B in every range")
        ranges.append((a, b))
    return ranges


def as_ranges(frames) -> list[tuple[int, int]] | None:
    """One range (A, B) or a list of them, as a list; None stays None (all frames)."""
    if frames is None or len(frames) == 0:
        return None
    return [tuple(frames)] if isinstance(frames[0], int | np.integer) else [tuple(r) for r in frames]


def in_ranges(indices, frames) -> list[int]:
    """The indices inside any of the ranges (``as_ranges``; all of them for None), in their order."""
    ranges = as_ranges(frames)
    return [i for i in indices if ranges is None or any(a <= i < b for a, b in ranges)]


def open_sources(opts: BuildOptions, cfg: DataConfig) -> list:
    """One loader per sequence (7-Scenes) or scene (RGB-D V2) of the split that exists under root."""
    root = Path(opts.root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset root not found")
    found: Sequence[tuple[str, str | None]]  # (scene, sequence folder); an RGB-D V2 scene has no sequence (None)
    make: Callable[[str, Any], frames_layout.FrameFolder | rgbdv2.RGBDScenesV2]
    if opts.dataset == "7scenes":
        scenes = opts.scenes or [s for s in sevenscenes.SCENES if (root / s).is_dir()]
        wanted = [(s, q) for s in scenes for q in sevenscenes.split_sequences(s, opts.split)]
        found = [(s, q) for s, q in wanted if (root / s / q).is_dir()]
        missing = [f"{s}/{q}" for s, q in wanted if (s, q) not in found]
        make = lambda s, q: sevenscenes.SevenScenes(root, s, q, opts.calibration, cfg)  # noqa: E731
    elif opts.dataset == "rgbdv2":
        allowed = rgbdv2.split_scenes(opts.split)
        numbers = [rgbdv2.scene_number(s) for s in opts.scenes] or allowed
        outside = [n for n in numbers if n not in allowed]
        if outside:
            raise DataError(f"RGB-D Scenes V2 scenes {outside} are not in split {opts.split!r} ({allowed})")
        scene_names = [f"scene_{n:02d}" for n in numbers]
        found = [(s, None) for s in scene_names if (root / "imgs" / s).is_dir()]
        missing = [s for s in scene_names if (s, None) not in found]
        make = lambda s, q: rgbdv2.RGBDScenesV2(root, s, cfg)  # noqa: E731
    elif opts.dataset == "frames":
        if opts.split != "all":
            raise DataError(
                f"the frames layout has no official splits; got --split {opts.split!r} (use --scenes and --frames)"
            )
        found = frames_layout.scene_sequences(root, opts.scenes or None)
        missing = []
        make = lambda s, q: frames_layout.FramesSequence(root, s, q, cfg, opts.depth_scale)  # noqa: E731
    else:
        raise DataError(f"unknown dataset {opts.dataset!r}; expected one of {DATASETS}")
    if missing and opts.scenes:
        shown = ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
        print(
            f"build-pairs: {len(missing)} folders of split {opts.split!r} not under {root}, skipped ({shown})",
            file=sys.stderr,
        )
    if not found:
        raise DataError(
            f"{root}: none of the {opts.dataset} folders of split {opts.split!r} found "
            f"(looked for {', '.join(missing) or 'any scene'})"
        )
    return [make(s, q) for s, q in found]


def windows(indices: list[int], frames: tuple | None, length: int) -> list[list[int]]:
    """Fragment windows [s, s + length) from the range start, inside the range, with their existing frames."""
    have = set(indices)
    lo, hi = frames if frames else (indices[0], indices[-1] + 1)
    out = []
    for start in range(lo, hi - length + 1, length):
        members = [i for i in range(start, start + length) if i in have]
        if members:
            out.append(members)
    return out


def image_frames(indices: list[int], frames: tuple | None, stride: int) -> list[int]:
    lo, hi = frames if frames else (indices[0], indices[-1] + 1)
    have = set(indices)
    return [i for i in range(lo, hi, stride) if i in have]


def fuse_fragment(source, members: list[int], cfg: DataConfig, voxel: float):
    """(float32 points in the first member's colour camera, T_world_cam of that camera)."""
    first = source.frame(members[0], color=False)
    world_to_first = geo.invert(first.pose)
    parts = []
    for i in members:
        f = first if i == members[0] else source.frame(i, color=False)
        parts.append(geo.transform(world_to_first @ f.pose, f.points(cfg.fragment_pixel_stride)))
    points = geo.voxel_downsample(np.concatenate(parts), voxel)
    return points.astype(np.float32), first.pose


def rel_dir(source) -> str:
    return f"{source.scene}/{source.sequence}" if getattr(source, "sequence", "") else source.scene


def build(opts: BuildOptions, cfg: DataConfig | None = None, progress: bool = True) -> tuple[list[dict], dict]:
    cfg = cfg or DataConfig()
    n_frag = opts.frames_per_fragment or cfg.fragment_frames
    stride = opts.image_stride or cfg.image_stride
    voxel = opts.voxel_size or cfg.fragment_voxel
    default_overlap = {
        "7scenes": cfg.min_overlap_7scenes,
        "rgbdv2": cfg.min_overlap_rgbdv2,
        "frames": cfg.min_overlap_frames,
    }.get(opts.dataset)
    min_overlap = default_overlap if opts.min_overlap is None else opts.min_overlap
    calibration = opts.calibration if opts.dataset == "7scenes" else "registered"
    if n_frag < 1 or stride < 1 or voxel <= 0:
        raise DataError("--frames-per-fragment and --image-stride must be >= 1 and --voxel-size > 0")
    data_dir = Path(opts.out) / "data"
    xfeat = _appearance_extractor() if opts.appearance else None
    records, all_overlaps, cloud_sizes, fragment_counts = [], [], [], []
    sources = open_sources(opts, cfg)
    assert min_overlap is not None  # open_sources refused a dataset without a default
    for source in sources:
        frags = windows(source.indices, opts.frames, n_frag)
        images = image_frames(source.indices, opts.frames, stride)
        if not frags or not images:
            continue
        rel = rel_dir(source)
        _write_intrinsics(data_dir / source.scene / "camera-intrinsics.txt", source.K)
        fused = []
        for members in tqdm(frags, desc=f"fuse {rel}", disable=not progress, leave=False):
            pts, pose = fuse_fragment(source, members, cfg, voxel)
            fused.append((members, pts, pose, cKDTree(pts.astype(np.float64))))
        kept_images = {}
        for index in tqdm(images, desc=f"pair {rel}", disable=not progress, leave=False):
            frame = source.frame(index, color=False)
            depth = frame.depth_in_color()
            pixels, pixel_points = gt.depth_pixels(depth, frame.K, cfg.overlap_pixel_stride)
            for members, pts, pose, tree in fused:
                T = geo.invert(frame.pose) @ pose
                ov = gt.pixel_overlap(
                    pixels, pixel_points, pts.astype(np.float64), tree, T, frame.K, cfg.gt_dist_3d, cfg.gt_dist_2d
                )
                all_overlaps.append(ov)
                if ov < min_overlap:
                    continue
                kept_images[index] = (frame, depth)
                records.append(
                    dict(
                        scene_name=source.scene,
                        image_file=f"{rel}/frame-{index:06d}.color{Path(frame.color_path).suffix}",
                        depth_file=f"{rel}/frame-{index:06d}.depth.png",
                        cloud_file=f"{rel}/cloud-{members[0]:06d}-{n_frag:03d}f.npy",
                        overlap=float(ov),
                        cloud_to_image=T,
                        pair_id=f"{rel}/{index:06d}/{members[0]:06d}-{n_frag:03d}f",
                        dataset=source.dataset,
                        sequence=getattr(source, "sequence", ""),
                        image_frame=int(index),
                        cloud_frames=[int(i) for i in members],
                        calibration=calibration,
                        fragment_voxel=float(voxel),
                        depth_scale=1000.0,
                    )
                )
        used = {r["cloud_file"] for r in records if r["scene_name"] == source.scene}
        for members, pts, pose, _ in fused:
            path = f"{rel}/cloud-{members[0]:06d}-{n_frag:03d}f.npy"
            if path in used:
                (data_dir / path).parent.mkdir(parents=True, exist_ok=True)
                np.save(data_dir / path, pts)
                cloud_sizes.append(len(pts))
                fragment_counts.append(len(members))
                if opts.appearance:
                    lifted = path.replace(".npy", "-appearance.npz")
                    _write_appearance(data_dir / lifted, source, members, set(images), pts, pose, xfeat)
                    for r in records:
                        if r["cloud_file"] == path:
                            r["appearance_file"] = lifted
        for index, (frame, depth) in kept_images.items():
            dst = data_dir / rel / f"frame-{index:06d}.color{Path(frame.color_path).suffix}"
            shutil.copyfile(frame.color_path, dst)
            write_depth_mm(data_dir / rel / f"frame-{index:06d}.depth.png", depth)
    name = opts.name or opts.split
    write_metadata(Path(opts.out) / "metadata" / f"{name}.pkl", records)
    summary = _summary(
        opts,
        records,
        all_overlaps,
        cloud_sizes,
        fragment_counts,
        dict(
            frames_per_fragment=n_frag,
            image_stride=stride,
            voxel_size=voxel,
            min_overlap=min_overlap,
            calibration=calibration,
            name=name,
        ),
    )
    with open(Path(opts.out) / "metadata" / f"{name}.summary.json", "w") as f:
        json.dump(summary, f, indent=2)
    return records, summary


def _write_appearance(path: Path, source, members: list[int], images: set[int], points, T_world_cloud, xfeat) -> None:
    """The fragment's point descriptors (float16) and seen mask, lifted from the frames of the fragment that
    are no pair's image (no pair sees its own image's descriptors in its cloud: at run time the keyframes
    never hold the camera's view), at most ``appearance.lift_max_views`` of them."""
    from ca_i2p_core.appearance.point_descriptors import View, lift_descriptors, spread_views

    cfg = xfeat.cfg
    used = spread_views([m for m in members if m not in images], cfg.lift_max_views)
    views = []
    for i in used:
        f = source.frame(i)
        views.append(View(f.color, f.depth_in_color(), f.K, geo.invert(f.pose) @ T_world_cloud))
    descriptors, seen = lift_descriptors(points, views, xfeat, cfg.lift_depth_tolerance_m)
    np.savez(path, descriptors=descriptors.astype(np.float16), seen=seen, frames=np.asarray(used, dtype=np.int64))


def _appearance_extractor():
    from ca_i2p_core.appearance.xfeat import XFeat

    return XFeat(AppearanceConfig())


def _write_intrinsics(path: Path, K: np.ndarray) -> None:
    """Two runs into one folder must agree on K (e.g. both 'none' or both 'community')."""
    if path.is_file():
        old = read_intrinsics_txt(path)
        if not np.allclose(old, K):
            raise DataError(
                f"{path}: holds intrinsics {old.tolist()} but this run uses {K.tolist()}; "
                "write a different calibration into a different --out"
            )
        return
    write_intrinsics_txt(path, K)


def _summary(opts, records, overlaps, cloud_sizes, fragment_counts, params) -> dict:
    kept = np.array([r["overlap"] for r in records])
    per_scene: dict[str, int] = {}
    for r in records:
        per_scene[r["scene_name"]] = per_scene.get(r["scene_name"], 0) + 1
    hist = lambda a: np.histogram(a, bins=HIST_BINS)[0].tolist()  # noqa: E731

    def stats(a):
        return {"min": int(np.min(a)), "median": int(np.median(a)), "max": int(np.max(a))} if len(a) else {}

    return dict(
        dataset=opts.dataset,
        root=str(opts.root),
        split=opts.split,
        frames=list(opts.frames) if opts.frames else None,
        **params,
        pairs=len(records),
        candidates=len(overlaps),
        per_scene=per_scene,
        overlap_bins=HIST_BINS.tolist(),
        overlap_hist_kept=hist(kept),
        overlap_hist_candidates=hist(overlaps),
        overlap_mean=float(kept.mean()) if len(kept) else None,
        clouds=len(cloud_sizes),
        points_per_cloud=stats(cloud_sizes),
        frames_per_cloud=stats(fragment_counts),
    )


def format_summary(s: dict) -> str:
    lines = [
        f"{s['pairs']} pairs of {s['candidates']} candidates ({s['dataset']}, split {s['split']}, "
        f"frames {s['frames'] or 'all'}, {s['frames_per_fragment']} frames a fragment, image every "
        f"{s['image_stride']}, voxel {s['voxel_size']} m, overlap >= {s['min_overlap']}, calibration "
        f"{s['calibration']})",
        "per scene: " + ", ".join(f"{k} {v}" for k, v in s["per_scene"].items()),
        f"clouds: {s['clouds']}, points per cloud {s['points_per_cloud']}, frames per cloud {s['frames_per_cloud']}",
        "overlap      kept  candidates",
    ]
    bins = s["overlap_bins"]
    for i, (k, c) in enumerate(zip(s["overlap_hist_kept"], s["overlap_hist_candidates"], strict=True)):
        lines.append(f"  {bins[i]:.1f}-{bins[i + 1]:.1f}  {k:6d}  {c:10d}")
    return "\n".join(lines)
