"""Which colour camera model fits 7-Scenes images? Depth edges projected into the colour image.

    python tools/check_calibration.py [--root ../shared/data/7scenes] [--scene redkitchen] [--frames 0:700:50]

7-Scenes colour and depth were never calibrated against each other. For each candidate model (colour
focal length, x shift of depth points into the colour camera) this projects the depth image's edge
pixels (depth jumps) into the colour image and prints the mean colour-gradient magnitude there: the
model that puts depth edges on colour edges scores highest. The table in docs/results.md came from it.
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.data.sevenscenes import SevenScenes

FOCALS = (585.0, 555.0, 540.0, 525.0, 510.0)
SHIFTS = (0.0, -0.025, -0.05)
EDGE_JUMP_M = 0.05  # depth gradient (metres per pixel) that counts as an edge


def edge_score(color: np.ndarray, edge_points: np.ndarray, focal: float) -> float:
    gray = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grad = cv2.GaussianBlur(np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1)), (5, 5), 0)
    h, w = gray.shape
    uv, _ = geo.project(edge_points, geo.intrinsics(focal, focal, w / 2, h / 2))
    inside = geo.in_image(uv, w, h)
    u, v = np.round(uv[inside]).astype(int).T
    return float(grad[v, u].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="../shared/data/7scenes")
    ap.add_argument("--scene", default="redkitchen")
    ap.add_argument("--sequence", default="seq-01")
    ap.add_argument("--frames", default="0:700:50", help="start:stop:step")
    args = ap.parse_args()
    seq = SevenScenes(args.root, args.scene, args.sequence, calibration="none")
    scores = {(f, s): [] for f in FOCALS for s in SHIFTS}
    for index in range(*map(int, args.frames.split(":"))):
        frame = seq.frame(index)
        gy, gx = np.gradient(frame.depth)
        edges = (np.hypot(gx, gy) > EDGE_JUMP_M) & (frame.depth > 0)
        points, _ = geo.backproject(np.where(edges, frame.depth, 0), frame.K_depth)
        for f, s in scores:
            scores[(f, s)].append(edge_score(frame.color, points + [s, 0.0, 0.0], f))
    print(f"{args.scene}/{args.sequence} frames {args.frames}: mean colour gradient at projected depth edges")
    print("focal px | " + " | ".join(f"shift {s * 100:+.1f} cm" for s in SHIFTS))
    for f in FOCALS:
        print(f"{f:8.0f} | " + " | ".join(f"{np.mean(scores[(f, s)]):13.1f}" for s in SHIFTS))


if __name__ == "__main__":
    main()
