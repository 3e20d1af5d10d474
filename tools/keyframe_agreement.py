"""How well a site's keyframe poses and depths agree with each other: each keyframe's image is posed from
the lifted features of every other keyframe (XFeat mutual nearest neighbours, the registrar's appearance
PnP: 3 px, its inlier floors), and the pose its best-supported neighbour gives is compared with the pose the
site stores. The spread is the floor under any pose registered against the site: a query matched against
these keyframes cannot be more right than they agree. Prints a table and the keyframes that disagree most.

    .venv/bin/python tools/keyframe_agreement.py SITE [SITE...]
"""

import sys
from pathlib import Path

import numpy as np
import torch

from ca_i2p_core import geometry as geo
from ca_i2p_core.appearance.keyframes import mutual_nearest
from ca_i2p_core.appearance.source import appearance_pnp
from ca_i2p_core.config import get_config
from ca_i2p_core.pose.pnp import solve_pnp
from ca_i2p_core.site.load import load_site

WORST = 5  # keyframes listed by name


def float32_descriptors(keyframes) -> torch.Tensor:
    """All the keyframes' descriptors as one float32 tensor (converted once, not per keyframe)."""
    return torch.from_numpy(keyframes.descriptors.astype(np.float32))


def neighbour_pose(keyframes, descriptors: torch.Tensor, i: int, cfg) -> tuple[np.ndarray | None, int]:
    """(T_cam_map of keyframe i from the neighbour whose matches give the most PnP inliers, inliers);
    ``descriptors`` are the keyframes' as float32 (``float32_descriptors``)."""
    a = cfg.appearance
    pnp_cfg = appearance_pnp(cfg.pnp, a)
    own = keyframes.rows(i)
    best, best_inliers = None, 0
    for j in range(len(keyframes)):
        if j == i:
            continue
        rows = keyframes.rows(j)
        q, r = mutual_nearest(descriptors[own] @ descriptors[rows].T, a.min_cosine)
        if len(q) < a.min_inliers:
            continue
        pixels, points = keyframes.keypoints[own][q], keyframes.points[rows][r]
        res = solve_pnp(pixels, points, keyframes.keyframes[i].K, pnp_cfg)
        if res.success and res.num_inliers > best_inliers:
            best, best_inliers = res.transform, res.num_inliers
    return best, best_inliers


def main(paths: list[str]) -> None:
    cfg = get_config("compact")
    print(
        "| site | keyframes | posed by a neighbour | position disagreement median / p90 / max (m) "
        "| rotation median / p90 (deg) | most apart |"
    )
    print("|---|---|---|---|---|---|")
    for path in paths:
        site = load_site(path, cfg.appearance)
        kfs = site.keyframes
        descriptors = float32_descriptors(kfs)
        found = []
        for i, kf in enumerate(kfs.keyframes):
            T, _ = neighbour_pose(kfs, descriptors, i, cfg)
            if T is not None:
                D = T @ kf.T_map_cam
                name = Path(kf.source).name if kf.source else kf.name
                found.append((float(np.linalg.norm(D[:3, 3])), geo.rotation_angle_deg(D[:3, :3]), name))
        if not found:
            print(f"| {path} | {len(kfs)} | 0 | | | |")
            continue
        t, r = np.array([f[0] for f in found]), np.array([f[1] for f in found])
        worst = ", ".join(f"{name} {d:.2f} m" for d, _, name in sorted(found, reverse=True)[:WORST])
        print(
            f"| {path} | {len(kfs)} | {len(found)} | {np.median(t):.3f} / {np.percentile(t, 90):.3f} / {t.max():.3f} | "
            f"{np.median(r):.2f} / {np.percentile(r, 90):.2f} | {worst} |"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
