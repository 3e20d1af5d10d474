"""Image encoders side by side: parameters and forward latency of the image backbone (encoder + decoder,
best of --repeats runs, one thread, no autograd) on frame 0 of 7-Scenes redkitchen seq-01 at the compact
input_scale (0.5: 320x240) and at full resolution (640x480), and the full CAI2P compact M8 with each
encoder: parameters and the size of its float16 checkpoint (written with save_checkpoint(half=True), as
the shipped one). Prints a table.

    OMP_NUM_THREADS=1 .venv/bin/python tools/bench_encoders.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import torch

from ca_i2p_core.checkpoint import save_checkpoint
from ca_i2p_core.config import get_config
from ca_i2p_core.model import CAI2P
from ca_i2p_core.model.inputs import prepare_image
from ca_i2p_core.model.pretrained_encoders import ENCODERS

IMAGE = "data/7scenes/redkitchen/seq-01/frame-000000.color.jpg"
DECODER = ("lateral_deep", "lateral3", "lateral2", "smooth2", "lateral1", "smooth1", "fine")


def _params(module) -> int:
    return sum(p.numel() for p in module.parameters())


def _latency(backbone, image, repeats: int) -> float:
    times = []
    with torch.no_grad():
        for i in range(repeats + 2):  # two warm-up runs
            start = time.perf_counter()
            backbone(image)
            if i >= 2:
                times.append(time.perf_counter() - start)
    return min(times)  # the least disturbed run on a shared machine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument(
        "--shared",
        help="the shared folder (default $CA_I2P_SHARED or ../shared)",
        default=os.environ.get("CA_I2P_SHARED", Path(__file__).resolve().parents[2] / "shared"),
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    rgb = cv2.cvtColor(cv2.imread(str(Path(args.shared) / IMAGE)), cv2.COLOR_BGR2RGB)
    rows = []
    for encoder in ["resnet", *ENCODERS]:
        cfg = get_config("compact", "M8")
        cfg.image.encoder = encoder
        torch.manual_seed(0)
        model = CAI2P(cfg).eval()
        backbone = model.image_backbone
        latencies = []
        for scale in (cfg.image.input_scale, 1.0):
            cfg.image.input_scale = scale
            latencies.append(_latency(backbone, prepare_image(rgb, cfg), args.repeats))
        with tempfile.TemporaryDirectory() as tmp:
            size = save_checkpoint(Path(tmp) / "m.pt", model, cfg, half=True).stat().st_size
        decoder = sum(_params(getattr(backbone, n)) for n in DECODER)
        rows.append((encoder, _params(backbone) - decoder, _params(backbone), *latencies, _params(model), size / 1e6))
    head = (
        "encoder",
        "encoder params",
        "backbone params",
        "ms 320x240 (best)",
        "ms 640x480 (best)",
        "CAI2P M8 params",
        "fp16 ckpt MB",
    )
    print(" | ".join(head))
    for name, enc, bb, t_half, t_full, total, mb in rows:
        print(
            f"{name} | {enc / 1e6:.3f} M | {bb / 1e6:.3f} M | {t_half * 1e3:.1f} | {t_full * 1e3:.1f} | "
            f"{total / 1e6:.3f} M | {mb:.1f}"
        )


if __name__ == "__main__":
    main()
