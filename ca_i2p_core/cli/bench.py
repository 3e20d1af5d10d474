"""``ca-i2p bench``: per-stage latency and peak memory of one registration, GOS and mutual top-k in one run.

    ca-i2p bench [--config compact|paper] [--ablation Mk] [--points 30000] [--device cpu] [--runs 5] [--json OUT]

The input is a real 640x480 7-Scenes frame and a cloud of ``--points`` points back-projected from real
depth (``$CA_I2P_SHARED/data/7scenes``, frames 0, 10, ... until there are enough), moved to the world
frame. Weights come from ``--checkpoint``; without one the preset is randomly initialised (the matcher
then finds few inliers, so PnP-RANSAC runs to its iteration cap: a pessimistic PnP time). Each variant
runs ``--warmup`` untimed and ``--runs`` timed registrations; the table shows medians. ``peak_memory_mb``
is the process's peak resident memory on CPU (model included) and the peak allocated GPU memory on CUDA.
``--json`` writes ``{"config", "points", "image_size", "peak_memory_mb", "runs": {"gos": {"total_s",
"stages": {name: s}}, "topk": {...}}}``.
"""
from __future__ import annotations

import copy
import json
import os
import resource
import statistics
import time
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry
from ca_i2p_core.config import ABLATIONS, PRESETS


def add_arguments(p) -> None:
    p.add_argument("--config", choices=sorted(PRESETS), default="compact")
    p.add_argument("--ablation", choices=sorted(ABLATIONS), default=None,
                   help="module switches (GOS is forced on / off for the two variants either way)")
    p.add_argument("--checkpoint", default=None, help="weights to use (its config wins over --config)")
    p.add_argument("--points", type=int, default=30000, help="points in the input cloud")
    p.add_argument("--device", default="cpu")
    p.add_argument("--runs", type=int, default=5, help="timed registrations per variant (median reported)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    p.add_argument("--frames", default=None, help="7-Scenes sequence folder (default: the shared redkitchen seq-01)")
    p.add_argument("--json", default=None)


def bench_input(seq_dir: Path, n_points: int, seed: int = 0):
    """(image, K, world points) from real frames: frame 0's image and depth of frames 0, 10, 20, ..."""
    from ca_i2p_core.data.frames import read_color, read_depth, read_pose_matrix

    K = geometry.intrinsics(585.0, 585.0, 320.0, 240.0)
    image = read_color(seq_dir / "frame-000000.color.jpg" if (seq_dir / "frame-000000.color.jpg").exists()
                       else seq_dir / "frame-000000.color.png")
    clouds, have, frame = [], 0, 0
    while have < n_points:
        depth_path = seq_dir / f"frame-{frame:06d}.depth.png"
        if not depth_path.exists():
            raise ValueError(f"{seq_dir}: only {have} depth points in the frames there; asked for {n_points}")
        depth = read_depth(depth_path, 1000.0, 6.0)
        pts, _ = geometry.backproject(depth, K)
        clouds.append(geometry.transform(read_pose_matrix(seq_dir / f"frame-{frame:06d}.pose.txt"), pts))
        have += len(pts)
        frame += 10
    cloud = np.concatenate(clouds)
    pick = np.random.default_rng(seed).choice(len(cloud), n_points, replace=False)
    return image, K, cloud[pick].astype(np.float32)


def _peak_memory_mb(device) -> float:
    import torch

    if str(device).startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2 ** 20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0     # Linux reports KiB


def time_variants(registrars: dict, image, K, points, runs: int, warmup: int, device) -> dict:
    """Median total and per-stage seconds of each registrar; the variants alternate run by run, so a
    change of machine load hits both alike."""
    import torch

    def once(registrar):
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        res = registrar.register(image, K, points)
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - start, res

    for _ in range(warmup):
        for registrar in registrars.values():
            once(registrar)
    totals = {name: [] for name in registrars}
    stages = {name: {} for name in registrars}
    last = {}
    for _ in range(runs):
        for name, registrar in registrars.items():
            total, last[name] = once(registrar)
            totals[name].append(total)
            for stage, seconds in last[name].timings.items():
                if stage != "total":
                    stages[name].setdefault(stage, []).append(seconds)
    return {name: {"total_s": statistics.median(totals[name]),
                   "stages": {k: statistics.median(v) for k, v in stages[name].items()},
                   "correspondences": int(last[name].num_correspondences), "inliers": int(last[name].num_inliers)}
            for name in registrars}


def build_registrars(args):
    """Two registrars sharing one set of weights: GOS on and GOS off (mutual top-k)."""
    import torch

    from ca_i2p_core.checkpoint import load_checkpoint
    from ca_i2p_core.config import get_config
    from ca_i2p_core.model import CAI2P
    from ca_i2p_core.registrar import Registrar

    if args.checkpoint:
        state, cfg, _ = load_checkpoint(args.checkpoint)
        if args.ablation:
            cfg.caa.ice, cfg.caa.pce, cfg.caa.cmcf, _ = ABLATIONS[args.ablation]
    else:
        cfg = get_config(args.config, args.ablation)
        torch.manual_seed(cfg.train.seed)
        state = CAI2P(cfg).state_dict()
    out = {}
    for name, gos in (("gos", True), ("topk", False)):
        variant = copy.deepcopy(cfg)
        variant.gos.enabled = gos
        model = CAI2P(variant)
        model.load_state_dict(state)
        out[name] = Registrar(model, variant, device=args.device)
    return cfg, out


def format_bench(result: dict) -> str:
    gos, topk = result["runs"]["gos"], result["runs"]["topk"]
    names = list(dict.fromkeys([*gos["stages"], *topk["stages"]]))
    lines = [f"config {result['config']}  points {result['points']}  image {result['image_size'][0]}x"
             f"{result['image_size'][1]}  device {result['device']}  weights {result['weights']}",
             f"{'stage':<24}{'gos (s)':>10}{'topk (s)':>10}"]
    for n in names:
        lines.append(f"{n:<24}{gos['stages'].get(n, float('nan')):>10.4f}{topk['stages'].get(n, float('nan')):>10.4f}")
    lines.append(f"{'total (median)':<24}{gos['total_s']:>10.4f}{topk['total_s']:>10.4f}")
    lines.append(f"GOS / top-k total time: {gos['total_s'] / topk['total_s']:.2f}x (the paper's GOS: 2.2x)   "
                 f"peak memory {result['peak_memory_mb']:.0f} MB")
    return "\n".join(lines)


def run(args) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    shared = Path(os.environ.get("CA_I2P_SHARED", Path(__file__).resolve().parents[2].parent / "shared"))
    seq = Path(args.frames) if args.frames else shared / "data" / "7scenes" / "redkitchen" / "seq-01"
    image, K, points = bench_input(seq, args.points)
    cfg, registrars = build_registrars(args)
    runs = time_variants(registrars, image, K, points, args.runs, args.warmup, args.device)
    result = {"config": cfg.name, "ablation": args.ablation, "points": int(args.points),
              "image_size": [int(image.shape[1]), int(image.shape[0])], "device": str(args.device),
              "threads": torch.get_num_threads(), "weights": args.checkpoint or "random init",
              "peak_memory_mb": round(_peak_memory_mb(args.device), 1), "runs": runs}
    print(format_bench(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0
