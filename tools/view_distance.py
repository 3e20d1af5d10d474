"""How new a validation set's views are: for each validation image camera, the smallest angle between its
optical axis and a training image camera's, and the smallest distance between their centres (the
clouds of one scene share its world frame, so camera = inverse of cloud_to_image). Prints a table.
Usage: .venv/bin/python tools/view_distance.py TRAIN.pkl VAL.pkl"""

import sys

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.data.pairs import read_metadata


def cameras(path: str) -> dict[str, np.ndarray]:
    """scene -> (N, 4, 4) T_world_cam of the distinct images of a metadata file."""
    seen: dict[str, dict[str, np.ndarray]] = {}
    for r in read_metadata(path):
        seen.setdefault(r["scene_name"], {})[r["image_file"]] = geo.invert(np.asarray(r["cloud_to_image"]))
    return {scene: np.stack(list(images.values())) for scene, images in seen.items()}


train, val = cameras(sys.argv[1]), cameras(sys.argv[2])
print("| scene | val images | view axis angle to training, median / max (deg) | centre distance, median / max (m) |")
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
