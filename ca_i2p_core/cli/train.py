"""``ca-i2p train``: train a CA-I2P model on pairs metadata (single process, or torchrun for DDP).

    ca-i2p train --config compact --ablation M8 --data-root PAIRS/data --metadata PAIRS/metadata/train.pkl \
        --val-metadata VAL/metadata/val.pkl --val-data-root VAL/data --out runs/compact_m8 --resume
    torchrun --nproc_per_node 2 -m ca_i2p train ... --device cuda       # DDP, nccl
    ca-i2p train ... --pretrained xfeat     # image encoder from published weights (docs/pretrained_encoders.md)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ca_i2p_core.cli.numbers import count, positive_float, positive_int
from ca_i2p_core.config import ABLATIONS, PRESETS, TRAINING_SECTIONS, apply_overrides, get_config


def add_arguments(p) -> None:
    p.add_argument("--config", choices=sorted(PRESETS), default="compact", help="config preset")
    p.add_argument(
        "--ablation",
        choices=sorted(ABLATIONS),
        default=None,
        help="the paper's ablation row (M1 = 2D3D-MATR baseline ... M8 = all modules)",
    )
    p.add_argument("--data-root", required=True, help="folder the training records' paths are relative to")
    p.add_argument(
        "--metadata",
        required=True,
        nargs="+",
        help="training pairs metadata .pkl (several: concatenated, e.g. one a scene)",
    )
    p.add_argument(
        "--val-metadata",
        default=None,
        help="in-scene validation pairs .pkl (training scenes, frames kept apart from training's)",
    )
    p.add_argument("--val-data-root", default=None, help="folder of the validation records (default --data-root)")
    p.add_argument(
        "--cross-val-metadata",
        default=None,
        help="cross-scene validation pairs .pkl (scenes not in training); picks best.pt when given",
    )
    p.add_argument(
        "--cross-val-data-root", default=None, help="folder of the cross-scene records (default --data-root)"
    )
    p.add_argument(
        "--no-scene-balance",
        action="store_true",
        help="draw training pairs uniformly (default: every scene equally often)",
    )
    p.add_argument("--out", required=True, help="run directory (checkpoints, CSV logs, curves.png)")
    p.add_argument("--epochs", type=positive_int, default=None, help="epochs (default: the config's train.epochs)")
    p.add_argument("--max-steps", type=count, default=None, help="stop after this many optimizer steps in total")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/last.pt with its config (starts fresh when there is none)",
    )
    from ca_i2p_core.model.pretrained_encoders import ENCODERS, PRETRAINED

    p.add_argument(
        "--encoder",
        choices=["resnet", *ENCODERS],
        default=None,
        help="image encoder (default: the preset's, resnet; with --init: the starting checkpoint's)",
    )
    p.add_argument(
        "--pretrained",
        choices=sorted(PRETRAINED),
        default=None,
        help="initialise the image encoder from these published weights (a pip package, see "
        "requirements-nodeps.txt; sets --encoder to theirs when not given); a fresh run loads "
        "them, not --init or --resume",
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="start from this checkpoint's weights (fine-tuning: new optimizer, step 0; ignored with a "
        "--resume that finds OUT/last.pt)",
    )
    p.add_argument(
        "--init-drop-modules",
        action="store_true",
        help="with --init: the checkpoint may hold CAA modules (ICE, PCE, CMCF) this ablation row has "
        "not; their weights are left out (e.g. an M1 fine-tuned from an M8)",
    )
    p.add_argument(
        "--point-appearance",
        action="store_true",
        help="point.appearance_input: the point branch also takes lifted XFeat descriptors (pairs of build-pairs "
        "--appearance); with --init from a checkpoint without it the new branch starts at zero",
    )
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (under torchrun: cuda = cuda:LOCAL_RANK)")
    p.add_argument(
        "--amp", action=argparse.BooleanOptionalAction, default=None, help="mixed precision (default: on for CUDA only)"
    )
    p.add_argument("--num-workers", type=count, default=1, help="DataLoader workers preparing point pyramids")
    p.add_argument("--val-every", type=count, default=0, help="validate every N steps (0: at epoch ends only)")
    p.add_argument("--val-pairs", type=count, default=30, help="cap on validation pairs (evenly spread; 0 = all)")
    p.add_argument("--save-every", type=positive_int, default=50, help="write OUT/last.pt every N steps")
    p.add_argument("--seed", type=count, default=None, help="seed (default: the config's train.seed)")
    p.add_argument("--lr", type=positive_float, default=None, help="learning rate (default: the config's train.lr)")
    p.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="torch threads of the main process (CPU default: cores per process minus --num-workers)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a training setting of the config (data, augment, loss, train), e.g. "
        "augment.enabled=false or train.lr_decay=0.9; repeatable; stored in the run's config",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars (logs still written)")


def resolve_config(args):
    """The preset + ablation, or on --resume the config stored in OUT/last.pt (it must not change mid-run)."""
    last = Path(args.out) / "last.pt"
    if args.resume and last.is_file():
        from ca_i2p_core.checkpoint import read_checkpoint

        cfg = read_checkpoint(last)["config"]
        asked = get_config(args.config, args.ablation)
        other_image = args.encoder not in (None, cfg.image.encoder) or args.pretrained not in (
            None,
            cfg.image.pretrained,
        )
        if (asked.caa, asked.gos, asked.name) != (cfg.caa, cfg.gos, cfg.name) or other_image or args.set:
            print(
                f"--resume: using the config of {last} ({cfg.name}), not --config/--ablation/--encoder/--pretrained"
                "/--set",
                file=sys.stderr,
            )
        return cfg
    if args.resume:
        print(f"--resume: {last} does not exist yet; starting a new run", file=sys.stderr)
        args.resume = False
    cfg = get_config(args.config, args.ablation)
    _set_encoder(cfg, args)
    cfg.point.appearance_input = args.point_appearance
    if args.epochs is not None:
        cfg.train.epochs = args.epochs
    if args.lr is not None:
        cfg.train.lr = args.lr
    apply_overrides(cfg, args.set, TRAINING_SECTIONS)
    return cfg


def _set_encoder(cfg, args) -> None:
    """--encoder / --pretrained into cfg.image; --init without them keeps the starting checkpoint's encoder."""
    from ca_i2p_core.model.pretrained_encoders import PRETRAINED, pretrained_entry

    if args.init and args.encoder is None and args.pretrained is None:
        from ca_i2p_core.checkpoint import read_checkpoint

        start = read_checkpoint(args.init)["config"].image
        cfg.image.encoder, cfg.image.pretrained = start.encoder, start.pretrained
        return
    if args.pretrained is not None:
        cfg.image.pretrained = args.pretrained
        cfg.image.encoder = args.encoder or PRETRAINED[args.pretrained]["encoder"]
    elif args.encoder is not None:
        cfg.image.encoder = args.encoder
    pretrained_entry(cfg.image)  # a ValueError when the weights belong to another encoder


def run(args) -> int:
    from ca_i2p_core.training.trainer import Trainer, TrainOptions

    try:
        cfg = resolve_config(args)
    except ValueError as err:  # CheckpointError: a damaged last.pt
        print(f"ca-i2p train: {err}", file=sys.stderr)
        return 2
    opts = TrainOptions(
        data_root=args.data_root,
        metadata=args.metadata,
        out=args.out,
        val_metadata=args.val_metadata,
        val_data_root=args.val_data_root,
        cross_val_metadata=args.cross_val_metadata,
        cross_val_data_root=args.cross_val_data_root,
        scene_balance=not args.no_scene_balance,
        epochs=args.epochs,
        max_steps=args.max_steps,
        resume=args.resume,
        init=args.init,
        init_drop_modules=args.init_drop_modules,
        device=args.device,
        amp=args.amp,
        num_workers=args.num_workers,
        val_every=args.val_every,
        val_pairs=args.val_pairs,
        save_every=args.save_every,
        seed=args.seed,
        threads=args.threads,
        progress=not args.no_progress,
    )
    try:
        trainer = Trainer(cfg, opts)
    except ValueError as err:  # missing / bad metadata, no pairs, bad --device, bad last.pt
        print(f"ca-i2p train: {err}", file=sys.stderr)
        return 2
    try:
        summary = trainer.train()
    except KeyboardInterrupt:
        return 130
    if trainer.dist.is_main:
        print(json.dumps(summary))
    return 0
