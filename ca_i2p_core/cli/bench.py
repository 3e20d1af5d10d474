"""``ca-i2p bench``: end-to-end and per-stage latency over real pairs, with their RR; GOS and mutual top-k
(and any PnP solvers asked for) in one run.

    ca-i2p bench [--checkpoint CKPT | --random-init [--config compact|paper] [--ablation Mk]]
                 [--pairs META.pkl ... --data-root DIR] [--max-pairs N] [--solver usac usac_magsac ...]
                 [--set SECTION.KEY=VALUE ...] [--runs 1] [--warmup 1] [--threads N] [--device cpu] [--json OUT]

Weights: the shipped checkpoint unless ``--checkpoint`` names another; random weights only with
``--random-init`` (labelled so in the table and the JSON). Pairs: ``--pairs`` metadata files (paths
relative to ``--data-root``), by default the shipped set in ``ca_i2p_core/bench_pairs`` (45 pairs from
three rooms, easy to failing; its README). Every pair is loaded once, then each variant (matcher x
solver) registers it ``--runs`` times, the variants alternating pair by pair so a change of machine
load hits them alike; ``--warmup`` untimed registrations of the first pair go before. The table
shows the median and p90 of each stage and of the wall time of ``Registrar.register``, the RR of the
pairs (paper's RMSE rule; last run of each pair) and how many ended in a "no reliable pose" verdict.
``peak_memory_mb`` is the process's peak resident memory on CPU (model included), the peak allocated
GPU memory on CUDA. ``--json`` writes ``{"config", "ablation", "weights", "device", "threads",
"metadata", "data_root", "pairs", "pairs_per_scene", "image_sizes", "peak_memory_mb", "gos_topk_ratio":
{solver: x}, "runs": {"<matcher>/<solver>": {"gos", "solver", "total_s": {"median", "p90"}, "stages":
{name: {"median", "p90"}}, "RR", "RR_per_scene", "registered", "no_reliable_pose", "per_pair": [{"pair_id",
"scene", "total_s", "pnp_s", "success", "reason", "RR", "RMSE"}]}}}``.
"""

from __future__ import annotations

import copy
import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ca_i2p_core.cli.numbers import count, positive_int
from ca_i2p_core.config import ABLATIONS, PRESETS, Config
from ca_i2p_core.metrics.report import median_p90

BENCH_PAIRS = Path(__file__).resolve().parents[1] / "bench_pairs"
MATCHERS = (("gos", True), ("topk", False))


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", default=None, help="weights (default: the shipped checkpoint)")
    p.add_argument(
        "--random-init",
        action="store_true",
        help="time randomly initialised weights of --config / --ablation instead (labelled UNTRAINED)",
    )
    p.add_argument("--config", choices=sorted(PRESETS), default="compact", help="preset of --random-init")
    p.add_argument("--ablation", choices=sorted(ABLATIONS), default=None, help="module switches of --random-init")
    p.add_argument(
        "--site",
        default=None,
        help="a site map (ca-i2p map build) of the pairs' room: each image is registered against it with its "
        "keyframes, both sources and the appearance source alone (timing only: the pairs' ground truth is "
        "in their fragments' frames, so no RR)",
    )
    p.add_argument(
        "--pairs",
        nargs="+",
        default=None,
        metavar="METADATA",
        help=f"pairs metadata .pkl files (default: every one in {BENCH_PAIRS}/metadata)",
    )
    p.add_argument(
        "--data-root",
        default=None,
        help="folder the records' paths are relative to (default with the shipped pairs: their data/)",
    )
    p.add_argument("--max-pairs", type=count, default=0, help="at most N pairs a file, evenly spread (0 = all)")
    p.add_argument(
        "--solver",
        nargs="+",
        default=None,
        help="PnP solvers to time side by side, e.g. usac usac_magsac (default: the config's pnp.solver)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override an inference setting (matching, gos, pnp, metric), as in ca-i2p eval",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--runs", type=positive_int, default=1, help="timed registrations per pair and variant")
    p.add_argument("--warmup", type=count, default=1, help="untimed registrations of the first pair per variant")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads (default: torch's choice)")
    p.add_argument("--json", default=None)
    p.add_argument("--no-progress", action="store_true")


def load_pairs(args) -> tuple[list, list[str], Path]:
    """(Pairs, metadata paths, data root) of --pairs or the shipped set."""
    from ca_i2p_core.data import load_pair, read_metadata
    from ca_i2p_core.training.evaluation import spread_subset

    if args.pairs:
        if not args.data_root:
            raise ValueError("--pairs needs --data-root (the folder the records' paths are relative to)")
        files, root = [Path(f) for f in args.pairs], Path(args.data_root)
    else:
        files, root = sorted((BENCH_PAIRS / "metadata").glob("*.pkl")), Path(args.data_root or BENCH_PAIRS / "data")
        if not files:
            raise ValueError(f"no shipped bench pairs in {BENCH_PAIRS}/metadata; pass --pairs and --data-root")
    records = [r for f in files for r in spread_subset(read_metadata(f), args.max_pairs)]
    return [load_pair(root, r) for r in records], [str(f) for f in files], root


def build_registrars(args) -> tuple[Config, str, dict]:
    """(config, weights label, {"<matcher>/<solver>": Registrar}); one model per matcher, shared by the solvers."""
    import torch

    from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
    from ca_i2p_core.config import apply_overrides, get_config
    from ca_i2p_core.model import CAI2P
    from ca_i2p_core.pose.pnp import check_config
    from ca_i2p_core.registrar import Registrar

    if args.random_init:
        if args.checkpoint:
            raise ValueError("--random-init and --checkpoint exclude each other")
        cfg = get_config(args.config, args.ablation)
        torch.manual_seed(cfg.train.seed)
        state = CAI2P(cfg).state_dict()
        weights = f"random init (UNTRAINED {' '.join(filter(None, (cfg.name, args.ablation)))})"
    else:
        if args.ablation:
            raise ValueError("--ablation applies to --random-init; a checkpoint brings its own modules")
        path = args.checkpoint or DEFAULT_CHECKPOINT
        state, cfg, _ = load_checkpoint(path)
        weights = str(path)
    apply_overrides(cfg, args.set)
    solvers = args.solver or [cfg.pnp.solver]
    out = {}
    for matcher, gos in MATCHERS:
        variant = copy.deepcopy(cfg)
        variant.gos.enabled = gos
        model = CAI2P(variant)
        model.load_state_dict(state)
        for solver in solvers:
            solver_cfg = copy.deepcopy(variant)
            solver_cfg.pnp.solver = solver
            check_config(solver_cfg.pnp)
            out[f"{matcher}/{solver}"] = Registrar(model, solver_cfg, device=args.device)
    return cfg, weights, out


def _peak_memory_mb(device) -> float:
    import torch

    if str(device).startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def site_variants(registrars: dict, site_path: str) -> tuple[dict, Any]:
    """With a site: the first variant's registrar, registering against the site with each of ``SITE_SOURCES``
    ("site-fallback/<solver>", "site-both/<solver>", "site-appearance/<solver>"), and the loaded site."""
    from ca_i2p_core.appearance import SITE_SOURCES
    from ca_i2p_core.site.load import load_site

    name, registrar = next(iter(registrars.items()))
    site = load_site(site_path, registrar.cfg.appearance)
    solver = name.split("/", 1)[1]
    return {f"site-{sources}/{solver}": (registrar, sources) for sources in SITE_SOURCES}, site


def time_pairs(registrars: dict, pairs: list, runs: int, warmup: int, device, progress: bool = True, site=None) -> dict:
    """Per variant: wall time and stage timings of every timed registration, and each pair's last result.
    With ``site`` the variants are (registrar, sources) pairs registering against the site's keyframes."""
    import torch

    from ca_i2p_core.metrics import evaluate_pair
    from ca_i2p_core.pose.pnp import NO_RELIABLE_POSE

    def once(variant, pair):
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        if site is None:
            res = variant.register(pair.image, pair.K, pair.points)
        else:  # each timed registration as a new frame's: nothing the last one of this image computed is reused
            variant[0].forget_frame()
            res = variant[0].register(pair.image, pair.K, site.points, keyframes=site.keyframes, sources=variant[1])
        if str(device).startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - start, res

    for registrar in registrars.values():
        for _ in range(warmup):
            once(registrar, pairs[0])
    log: dict[str, dict[str, Any]] = {name: {"totals": [], "stages": {}, "per_pair": []} for name in registrars}
    for pair in tqdm(pairs, desc="bench", disable=not progress, leave=False):
        for name, registrar in registrars.items():
            for _ in range(runs):
                total, res = once(registrar, pair)
                log[name]["totals"].append(total)
                for stage, seconds in res.timings.items():
                    if stage != "total":
                        log[name]["stages"].setdefault(stage, []).append(seconds)
            cfg_metric = (registrar if site is None else registrar[0]).cfg.metric
            m = evaluate_pair(
                res.pixels, res.points, res.transform if res.success and site is None else None, pair, cfg_metric
            )
            log[name]["per_pair"].append(
                {
                    "pair_id": pair.pair_id,
                    "scene": pair.scene,
                    "total_s": total,
                    "pnp_s": res.timings.get("pnp", 0.0),
                    "success": bool(res.success),
                    "reason": res.reason,
                    "RR": m["RR"],
                    "RMSE": m["RMSE"],
                }
            )
    out = {}
    for name, entry in log.items():
        per_pair = entry["per_pair"]
        scenes = sorted({p["scene"] for p in per_pair})
        out[name] = {
            "gos": name.startswith("gos/"),
            "solver": name.split("/", 1)[1],
            "total_s": median_p90(entry["totals"]),
            "stages": {stage: median_p90(v) for stage, v in entry["stages"].items()},
            "RR": 100.0 * float(np.mean([p["RR"] for p in per_pair])),
            "RR_per_scene": {s: 100.0 * float(np.mean([p["RR"] for p in per_pair if p["scene"] == s])) for s in scenes},
            "registered": sum(p["success"] for p in per_pair),
            "no_reliable_pose": sum(p["reason"].startswith(NO_RELIABLE_POSE) for p in per_pair),
            "per_pair": per_pair,
        }
    return out


def format_bench(result: dict) -> str:
    runs = result["runs"]
    names = list(runs)
    stages = list(dict.fromkeys(s for r in runs.values() for s in r["stages"]))
    width = max(17, *(len(n) + 2 for n in names))
    scenes = ", ".join(f"{s} {n}" for s, n in result["pairs_per_scene"].items())
    lines = [
        f"weights {result['weights']} ({result['config']})  device {result['device']}  threads {result['threads']}",
        f"pairs {result['pairs']} ({scenes})",
        f"{'median / p90 (s)':<22}" + "".join(f"{n:>{width}}" for n in names),
    ]

    def row(label, cell):
        lines.append(f"{label:<22}" + "".join(f"{cell(runs[n]):>{width}}" for n in names))

    for stage in stages:
        row(
            stage,
            lambda r, s=stage: (
                f"{r['stages'][s]['median']:.3f} / {r['stages'][s]['p90']:.3f}" if s in r["stages"] else "-"
            ),
        )
    row("end to end", lambda r: f"{r['total_s']['median']:.3f} / {r['total_s']['p90']:.3f}")
    row("RR (%)", lambda r: f"{r['RR']:.1f}")
    for scene in result["pairs_per_scene"]:
        row(f"  RR {scene[:17]}", lambda r, s=scene: f"{r['RR_per_scene'][s]:.1f}")
    row("registered", lambda r: f"{r['registered']}")
    row("no reliable pose", lambda r: f"{r['no_reliable_pose']}")
    ratios = ", ".join(f"{s} {x:.2f}x" for s, x in result["gos_topk_ratio"].items())
    if result.get("site"):
        lines.append(f"site {result['site']}: RR not scored (the pairs' ground truth is in their fragments' frames)")
    else:
        lines.append(f"GOS / top-k end-to-end median: {ratios} (the paper's GOS: 2.2x)")
    lines.append(f"peak memory {result['peak_memory_mb']:.0f} MB")
    return "\n".join(lines)


def run(args) -> int:
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        pairs, files, root = load_pairs(args)
        if not pairs:
            raise ValueError(f"no pairs in {', '.join(files)}")
        cfg, weights, registrars = build_registrars(args)
    except ValueError as err:  # bad metadata / checkpoint / --set / flags: named in the message
        print(f"ca-i2p bench: {err}", file=sys.stderr)
        return 2
    site = None
    if args.site:
        try:
            registrars, site = site_variants(registrars, args.site)
        except ValueError as err:
            print(f"ca-i2p bench: {err}", file=sys.stderr)
            return 2
    runs = time_pairs(registrars, pairs, args.runs, args.warmup, args.device, not args.no_progress, site)
    solvers = list(dict.fromkeys(r["solver"] for r in runs.values()))
    result = {
        "config": cfg.name,
        "ablation": args.ablation,
        "weights": weights,
        "device": str(args.device),
        "threads": torch.get_num_threads(),
        "metadata": files,
        "data_root": str(root),
        "pairs": len(pairs),
        "pairs_per_scene": {s: sum(p.scene == s for p in pairs) for s in dict.fromkeys(p.scene for p in pairs)},
        "image_sizes": sorted({(int(p.image.shape[1]), int(p.image.shape[0])) for p in pairs}),
        "peak_memory_mb": round(_peak_memory_mb(args.device), 1),
        "gos_topk_ratio": {}
        if site
        else {s: runs[f"gos/{s}"]["total_s"]["median"] / runs[f"topk/{s}"]["total_s"]["median"] for s in solvers},
        "site": args.site,
        "runs": runs,
    }
    print(format_bench(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0
