"""What of each query view a site holds: for every image of a bag (``ca-i2p bag convert --with-depth``), its
surfaces (depth lifted through the ground-truth pose) within ``--tolerance`` of the site's cloud, and whether
a keyframe saw it from near (a keyframe camera within ``--near-m`` and ``--near-deg`` of it). A view whose
surfaces are not in the cloud cannot be registered against the site by any matcher; one no keyframe saw from
near is left to matching across a large change of viewpoint. With replay summaries (``ca-i2p replay
--json``), each run's registration rate and wrong poses on the views seen from near and on the others.

    .venv/bin/python tools/map_coverage.py SITE BAG [REPLAY.json ...] [--tolerance 0.05] [--near-m 0.5] [--near-deg 30]
"""

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ca_i2p.bag_samples import SampleSync
from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import KeyframeSet
from ca_i2p_core.config import AppearanceConfig
from ca_i2p_core.site.load import load_site
from msg_tools.topics import DEPTH_TOPIC, MAP_TOPIC

SAMPLE_STRIDE = 4  # every 4th depth pixel each way: ~19k points of a 640 x 480 image, a stable share


def surface_share(tree: cKDTree, depth: np.ndarray, K: np.ndarray, T_cloud_cam: np.ndarray, tolerance: float) -> float:
    """Share of the valid depth pixels whose point lies within ``tolerance`` of the cloud in ``tree``."""
    v, u = np.nonzero(depth[::SAMPLE_STRIDE, ::SAMPLE_STRIDE] > 0)
    if not len(u):
        return 0.0
    cam, _ = geo.backproject(depth, K, np.stack([u, v], axis=1) * SAMPLE_STRIDE)
    distance, _ = tree.query(geo.transform(T_cloud_cam, cam), distance_upper_bound=tolerance)
    return float(np.isfinite(distance).mean())


def seen_from_near(keyframes: KeyframeSet, T_cloud_cam: np.ndarray, near_m: float, near_deg: float) -> bool:
    """Whether a keyframe camera is within ``near_m`` and ``near_deg`` (the site's own test of keyframes
    near a prior, ``KeyframeSet.near``, at these limits)."""
    limits = dataclasses.replace(AppearanceConfig(), prior_max_distance_m=near_m, prior_max_angle_deg=near_deg)
    return bool(keyframes.near(geo.invert(T_cloud_cam), limits))


def views(args) -> dict[int, tuple[float, bool]]:
    """image stamp -> (surface share in the cloud, seen from near by a keyframe)."""
    site = load_site(args.site, AppearanceConfig())
    tree = cKDTree(site.points)
    return {
        s.stamp_ns: (
            surface_share(tree, s.depth, s.K, s.T_cloud_cam, args.tolerance),
            seen_from_near(site.keyframes, s.T_cloud_cam, args.near_m, args.near_deg),
        )
        for s in SampleSync(args.bag, cloud_topic=MAP_TOPIC, depth_topic=DEPTH_TOPIC)
    }


def _rate(frames: list[dict]) -> str:
    if not frames:
        return "-"
    registered, wrong = sum(f["registered"] for f in frames), sum(f["wrong"] for f in frames)
    return f"{registered} / {len(frames)} ({100.0 * registered / len(frames):.1f} %), {wrong} wrong"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("site", type=Path)
    parser.add_argument("bag", type=Path)
    parser.add_argument("replays", nargs="*", type=Path, help="ca-i2p replay --json summaries of this bag")
    parser.add_argument("--tolerance", type=float, default=0.05, help="metres from a surface to the cloud (0.05)")
    parser.add_argument("--near-m", type=float, default=0.5, help="a keyframe this close ... (0.5 m)")
    parser.add_argument("--near-deg", type=float, default=30.0, help="... and turned at most this much (30 deg)")
    args = parser.parse_args()
    found = views(args)
    share = np.array([v[0] for v in found.values()])
    near = np.array([v[1] for v in found.values()])
    print(
        f"| views | surfaces in the cloud (within {args.tolerance} m), median / min | views with >= half in it | "
        f"seen from near (a keyframe within {args.near_m} m and {args.near_deg:g} deg) |"
    )
    print("|---|---|---|---|")
    print(
        f"| {len(share)} | {np.median(share):.0%} / {share.min():.0%} | {(share >= 0.5).sum()} | "
        f"{near.sum()} ({100.0 * near.mean():.1f} %) |"
    )
    if not args.replays:
        return
    print("\n| replay | all views: registered, wrong | seen from near | not seen from near |")
    print("|---|---|---|---|")
    for path in args.replays:
        frames = [f for f in json.loads(path.read_text())["frames"] if f["stamp_ns"] in found]
        seen = [f for f in frames if found[f["stamp_ns"]][1]]
        unseen = [f for f in frames if not found[f["stamp_ns"]][1]]
        print(f"| {path.stem} | {_rate(frames)} | {_rate(seen)} | {_rate(unseen)} |")


if __name__ == "__main__":
    main()
