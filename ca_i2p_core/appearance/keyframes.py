"""A site's keyframes as registration uses them: poses, cached XFeat features lifted into the map through
each keyframe's depth, and a global descriptor per keyframe (VLAD over XFeat descriptors).

    features = XFeat(cfg.appearance).detect(image)
    chosen = keyframes.choose(features, cfg.appearance, prior=T_cam_map)     # near the prior, else retrieval
    matches = keyframes.match(features, chosen, cfg.appearance)              # query pixel <-> map point

Only keypoints with a valid, smooth depth are kept (``lift``): a keyframe feature always has its 3D point,
so a mutual nearest-neighbour match is at once a 2D-3D correspondence for the PnP. The VLAD vocabulary is
the site's own (k-means over its keyframes' descriptors, seeded), so retrieval needs no training data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.xfeat import DESCRIPTOR_DIM, Features


@dataclass(frozen=True)
class Keyframe:
    name: str  # file stem inside the site (keyframes/<name>.color.jpg)
    K: np.ndarray  # (3, 3) of the colour image
    T_map_cam: np.ndarray  # (4, 4) camera (optical frame) pose in the map
    width: int
    height: int
    source: str = ""  # the dataset frame or bag stamp it came from

    @property
    def T_cam_map(self) -> np.ndarray:
        return geo.invert(self.T_map_cam)


@dataclass
class AppearanceMatches:
    pixels: np.ndarray  # (M, 2) query pixels (u, v)
    points: np.ndarray  # (M, 3) map points
    scores: np.ndarray  # (M,) cosine similarity of the descriptors
    keyframes: list  # indices of the keyframes matched, best first
    per_keyframe: list  # matches of each of them
    how: str  # "prior" (keyframes near the prior) or "retrieval" (global descriptor)
    names: list  # the matched keyframes' names (Keyframe.name), best first

    def __len__(self) -> int:
        return len(self.pixels)


def lift(features: Features, depth: np.ndarray, K: np.ndarray, T_map_cam: np.ndarray, edge_m: float):
    """(keep mask, (n, 3) map points of the kept): keypoints whose pixel has a depth and whose 3x3 depth
    neighbourhood is valid and spans at most ``edge_m`` (a keypoint on an object's outline would take the
    depth of whichever side its pixel rounds to)."""
    h, w = depth.shape
    u = np.clip(np.round(features.keypoints[:, 0]).astype(int), 1, w - 2)
    v = np.clip(np.round(features.keypoints[:, 1]).astype(int), 1, h - 2)
    window = np.stack([depth[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=1)
    keep = (window.min(axis=1) > 0) & (np.ptp(window, axis=1) <= edge_m)
    z = depth[v, u][keep].astype(np.float64)
    uv = features.keypoints[keep].astype(np.float64)
    cam = np.stack([(uv[:, 0] - K[0, 2]) * z / K[0, 0], (uv[:, 1] - K[1, 2]) * z / K[1, 1], z], axis=1)
    return keep, geo.transform(T_map_cam, cam).astype(np.float32)


def vlad(descriptors: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """VLAD (Jegou et al. 2010) with intra-normalisation and signed square root: (k * 64,) unit vector."""
    d = np.asarray(descriptors, dtype=np.float32)
    k = len(vocabulary)
    out = np.zeros((k, d.shape[1]), dtype=np.float32)
    if len(d):
        nearest = np.argmax(d @ vocabulary.T, axis=1)
        np.add.at(out, nearest, d - vocabulary[nearest])
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    out = np.sign(out) * np.sqrt(np.abs(out))
    flat = out.reshape(-1)
    return flat / max(float(np.linalg.norm(flat)), 1e-12)


def vocabulary(descriptors: np.ndarray, clusters: int, seed: int, sample: int = 100_000) -> np.ndarray:
    """k-means centres (clusters, 64) of (a seeded sample of) the descriptors, unit length."""
    from sklearn.cluster import KMeans

    d = np.asarray(descriptors, dtype=np.float32)
    if len(d) == 0:  # keyframes without a lifted feature: any unit centre (their VLAD is zero)
        return np.eye(1, d.shape[1] if d.ndim == 2 else 64, dtype=np.float32)
    if len(d) > sample:
        d = d[np.random.default_rng(seed).choice(len(d), sample, replace=False)]
    k = min(clusters, len(d))
    centres = KMeans(k, n_init=1, random_state=seed).fit(d).cluster_centers_.astype(np.float32)
    return centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)


def mutual_nearest(sim: torch.Tensor, min_cosine: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, j) of the mutual nearest neighbours of a (query, reference) cosine matrix, cosine >= min_cosine."""
    if sim.shape[0] == 0 or sim.shape[1] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    best, best_ref = sim.max(1)
    # a row is its reference's nearest too when it reaches that column's maximum: on CPU, amax over the
    # columns is ~10x faster than max(0)'s indices, and the matching stage is mostly this test
    keep = (best >= sim.amax(0)[best_ref]) & (best >= min_cosine)
    return torch.nonzero(keep).squeeze(1).numpy(), best_ref[keep].numpy()


@dataclass
class KeyframeSet:
    """The keyframes of one site and their features, concatenated: keyframe i owns rows
    ``offsets[i]:offsets[i + 1]`` of ``keypoints`` / ``descriptors`` / ``points``."""

    keyframes: list  # of Keyframe
    offsets: np.ndarray  # (n + 1,) int64
    keypoints: np.ndarray  # (F, 2) float32 keyframe pixels
    descriptors: np.ndarray  # (F, 64) float16
    points: np.ndarray  # (F, 3) float32 map points
    vocabulary: np.ndarray  # (k, 64) float32
    global_descriptors: np.ndarray  # (n, k * 64) float32

    def __post_init__(self):
        n = len(self.keyframes)
        if len(self.offsets) != n + 1 or self.offsets[-1] != len(self.descriptors):
            raise ValueError(f"keyframe features: offsets {len(self.offsets)} for {n} keyframes do not fit")
        if self.descriptors.shape[1:] != (DESCRIPTOR_DIM,) or len(self.points) != len(self.descriptors):
            raise ValueError("keyframe features: descriptors / points / keypoints do not have one row each")
        self._centres = np.array([k.T_map_cam[:3, 3] for k in self.keyframes]).reshape(-1, 3)
        self._axes = np.array([k.T_map_cam[:3, 2] for k in self.keyframes]).reshape(-1, 3)
        # float32 once: converting a keyframe's float16 rows every frame cost more than matching them
        self._reference = torch.from_numpy(self.descriptors.astype(np.float32))
        self._matched: tuple[tuple, dict] = ((None, None), {})  # (query, min_cosine) -> its matches per keyframe

    def __len__(self) -> int:
        return len(self.keyframes)

    def rows(self, i: int) -> slice:
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def near(self, T_cam_map: np.ndarray, cfg) -> list[int]:
        """Keyframes within ``prior_max_distance_m`` and ``prior_max_angle_deg`` of a camera pose, nearest
        first (distance + ``prior_metres_per_degree`` x angle)."""
        T_map_cam = geo.invert(T_cam_map)
        distance = np.linalg.norm(self._centres - T_map_cam[:3, 3], axis=1)
        angle = np.degrees(np.arccos(np.clip(self._axes @ T_map_cam[:3, 2], -1.0, 1.0)))
        ok = (distance <= cfg.prior_max_distance_m) & (angle <= cfg.prior_max_angle_deg)
        rank = distance + cfg.prior_metres_per_degree * angle
        return [int(i) for i in np.flatnonzero(ok)[np.argsort(rank[ok], kind="stable")]]

    def retrieve(self, features: Features, count: int) -> list[int]:
        """The ``count`` keyframes whose global descriptor is most like the query's, best first."""
        similarity = self.global_descriptors @ vlad(features.descriptors, self.vocabulary)
        return [int(i) for i in np.argsort(-similarity, kind="stable")[:count]]

    def candidates(self, features: Features, T_cam_map: np.ndarray | None, cfg) -> tuple[list[int], str]:
        """(keyframes to match, best guesses first; how they were found): with a prior its
        ``prior_candidates`` nearest keyframes, then the ``retrieval_candidates`` the global descriptor ranks
        best (a prior that lags the camera still finds the keyframes the image looks like)."""
        near = self.near(T_cam_map, cfg)[: cfg.prior_candidates] if T_cam_map is not None else []
        chosen = list(dict.fromkeys(near + self.retrieve(features, cfg.retrieval_candidates)))
        return chosen, "prior" if near else "retrieval"

    def match(self, features: Features, T_cam_map: np.ndarray | None, cfg) -> AppearanceMatches:
        """Mutual nearest-neighbour matches of the query against the ``cfg.keyframes`` candidates with the
        most of them (``candidates``)."""
        return self.match_candidates(features, *self.candidates(features, T_cam_map, cfg), cfg)

    def match_candidates(self, features: Features, chosen: list[int], how: str, cfg) -> AppearanceMatches:
        """``match`` on given candidate keyframes. The matches of the last query (the same Features object, as
        XFeat gives for the same image) are kept per keyframe: looking at a frame again re-matches none."""
        query = torch.from_numpy(features.descriptors)
        key = self._matched[0]
        if key[0] is not features or key[1] != cfg.min_cosine:  # a tracker's second look at a frame: none twice
            self._matched = ((features, cfg.min_cosine), {})
        memo = self._matched[1]
        found = []
        for k in chosen:
            if k not in memo:
                r = self.rows(k)
                i, j = mutual_nearest(query @ self._reference[r].T, cfg.min_cosine)
                memo[k] = (i, j + r.start)
            i, j = memo[k]
            found.append((len(i), k, i, j))
        best = sorted(found, key=lambda f: -f[0])[: cfg.keyframes]
        i = np.concatenate([f[2] for f in best]) if best else np.zeros(0, dtype=np.int64)
        j = np.concatenate([f[3] for f in best]) if best else np.zeros(0, dtype=np.int64)
        scores = np.einsum("ij,ij->i", features.descriptors[i], self._reference[j].numpy())
        return AppearanceMatches(
            features.keypoints[i].astype(np.float64),
            self.points[j].astype(np.float64),
            scores.astype(np.float64),
            [f[1] for f in best],
            [f[0] for f in best],
            how,
            [self.keyframes[f[1]].name for f in best],
        )
