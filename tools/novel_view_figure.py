"""docs/figures/novel_views.png: one real frame of each room (left) and three novel training views rendered
from its depth points (augment.novel_view_*, with the config's angle and shift). Run from the repo root:
    .venv/bin/python tools/novel_view_figure.py [../shared/data] [out.png]"""

import dataclasses
import sys
from pathlib import Path

import cv2
import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import AugmentConfig
from ca_i2p_core.data.frames_layout import FramesSequence
from ca_i2p_core.data.novel_view import novel_view
from ca_i2p_core.data.sevenscenes import SevenScenes

ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data")
OUT = Path(sys.argv[2] if len(sys.argv) > 2 else "docs/figures/novel_views.png")
TILE = (320, 240)
CFG = dataclasses.replace(AugmentConfig(), novel_view_prob=1.0, novel_view_min_valid=0.0)


def frames():
    yield "7-Scenes redkitchen", SevenScenes(ROOT / "7scenes", "redkitchen", "seq-01", "community").frame(100)
    yield "HoloLens 2 office", FramesSequence(ROOT, "hololens", "seq-000").frame(100)
    yield "Structure Sensor apt0", FramesSequence(ROOT, "bundlefusion-apt0", "seq-01").frame(100)


def label(image, text):
    out = cv2.resize(image, TILE)
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
    return out


rows = []
for name, f in frames():
    depth, T = f.depth_in_color(), geo.invert(f.pose)
    tiles = [label(f.color, f"{name}: real")]
    for seed in range(3):
        view = novel_view(f.color, depth, f.K, T, np.random.default_rng(seed), CFG)
        move = view.camera_move
        shift = np.linalg.norm(geo.invert(move)[:3, 3])  # camera centre moved by this
        tiles.append(label(view.image, f"{geo.rotation_angle_deg(move[:3, :3]):.0f} deg, {shift:.2f} m"))
    rows.append(np.hstack(tiles))
OUT.parent.mkdir(parents=True, exist_ok=True)
cv2.imwrite(str(OUT), cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
print(OUT)
