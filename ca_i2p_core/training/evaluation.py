"""Registration metrics of a model on metadata records: the same ``Registrar.register`` call as inference
(image, K and cloud only; depth is read for the metrics alone). Shared by validation and ``ca-i2p eval``."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ca_i2p_core.data import Pair, load_pair
from ca_i2p_core.data.ground_truth import correspondences
from ca_i2p_core.metrics import aggregate, evaluate_pair, median_p90
from ca_i2p_core.model.inputs import inputs_to
from ca_i2p_core.ops.patches import patch_overlaps, pyramid_grids
from ca_i2p_core.registrar import Registrar, RegistrationInputError, RegistrationResult


def coarse_features(registrar: Registrar, image, K, points) -> tuple[np.ndarray, np.ndarray]:
    """L2-normalised coarse features of the inputs ``register`` builds: image patches (P, d) and valid point
    nodes (Nv, d) (the t-SNE figure of ``ca-i2p eval --figures``)."""
    _, points, _, _, inputs, _ = registrar.prepare(image, K, points, {})
    if inputs is None:
        raise RegistrationInputError("points: no finite points to compute features of")
    with torch.inference_mode():
        out = registrar.model(inputs)
    valid = inputs["node_valid"]
    return out["patch_feats"].cpu().numpy(), out["node_feats"][valid].cpu().numpy()


def patch_overlap(registrar: Registrar, image, K, points, depth, cloud_to_image) -> np.ndarray:
    """Ground-truth overlap (P, Nn) of the patches ``register`` builds for these inputs (it needs depth and
    the true pose). ``res.patch_pairs`` index it; PIR counts overlap > 0."""
    _, points, _, _, inputs, _ = registrar.prepare(image, K, points, {})
    if inputs is None:
        t = registrar.cfg.transformer
        return np.zeros((sum(h * w for h, w in pyramid_grids(t.token_grid, t.pyramid_levels)), 0))
    d, stride = registrar.cfg.data, registrar.cfg.matching.patch_pixel_stride
    pixels, idx = correspondences(
        np.asarray(depth),
        np.asarray(K, dtype=np.float64),
        points,
        np.asarray(cloud_to_image, dtype=np.float64),
        d.gt_dist_3d,
        d.gt_dist_2d,
        stride,
    )
    o2d, o3d = patch_overlaps(inputs_to(inputs, "cpu"), pixels, idx, np.asarray(depth), stride)
    return torch.minimum(o2d, o3d).numpy()


@dataclass
class PairOutcome:
    pair: Pair
    result: RegistrationResult
    metrics: dict  # evaluate_pair's dict
    latency_s: float


class FragmentKeyframes:
    """``ca-i2p eval --keyframes``: a pair's fragment's first source frame as its one keyframe, when
    build-pairs copied that frame (image frames and fragment windows share their stride) and it is not the
    pair's own image. The fragment's cloud is in that frame's camera, so its pose is the identity."""

    def __init__(self, data_root, cfg):
        from ca_i2p_core.appearance.xfeat import XFeat
        from ca_i2p_core.config import SiteConfig

        self.root, self.cfg, self.site_cfg = Path(data_root), cfg, SiteConfig()
        self.xfeat = XFeat(cfg.appearance)
        self.cache: dict[str, object] = {}
        self.used = 0  # pairs that got a keyframe

    def _files(self, record) -> tuple[Path, Path] | None:
        first = int(record["cloud_frames"][0])
        if first == int(record["image_frame"]):
            return None
        folder = (self.root / record["image_file"]).parent
        color = next(
            (p for p in (folder / f"frame-{first:06d}.color.{e}" for e in ("png", "jpg")) if p.is_file()), None
        )
        depth = folder / f"frame-{first:06d}.depth.png"
        return (color, depth) if color is not None and depth.is_file() else None

    def __call__(self, record, pair):
        from ca_i2p_core.appearance.keyframes import Keyframe, KeyframeSet
        from ca_i2p_core.data.frames import read_color, read_depth
        from ca_i2p_core.site.load import FEATURE_KEYS, keyframe_features

        files = self._files(record)
        if files is None:
            return None
        key = str(files[0])
        if key not in self.cache:
            image = read_color(files[0])
            depth = read_depth(files[1], float(record.get("depth_scale", 1000.0)), self.site_cfg.max_depth_m)
            kf = Keyframe(files[0].name.split(".")[0], pair.K, np.eye(4), image.shape[1], image.shape[0], key)
            arrays = keyframe_features([kf], lambda _: (image, depth), self.xfeat, self.site_cfg)
            self.cache[key] = KeyframeSet([kf], **{k: arrays[k] for k in FEATURE_KEYS})
        self.used += 1
        return self.cache[key]


def spread_subset(records: list, cap: int | None) -> list:
    """At most ``cap`` records, evenly spaced through the list (so a capped validation keeps its spread)."""
    if cap is None or cap <= 0 or len(records) <= cap:
        return list(records)
    return [records[i] for i in np.unique(np.linspace(0, len(records) - 1, cap).round().astype(int))]


def evaluate_records(
    registrar,
    data_root,
    records: list,
    metric_cfg,
    progress: bool = True,
    on_pair=None,
    desc: str = "eval",
    keyframes_of=None,
) -> tuple[dict, list[PairOutcome]]:
    """Register every record, score it, aggregate. ``on_pair(outcome)`` sees each pair (figures);
    ``keyframes_of(record, pair)`` (``FragmentKeyframes``) gives the keyframes a pair registers with."""
    outcomes = []
    for record in tqdm(records, desc=desc, disable=not progress, leave=False):
        pair = load_pair(data_root, record)
        keyframes = keyframes_of(record, pair) if keyframes_of is not None else None
        start = time.perf_counter()
        if keyframes is None:
            result = registrar.register(pair.image, pair.K, pair.points, point_appearance=pair.appearance)
        else:
            # both sources on every pair: IR / FMR / PIR score CA-I2P's matches too, not only when the keyframes fail
            result = registrar.register(pair.image, pair.K, pair.points, keyframes=keyframes, sources="both")
        latency = time.perf_counter() - start
        # PIR needs the ground-truth overlap of the very patches register() built (evaluation only: uses depth)
        overlap = patch_overlap(registrar, pair.image, pair.K, pair.points, pair.depth, pair.cloud_to_image)
        metrics = evaluate_pair(
            result.pixels,
            result.points,
            result.transform if result.success else None,
            pair,
            metric_cfg,
            patch_pairs=result.patch_pairs,
            patch_overlap=overlap,
        )
        outcome = PairOutcome(pair, result, metrics, latency)
        outcomes.append(outcome)
        if on_pair is not None:
            on_pair(outcome)
    report = aggregate([o.metrics for o in outcomes])
    report["latency_s"] = median_p90([o.latency_s for o in outcomes])
    return report, outcomes
