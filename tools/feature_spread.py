"""Coarse features per room: are they all alike, and does a patch find its node?

    python tools/feature_spread.py runs/xs_scratch_m8 checkpoints/stage1_xfeat_m8.pt \
        --sets redkitchen_val apt0_near hololens_near --pairs 8

For each checkpoint (a .pt file, or a run folder's last.pt) and each pairs set of work/pairs_xscene,
over ``--pairs`` pairs spread through the set, one row of means:
- patch / node cos: mean pairwise cosine among the image patch / point node features (1.0 = every
  feature the same: the loss's starting plateau, docs/results.md);
- pos / neg cos: patch-node cosine where their ground-truth overlap is > 0.3 / is 0;
- top-1 hit: share of patches (with a node of overlap > 0.3) whose most similar node overlaps them at all.
A room the model generalises to keeps pos well above neg; where they meet, its coarse matching is chance.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ca_i2p_core.data import read_metadata  # noqa: E402
from ca_i2p_core.data.dataset import PairDataset  # noqa: E402
from ca_i2p_core.model import CAI2P  # noqa: E402
from ca_i2p_core.registrar import Registrar  # noqa: E402
from ca_i2p_core.training.items import training_item  # noqa: E402

XS = Path("work/pairs_xscene")


def load(path: Path) -> CAI2P:
    return Registrar.from_checkpoint(path / "last.pt" if path.is_dir() else path).model


def pair_stats(model: CAI2P, item: dict) -> list[float]:
    with torch.no_grad():
        out = model(item["inputs"])
    valid = out["node_valid"].numpy()
    pf, nf = out["patch_feats"], out["node_feats"][out["node_valid"]]
    sim = (pf @ nf.t()).numpy()
    overlap = np.minimum(np.asarray(item["gt"]["overlap_2d"]), np.asarray(item["gt"]["overlap_3d"]))[:, valid]
    rows = overlap.max(1) > 0.3
    hit = overlap[rows][np.arange(rows.sum()), sim[rows].argmax(1)] > 0
    return [
        (pf @ pf.t()).mean().item(),
        (nf @ nf.t()).mean().item(),
        float(sim[overlap > 0.3].mean()),
        float(sim[overlap == 0].mean()),
        float(hit.mean()),
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help=".pt files or run folders (their last.pt)")
    p.add_argument("--sets", nargs="+", default=["redkitchen_val"], help="pairs files in work/pairs_xscene/metadata")
    p.add_argument("--pairs", type=int, default=8, help="pairs per set, spread evenly through it")
    args = p.parse_args()
    torch.set_num_threads(1)
    print("| checkpoint | set | patch cos | node cos | pos cos | neg cos | top-1 hit |")
    print("|---|---|---|---|---|---|---|")
    for ckpt in args.checkpoints:
        model = load(ckpt)
        for name in args.sets:
            records = read_metadata(XS / "metadata" / f"{name}.pkl")
            records = records[:: max(1, len(records) // args.pairs)][: args.pairs]
            ds = PairDataset(XS / "data", records, model.cfg, train=False)
            stats = np.nanmean([pair_stats(model, training_item(ds[i], model.cfg)) for i in range(len(ds))], 0)
            print(f"| {ckpt} | {name} | " + " | ".join(f"{v:.3f}" for v in stats) + " |")


if __name__ == "__main__":
    main()
