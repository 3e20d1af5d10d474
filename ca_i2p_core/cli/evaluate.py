"""``ca-i2p eval``: register every pair of a metadata file, print the paper-style table, write JSON / figures.

    ca-i2p eval [--checkpoint CKPT] --data-root PAIRS/data --metadata PAIRS/metadata/val.pkl \
        [--json OUT.json] [--figures DIR] [--max-pairs N] [--set gos.readout=mutual_argmax ...] [--keyframes]

The JSON is the metrics layer's ``{"pairs", "mean", "per_scene"}`` plus ``"latency_s": {"median", "p90"}``
(wall time of ``Registrar.register`` per pair) and what was evaluated. ``--figures`` writes one
correspondence overlay per pair (green: 3D error under the IR threshold against the ground truth; red:
above it, as the paper's Fig. 5) for up to ``--max-figures`` pairs, failures first, and a t-SNE of the
coarse image and point features with their MMD (Fig. 4) for the first pair.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from ca_i2p_core.cli.numbers import count, positive_int


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", default=None, help="checkpoint .pt (default: the shipped compact M8)")
    p.add_argument("--data-root", required=True, help="folder the records' paths are relative to")
    p.add_argument("--metadata", required=True, help="pairs metadata .pkl")
    p.add_argument("--json", default=None, help="write the metrics JSON here")
    p.add_argument("--figures", default=None, help="write correspondence overlays and a feature t-SNE here")
    p.add_argument("--max-figures", type=count, default=12, help="at most this many overlays (failures first)")
    p.add_argument("--max-pairs", type=count, default=0, help="evaluate at most N pairs, evenly spread (0 = all)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override an inference setting of the checkpoint's config (matching, gos, pnp, metric), "
        "e.g. gos.readout=mutual_argmax or gos.enabled=false; repeatable",
    )
    p.add_argument(
        "--export",
        default=None,
        help="also write an fp16 weights-only copy of the checkpoint with this report and the --set "
        "values embedded "
        "(how the shipped ca_i2p_core/checkpoints/ca_i2p_compact_m8.pt is made)",
    )
    p.add_argument(
        "--keyframes",
        action="store_true",
        help="register each pair with its fragment's first source frame as a keyframe (appearance matches "
        "beside CA-I2P's, docs/site_maps.md); pairs whose image is that frame, or whose frame was not "
        "copied, are registered without",
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads")
    p.add_argument("--no-progress", action="store_true")


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def write_overlays(outcomes: list, folder: Path, threshold: float, limit: int) -> list[Path]:
    from ca_i2p_core.figures import correspondence_figure
    from ca_i2p_core.metrics.registration import correspondence_errors

    failures_first = sorted(outcomes, key=lambda o: bool(o.metrics.get("RR")))
    paths = []
    for o in failures_first[:limit]:
        inl = (
            correspondence_errors(o.result.pixels, o.result.points, o.pair.cloud_to_image, o.pair.depth, o.pair.K)
            < threshold
        )
        status = "registered" if o.metrics.get("RR") else "FAILED"
        title = f"{o.pair.pair_id} (overlap {o.pair.overlap:.2f}) {status}"
        name = f"{'ok' if o.metrics.get('RR') else 'fail'}_{_safe_name(o.pair.pair_id)}.png"
        paths.append(
            correspondence_figure(
                folder / name,
                o.pair.image,
                o.pair.K,
                o.pair.points,
                o.pair.cloud_to_image,
                o.result.pixels,
                o.result.points,
                inl,
                title,
            )
        )
    return paths


def write_tsne(registrar, pair, folder: Path) -> float:
    from ca_i2p_core.figures import tsne_figure
    from ca_i2p_core.training.evaluation import coarse_features

    image_feats, point_feats = coarse_features(registrar, pair.image, pair.K, pair.points)
    return tsne_figure(
        folder / f"tsne_{_safe_name(pair.pair_id)}.png", image_feats, point_feats, title="coarse features"
    )


def run(args) -> int:
    import torch

    from ca_i2p_core.checkpoint import DEFAULT_CHECKPOINT
    from ca_i2p_core.cli import write_json
    from ca_i2p_core.config import apply_overrides
    from ca_i2p_core.data import read_metadata
    from ca_i2p_core.metrics import format_table
    from ca_i2p_core.registrar import Registrar
    from ca_i2p_core.training.evaluation import FragmentKeyframes, evaluate_records, spread_subset

    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        records = spread_subset(read_metadata(args.metadata), args.max_pairs)
        if not records:
            raise ValueError(f"{args.metadata} holds no pairs; expected a metadata file written by build-pairs")
        if not Path(args.data_root).is_dir():
            raise ValueError(f"--data-root {args.data_root}: not a folder; expected the data/ folder of the pairs")
        # metrics of random weights would be misleading: unlike Registrar, eval has no untrained fallback
        registrar = Registrar.from_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT, device=args.device)
        apply_overrides(registrar.cfg, args.set)  # the model reads the same config object
        cfg = registrar.cfg
        keyframes = FragmentKeyframes(args.data_root, cfg) if args.keyframes else None
        report, outcomes = evaluate_records(
            registrar, args.data_root, records, cfg.metric, progress=not args.no_progress, keyframes_of=keyframes
        )
    except ValueError as err:  # DataError of a record (missing cloud, bad field), CheckpointError, --set
        print(f"ca-i2p eval: {err}", file=sys.stderr)
        return 2
    report["checkpoint"] = str(args.checkpoint or "shipped")
    report["metadata"] = str(args.metadata)
    report["overrides"] = list(args.set)
    if keyframes is not None:
        report["pairs_with_keyframes"] = keyframes.used
    print(format_table(report))
    if keyframes is not None:
        print(f"{keyframes.used} of {len(outcomes)} pairs registered with their fragment's first frame as keyframe")
    lat = report["latency_s"]
    print(f"latency per registration: median {lat['median']:.3f} s, p90 {lat['p90']:.3f} s ({len(outcomes)} pairs)")
    if args.figures:
        folder = Path(args.figures)
        paths = write_overlays(outcomes, folder, cfg.metric.ir_threshold, args.max_figures)
        if outcomes:
            report["mmd"] = write_tsne(registrar, outcomes[0].pair, folder)
            print(f"MMD of coarse image vs point features ({outcomes[0].pair.pair_id}): {report['mmd']:.4f}")
        print(f"figures: {len(paths)} overlays and a t-SNE in {folder}")
    if args.json and not write_json(args.json, report, "eval"):
        return 2
    if args.export:
        from ca_i2p_core.checkpoint import export_checkpoint
        from ca_i2p_core.training.trainer import describe_data

        embedded = {**report, "data": describe_data(records, args.metadata, args.data_root), "device": args.device}
        # the shipped config carries the --set values the report was measured with
        path = export_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT, args.export, embedded, cfg=cfg)
        print(f"exported {path} ({path.stat().st_size / 2**20:.1f} MiB, float16)")
    return 0
