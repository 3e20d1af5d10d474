"""Training / evaluation samples from a pairs metadata file (2D3D-MATR layout).

A sample is a dict of tensors (batch size 1, as in the paper)::

    image        (C, H, W) float32   gray in [0, 1] minus its own mean (C = 1), or RGB minus each
                                     channel's mean (C = 3) when ``cfg.data.gray`` is False
    depth        (H, W) float32      metres, 0 = invalid (ground truth / metrics only)
    K            (3, 3) float32
    points       (N, 3) float32      N <= cfg.data.max_points: random subset in training,
                                     a fixed subset (seeded by the pair id) in evaluation
    transform    (4, 4) float32      cloud_to_image, updated by the augmentation
    corr_pixels  (M, 2) int64        (u, v) of ground-truth pixel-point pairs (``ground_truth.py``)
    corr_points  (M,) int64          indices into ``points``
    scene, pair_id (str), overlap (float)

Augmentation (training only), in this order, all drawn from the sample's seeded rng:

0. ``novel_view.novel_view`` (``cfg.augment.novel_view_*``): the frame re-rendered from a virtual camera
   near the real one; image, depth and ``cloud_to_image`` change together;
1. ``augment.warp_view`` (``cfg.augment``): zoom / crop and camera roll; image, depth, K and
   ``cloud_to_image`` change together;
2. ``augment.augment_cloud``: density change, ball dropout, noise along the camera rays (after the
   ``max_points`` cap, so N can fall below it);
3. ground truth on the result of 1-2 (pixels and indices are those of the returned sample);
4. ``augment.photometric`` on the image (geometry untouched);
5. the rigid move (design notes "Input"): rotation about the cloud centroid by a random axis and an
   angle uniform in [0, aug_rotation_deg], a translation with sigma aug_translation_sigma per axis,
   and point jitter uniform in +-aug_jitter; applied to the cloud and the transform together, so
   ground-truth indices stay valid.

Ground truth is cached next to the cloud only when the sample is deterministic (evaluation, or a
cloud already under the cap that 1-2 left unchanged: the cache key knows neither K nor the pose);
otherwise it is matched afresh (~0.1 s for 40k points).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import Config
from ca_i2p_core.data import augment as aug
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data.frames import DataError
from ca_i2p_core.data.novel_view import novel_view
from ca_i2p_core.data.pairs import load_pair, pair_id_of, read_metadata
from ca_i2p_core.ops.images import image_tensor


def augment(points: np.ndarray, cloud_to_image: np.ndarray, rng: np.random.Generator, data_cfg):
    """Move the cloud by A (rotation about its centroid + translation) and return (points', T @ A^-1)."""
    c = points.mean(axis=0).astype(np.float64)
    R = geo.random_rotation(rng, data_cfg.aug_rotation_deg)
    t = rng.normal(scale=data_cfg.aug_translation_sigma, size=3)
    A = geo.make_pose(R, c + t - R @ c)
    moved = geo.transform(A, points.astype(np.float64))
    moved += rng.uniform(-data_cfg.aug_jitter, data_cfg.aug_jitter, size=moved.shape)
    return moved.astype(np.float32), cloud_to_image @ geo.invert(A)


def _pair_seed(pair_id: str) -> int:
    return int.from_bytes(hashlib.sha1(pair_id.encode()).digest()[:8], "little")


class PairDataset(Dataset):
    def __init__(self, data_root, metadata, cfg: Config, train: bool = False, cache: bool = True):
        """``metadata``: a ``.pkl`` path or a list of records; ``data_root``: the layout's ``data/`` folder."""
        self.data_root = Path(data_root)
        self.records = read_metadata(metadata) if isinstance(metadata, (str, Path)) else list(metadata)
        self.cfg, self.train, self.cache = cfg, train, cache
        self._calls = 0

    def __len__(self) -> int:
        return len(self.records)

    def _rng(self, index: int) -> np.random.Generator:
        # torch's seed differs per DataLoader worker and per epoch, so workers do not repeat each other
        self._calls += 1
        return np.random.default_rng([torch.initial_seed() & 0xFFFFFFFF, index, self._calls])

    def _cap(self, n: int, pair_id: str, rng: np.random.Generator | None) -> np.ndarray | None:
        cap = self.cfg.data.max_points
        if n <= cap:
            return None
        return geo.random_subset(n, cap, rng if rng is not None else _pair_seed(pair_id))

    def _appearance(self, pair, keep: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The pair's lifted point descriptors under the cap, when the model takes them."""
        if not self.cfg.point.appearance_input:
            return None
        if pair.appearance is None:
            raise DataError(
                f"{pair.pair_id}: no point descriptors, but point.appearance_input is on; build the pairs with "
                "ca-i2p build-pairs --appearance"
            )
        descriptors, seen = pair.appearance
        return (descriptors, seen) if keep is None else (descriptors[keep], seen[keep])

    def __getitem__(self, index: int) -> dict:
        record = self.records[index]
        pair = load_pair(self.data_root, record)
        d = self.cfg.data
        rng = self._rng(index) if self.train else None
        keep = self._cap(len(pair.points), pair.pair_id, rng)
        points = pair.points if keep is None else pair.points[keep]
        appearance = self._appearance(pair, keep)
        image, depth, K, transform = pair.image, pair.depth, pair.K, pair.cloud_to_image
        augmented = self.train and self.cfg.augment.enabled
        changed = False
        if augmented:
            assert rng is not None  # augmented implies train
            novel = novel_view(image, depth, K, transform, rng, self.cfg.augment)
            if novel is not None:
                image, depth, K, transform = novel.image, novel.depth, novel.K, novel.cloud_to_image
            view = aug.warp_view(image, depth, K, transform, rng, self.cfg.augment)
            if view is not None:
                image, depth, K, transform = view.image, view.depth, view.K, view.cloud_to_image
            points, kept, cloud_changed = aug.augment_cloud(points, transform, rng, self.cfg.augment)
            appearance = None if appearance is None else (appearance[0][kept], appearance[1][kept])
            changed = novel is not None or view is not None or cloud_changed
        cache_file = None
        if self.cache and not changed and (keep is None or not self.train):
            cache_file = gt.cache_path(
                self.data_root / record["cloud_file"],
                pair.pair_id,
                len(points),
                gt.points_digest(points),
                d.gt_dist_3d,
                d.gt_dist_2d,
                d.pixel_stride,
            )
        pixels, idx = gt.cached_correspondences(
            cache_file, depth, K, points, transform, d.gt_dist_3d, d.gt_dist_2d, d.pixel_stride
        )
        if rng is not None:  # train
            if augmented:
                image = aug.photometric(image, rng, self.cfg.augment)
            points, transform = augment(points, transform, rng, d)
        lifted = {}
        if appearance is not None:
            lifted = {
                "point_appearance": torch.from_numpy(appearance[0]),
                "point_seen": torch.from_numpy(appearance[1]),
            }
        return {
            **lifted,
            "image": image_tensor(image, d.gray),
            "depth": torch.from_numpy(depth),
            "K": torch.from_numpy(np.asarray(K, dtype=np.float32)),
            "points": torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32)),
            "transform": torch.from_numpy(transform.astype(np.float32)),
            "corr_pixels": torch.from_numpy(pixels.astype(np.int64)),
            "corr_points": torch.from_numpy(idx.astype(np.int64)),
            "scene": pair.scene,
            "pair_id": pair_id_of(record),
            "overlap": float(pair.overlap),
        }
