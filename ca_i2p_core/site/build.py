"""Build a site map from posed RGB-D frames (``ca-i2p map build``): keyframes chosen by motion, the fused
cloud, the manifest and the feature cache. Frames come one at a time (a dataset sequence, or a bag read
by msg_tools), so a long recording never has to fit in memory.

A frame becomes a keyframe when it is the first, or when the camera moved ``keyframe_translation_m`` or
turned ``keyframe_rotation_deg`` from the last keyframe. Every frame's depth goes into the cloud (every
``cloud_pixel_stride``-th pixel, ``cloud_voxel`` grid, coloured from its image).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import Keyframe
from ca_i2p_core.appearance.xfeat import XFeat
from ca_i2p_core.cloud_io import write_ply
from ca_i2p_core.config import SiteConfig
from ca_i2p_core.data.build_pairs import in_ranges
from ca_i2p_core.data.frames import write_depth_mm
from ca_i2p_core.site.format import (
    CLOUD,
    FORMAT,
    KEYFRAMES,
    MANIFEST,
    VERSION,
    SiteError,
    digest,
    keyframe_files,
    write_manifest,
)
from ca_i2p_core.site.load import compute_features, extractor_id, write_features

FUSE_EVERY = 50  # frames between voxel passes over the growing cloud (bounds its memory)


@dataclass
class SiteFrame:
    """A posed RGB-D frame: depth registered to the colour image (same pixels, same K)."""

    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray | None  # (H, W) float32 metres, 0 = invalid
    K: np.ndarray  # (3, 3)
    T_map_cam: np.ndarray | None  # (4, 4) colour camera in the map
    source: str  # where it came from (dataset frame id, bag topic and stamp): named in errors


def check_frame(f: SiteFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth, K, T_map_cam) validated; SiteError naming the frame's source and what is wrong."""
    h, w = f.color.shape[:2]
    if f.depth is None:
        raise SiteError(f"{f.source}: no depth image; a site needs depth registered to each colour image")
    if f.depth.shape != (h, w):
        raise SiteError(
            f"{f.source}: depth is {f.depth.shape[1]}x{f.depth.shape[0]} but the colour image is {w}x{h}; "
            "expected depth registered to the colour image (same pixels, same K)"
        )
    if f.T_map_cam is None:
        raise SiteError(f"{f.source}: no camera pose; every frame of a site needs its pose in the map")
    try:
        K = geo.validate_intrinsics(f.K)
        T = geo.validate_pose(np.asarray(f.T_map_cam, dtype=np.float64), atol=1e-3, what="camera pose")
    except geo.GeometryError as err:
        raise SiteError(f"{f.source}: {err}") from None
    if abs(K[0, 2] - (w - 1) / 2) > w / 2 or abs(K[1, 2] - (h - 1) / 2) > h / 2:
        raise SiteError(f"{f.source}: K's principal point {K[:2, 2].tolist()} lies outside the {w}x{h} image")
    return f.depth, K, geo.make_pose(geo.nearest_rotation(T[:3, :3]), T[:3, 3])


def moved_enough(T_last: np.ndarray | None, T: np.ndarray, cfg: SiteConfig) -> bool:
    if T_last is None:
        return True
    step = float(np.linalg.norm(T[:3, 3] - T_last[:3, 3]))
    turn = geo.rotation_angle_deg(T_last[:3, :3].T @ T[:3, :3])
    return step >= cfg.keyframe_translation_m or turn >= cfg.keyframe_rotation_deg


class _Cloud:
    """The fused, coloured cloud, voxel-downsampled every FUSE_EVERY frames."""

    def __init__(self, cfg: SiteConfig):
        self.cfg, self.pending = cfg, 0
        self.parts: list[np.ndarray] = []
        self.colors: list[np.ndarray] = []

    def add(self, depth: np.ndarray, color: np.ndarray, K: np.ndarray, T: np.ndarray) -> None:
        s = self.cfg.cloud_pixel_stride
        v, u = np.nonzero((depth[::s, ::s] > 0) & (depth[::s, ::s] <= self.cfg.max_depth_m))
        cam, pix = geo.backproject(depth, K, np.stack([u, v], axis=1) * s)
        self.parts.append(geo.transform(T, cam))
        self.colors.append(color[pix[:, 1], pix[:, 0]].astype(np.float32))
        self.pending += 1
        if self.pending >= FUSE_EVERY:
            self._fuse()

    def _fuse(self) -> None:
        if self.parts:
            pts, rgb = geo.voxel_downsample(
                np.concatenate(self.parts), self.cfg.cloud_voxel, np.concatenate(self.colors)
            )
            self.parts, self.colors, self.pending = [pts], [rgb], 0

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        self._fuse()
        if not self.parts:
            return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        return self.parts[0], np.clip(np.round(self.colors[0]), 0, 255).astype(np.uint8)


def prepare_folder(out: Path, force: bool) -> None:
    if out.exists():
        if not force:
            raise SiteError(f"{out}: exists already; pass --force to replace it")
        if not (out / MANIFEST).is_file() and any(out.iterdir()):
            raise SiteError(f"{out}: exists and is not a site folder; refusing to replace it")
        shutil.rmtree(out)
    (out / KEYFRAMES).mkdir(parents=True)


def build_site(
    frames: Iterable[SiteFrame],
    out,
    cfg_appearance,
    cfg: SiteConfig | None = None,
    provenance: dict | None = None,
    frame_id: str = "map",
    force: bool = False,
    total: int | None = None,
    progress: bool = True,
) -> dict:
    """Write the site folder ``out`` from ``frames`` (in recording order); returns its manifest."""
    cfg, out, started = cfg or SiteConfig(), Path(out), time.perf_counter()
    prepare_folder(out, force)
    cloud, last, seen = _Cloud(cfg), None, 0
    keyframes: list[Keyframe] = []
    for f in tqdm(frames, total=total, desc=f"site {out.name}", disable=not progress, unit="frame"):
        depth, K, T = check_frame(f)
        seen += 1
        cloud.add(depth, f.color, K, T)
        if moved_enough(last, T, cfg):
            keyframes.append(_write_keyframe(out, f.color, depth, K, T, len(keyframes), f.source, cfg))
            last = T
    if not keyframes:
        raise SiteError("no frames to build a site from (check the input's frame range or topics)")
    points, colors = cloud.result()
    write_ply(out / CLOUD, points, colors)
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "frame_id": frame_id,
        "units": "metres",
        "provenance": provenance or {},
        "counts": {"frames": seen, "keyframes": len(keyframes), "cloud_points": len(points)},
        "keyframe_rule": {"translation_m": cfg.keyframe_translation_m, "rotation_deg": cfg.keyframe_rotation_deg},
        "cloud": {"voxel_m": cfg.cloud_voxel, "pixel_stride": cfg.cloud_pixel_stride},
        "digest": digest(out, keyframes),
    }
    write_manifest(out, manifest, keyframes)
    xfeat = XFeat(cfg_appearance)
    arrays = compute_features(out, keyframes, xfeat, cfg, progress)
    write_features(out, arrays, manifest["digest"], extractor_id(cfg_appearance, cfg))
    manifest["counts"]["lifted_features"] = int(len(arrays["descriptors"]))
    manifest["seconds"] = round(time.perf_counter() - started, 1)
    return manifest


def _write_keyframe(out: Path, color, depth, K, T, index: int, source: str, cfg: SiteConfig) -> Keyframe:
    h, w = color.shape[:2]
    kf = Keyframe(f"{index:06d}", K, T, w, h, source)
    color_path, depth_path = keyframe_files(out, kf.name)
    bgr = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(color_path), bgr, [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality]):
        raise SiteError(f"{color_path}: could not write the keyframe image")
    write_depth_mm(depth_path, depth)
    return kf


def dataset_frames(source, frames: list | None = None) -> tuple[list[int], Iterable[SiteFrame]]:
    """(the frame indices in the ranges [(A, B), ...], their SiteFrames) of a dataset loader
    (``data.build_pairs.open_sources``); depth comes registered to the colour image (``RGBDFrame.depth_in_color``)."""
    chosen = in_ranges(source.indices, frames)

    def read():
        for i in chosen:
            fr = source.frame(i)
            yield SiteFrame(fr.color, fr.depth_in_color(), fr.K, fr.pose, fr.color_path or fr.frame_id)

    return chosen, read()
