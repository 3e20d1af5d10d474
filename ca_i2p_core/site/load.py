"""Load a site map: its cloud, its keyframes and their features (the cache, or computed once and cached).

site = load_site("SITE", cfg.appearance)     # SiteMap: points (N, 3), keyframes (KeyframeSet), manifest
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ca_i2p_core.appearance.keyframes import Keyframe, KeyframeSet, lift, vlad, vocabulary
from ca_i2p_core.appearance.xfeat import XFeat
from ca_i2p_core.cloud_io import CloudFormatError, read_cloud
from ca_i2p_core.config import SiteConfig
from ca_i2p_core.data.frames import DataError, read_color, read_depth
from ca_i2p_core.model.pretrained_encoders import PRETRAINED
from ca_i2p_core.site.format import CLOUD, FEATURES, SiteError, digest, keyframe_files, read_manifest

FEATURE_KEYS = ("offsets", "keypoints", "descriptors", "points", "vocabulary", "global_descriptors")


@dataclass
class SiteMap:
    path: Path
    manifest: dict
    points: np.ndarray  # (N, 3) float64, map frame
    keyframes: KeyframeSet
    load_s: float = 0.0
    features_cached: bool = True  # False: the features were computed at this load

    @property
    def frame_id(self) -> str:
        return str(self.manifest.get("frame_id", "map"))

    def summary(self) -> str:
        cache = "cached features" if self.features_cached else "features computed and cached"
        return (
            f"site {self.path}: {len(self.points)} cloud points, {len(self.keyframes)} keyframes "
            f"({len(self.keyframes.descriptors)} lifted features, {cache}), frame {self.frame_id!r}; "
            f"loaded in {self.load_s:.2f} s"
        )


def extractor_id(cfg_appearance, cfg_site: SiteConfig) -> str:
    """What the cached features depend on: the weights and every number of their extraction."""
    a = cfg_appearance
    return (
        f"xfeat {PRETRAINED['xfeat']['package']} side {a.max_image_side} top_k {cfg_site.keyframe_top_k} "
        f"threshold {a.detection_threshold} nms {a.nms_kernel} edge {cfg_site.depth_edge_m} "
        f"max_depth {cfg_site.max_depth_m} vlad {a.vlad_clusters} seed {a.vlad_seed}"
    )


def keyframe_depth(site: Path, kf: Keyframe, max_depth: float) -> np.ndarray:
    """The keyframe's registered depth in metres; SiteError naming the file if it is not the image's size."""
    _, depth_path = keyframe_files(site, kf.name)
    try:
        return read_depth(depth_path, 1000.0, max_depth, shape=(kf.height, kf.width))
    except DataError as err:
        raise SiteError(f"{err} (a keyframe's depth must be registered to its {kf.width}x{kf.height} image)") from None


def compute_features(
    site: Path, keyframes: list, xfeat: XFeat, cfg_site: SiteConfig, progress: bool = False
) -> dict[str, np.ndarray]:
    """XFeat features of every keyframe of a site folder lifted through its depth, the VLAD vocabulary and
    descriptors (``keyframe_features`` on the site's files)."""

    def read(kf: Keyframe) -> tuple[np.ndarray, np.ndarray]:
        try:
            image = read_color(keyframe_files(site, kf.name)[0], shape=(kf.height, kf.width))
        except DataError as err:
            raise SiteError(str(err)) from None
        return image, keyframe_depth(site, kf, cfg_site.max_depth_m)

    return keyframe_features(keyframes, read, xfeat, cfg_site, progress)


def keyframe_features(
    keyframes: list, read: Callable, xfeat: XFeat, cfg_site: SiteConfig, progress: bool = False
) -> dict[str, np.ndarray]:
    """The feature arrays of ``KeyframeSet`` for ``keyframes``, ``read(kf)`` giving each one's (image, depth
    in metres registered to it)."""
    kps, descs, points, counts = [], [], [], []
    for kf in tqdm(keyframes, desc="keyframe features", disable=not progress, leave=False):
        image, depth = read(kf)
        features = xfeat.detect(image, cfg_site.keyframe_top_k)
        keep, pts = lift(features, depth, kf.K, kf.T_map_cam, cfg_site.depth_edge_m)
        kept = features.subset(keep)
        kps.append(kept.keypoints)
        descs.append(kept.descriptors.astype(np.float16))
        points.append(pts)
        counts.append(len(kept))
    descriptors = np.concatenate(descs)
    vocab = vocabulary(descriptors, xfeat.cfg.vlad_clusters, xfeat.cfg.vlad_seed)
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    global_desc = np.stack([vlad(descriptors[offsets[i] : offsets[i + 1]], vocab) for i in range(len(keyframes))])
    return {
        "offsets": offsets,
        "keypoints": np.concatenate(kps),
        "descriptors": descriptors,
        "points": np.concatenate(points),
        "vocabulary": vocab,
        "global_descriptors": global_desc.astype(np.float32),
    }


def _cached(path: Path, site_digest: str, extractor: str) -> dict | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["digest"]) != site_digest or str(z["extractor"]) != extractor:
                return None
            return {k: z[k] for k in z.files if k not in ("digest", "extractor")}
    except (OSError, ValueError, KeyError):  # a damaged cache is remade, never trusted
        return None


def write_features(site: Path, arrays: dict, site_digest: str, extractor: str) -> None:
    tmp = site / (FEATURES + ".tmp.npz")
    np.savez(tmp, digest=np.array(site_digest), extractor=np.array(extractor), **arrays)
    tmp.replace(site / FEATURES)


def load_site(
    path,
    cfg_appearance,
    cfg_site: SiteConfig | None = None,
    xfeat: XFeat | None = None,
    log: Callable[[str], None] | None = None,
    verify: bool = False,
) -> SiteMap:
    """Read a site folder. The features come from the cache when it was made for this site (the manifest's
    digest) and this extractor; otherwise they are computed (``log`` says so; seconds per 100 keyframes)
    and cached. ``verify``: recompute the digest over the files and refuse a site whose files changed."""
    start = time.perf_counter()
    site, cfg_site = Path(path), cfg_site or SiteConfig()
    manifest, keyframes = read_manifest(site)
    site_digest = str(manifest.get("digest", ""))
    if verify and digest(site, keyframes) != site_digest:
        raise SiteError(f"{site}: its files do not match the digest in site.yaml (changed since it was built)")
    try:
        points = read_cloud(site / CLOUD)
    except CloudFormatError as err:
        raise SiteError(str(err)) from None
    extractor = extractor_id(cfg_appearance, cfg_site)
    arrays = _cached(site / FEATURES, site_digest, extractor)
    cached = arrays is not None
    if arrays is None:
        if log:
            log(f"site {site}: computing the features of {len(keyframes)} keyframes (cached for the next load)")
        arrays = compute_features(site, keyframes, xfeat or XFeat(cfg_appearance), cfg_site)
        try:
            write_features(site, arrays, site_digest, extractor)
        except OSError as err:  # a read-only site still loads
            if log:
                log(f"site {site}: could not cache the features ({err})")
    kset = KeyframeSet(keyframes, **{k: arrays[k] for k in FEATURE_KEYS})
    return SiteMap(site, manifest, points, kset, time.perf_counter() - start, cached)
