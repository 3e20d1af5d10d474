"""How new a set of views is: for each query camera, the smallest angle between its optical axis and a
reference camera's, and the smallest distance between their centres. Prints a table.

    .venv/bin/python tools/view_distance.py TRAIN.pkl VAL.pkl    # pairs: validation images against training's
    .venv/bin/python tools/view_distance.py SITE BAG              # a bag's images against a site's keyframes

Pairs: the clouds of one scene share its world frame, so camera = inverse of cloud_to_image. A site and a
bag (``ca-i2p bag convert``) share the dataset's world frame (the bag's ground truth)."""

import sys
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.data.pairs import read_metadata
from ca_i2p_core.site.format import is_site, read_manifest


def cameras(path: str) -> dict[str, np.ndarray]:
    """scene -> (N, 4, 4) T_world_cam of the distinct images of a metadata file, a site's keyframes or a bag."""
    if is_site(path):
        return {"site": np.stack([kf.T_map_cam for kf in read_manifest(path)[1]])}
    if Path(path).is_dir():
        from msg_tools.bag_reader import BagReader
        from msg_tools.poses import pose_to_matrix
        from msg_tools.topics import GT_TOPIC

        with BagReader(path) as bag:
            return {"site": np.stack([pose_to_matrix(m.msg) for m in bag.messages([GT_TOPIC])])}
    seen: dict[str, dict[str, np.ndarray]] = {}
    for r in read_metadata(path):
        seen.setdefault(r["scene_name"], {})[r["image_file"]] = geo.invert(np.asarray(r["cloud_to_image"]))
    return {scene: np.stack(list(images.values())) for scene, images in seen.items()}


train, val = cameras(sys.argv[1]), cameras(sys.argv[2])
print(
    "| scene | query images | view axis angle to the nearest, median / max (deg) | centre distance, median / max (m) |"
)
print("|---|---|---|---|")
for scene, cams in val.items():
    if scene not in train:
        print(f"| {scene} | {len(cams)} | (scene not in training) | |")
        continue
    ref = train[scene]
    cos = np.clip(cams[:, :3, 2] @ ref[:, :3, 2].T, -1.0, 1.0)
    angle = np.degrees(np.arccos(cos)).min(1)
    dist = np.linalg.norm(cams[:, None, :3, 3] - ref[None, :, :3, 3], axis=2).min(1)
    print(
        f"| {scene} | {len(cams)} | {np.median(angle):.1f} / {angle.max():.1f} | "
        f"{np.median(dist):.2f} / {dist.max():.2f} |"
    )
