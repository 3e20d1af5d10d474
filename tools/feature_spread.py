"""Collapse check: mean pairwise cosine of a run's coarse patch and node features on two validation pairs
(1.0 = every feature the same). Usage: python tools/feature_spread.py runs/xs_scratch_m8 runs/xs_shipped_m8 ..."""

import sys

import torch

from ca_i2p_core.checkpoint import load_into_model, read_checkpoint
from ca_i2p_core.data import read_metadata
from ca_i2p_core.data.dataset import PairDataset
from ca_i2p_core.model import CAI2P
from ca_i2p_core.training.items import training_item

torch.set_num_threads(2)
recs = read_metadata("work/pairs_xscene/metadata/redkitchen_val.pkl")[::40]
for run in sys.argv[1:]:
    p = read_checkpoint(f"{run}/last.pt")
    cfg = p["config"]
    m = CAI2P(cfg)
    load_into_model(m, p["state_dict"], cfg, cfg)
    m.eval()
    ds = PairDataset("work/pairs_xscene/data", recs, cfg, train=False)
    for i in range(len(recs)):
        item = training_item(ds[i], cfg)
        with torch.no_grad():
            out = m(item["inputs"])
        pf, nf = out["patch_feats"], out["node_feats"][out["node_valid"]]
        cos_p = (pf @ pf.t()).mean().item()
        cos_n = (nf @ nf.t()).mean().item()
        cos_pn = (pf @ nf.t()).mean().item()
        print(run, f"mean pairwise cos: patches {cos_p:.3f} nodes {cos_n:.3f}  patch-node {cos_pn:.3f}")
