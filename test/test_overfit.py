"""End to end on real data: the whole chain (network, losses, GOS matching, fine matching, PnP) learns.

The compact model overfits one real 7-Scenes pair (image of frame 0 against the fragment fused from
frames 25-49) on the CPU until ``Registrar.register`` - image, K and cloud only, no depth - gives a
pose within the paper's 10 cm RMSE (RR) with an inlier ratio of at least the paper's 10 % (FMR), so a
lucky PnP on a handful of matches does not count. Seeded; stops as soon as it passes.
"""

from __future__ import annotations

import torch
from _model_pair import real_pair

from ca_i2p_core.config import get_config
from ca_i2p_core.metrics.registration import evaluate_pair
from ca_i2p_core.model import CAI2P
from ca_i2p_core.registrar import Registrar
from ca_i2p_core.training.items import training_item

MAX_STEPS = 300
CHECK_EVERY = 25
LEARNING_RATE = 1e-3  # overfitting one pair; training uses cfg.train.lr


def _registration(model, cfg, pair):
    res = Registrar(model, cfg).register(pair.image, pair.K, pair.points)
    metrics = evaluate_pair(res.pixels, res.points, res.transform if res.success else None, pair, cfg.metric)
    model.train()
    return res, metrics


def test_pipeline_overfits_one_real_pair(tmp_path_factory, sevenscenes_root):
    torch.manual_seed(0)
    cfg = get_config("compact")
    _, pair, sample = real_pair(tmp_path_factory, sevenscenes_root, cfg)
    item = training_item(sample, cfg)
    model = CAI2P(cfg)
    _, before = _registration(model, cfg, pair)
    assert not (before["RR"] and before["FMR"]), "an untrained model must not register already"
    optimizer = torch.optim.Adam(model.parameters(), lr=LEARNING_RATE)
    generator = torch.Generator().manual_seed(0)
    history = []
    for step in range(1, MAX_STEPS + 1):
        losses = model.loss(model(item["inputs"]), item["gt"], generator)
        optimizer.zero_grad()
        losses["total"].backward()
        optimizer.step()
        if step % CHECK_EVERY == 0:
            res, m = _registration(model, cfg, pair)
            history.append((step, round(losses["total"].item(), 3), res.num_inliers, round(m["IR"], 3), m["RMSE"]))
            if m["RR"] and m["FMR"]:
                break
    print("overfit history (step, loss, inliers, IR, RMSE):", history)
    step, loss, inliers, ir, rmse = history[-1]
    assert rmse is not None and rmse < cfg.metric.rr_rmse and ir >= cfg.metric.fmr_threshold, (
        f"did not overfit: {history}"
    )
    assert history[-1][1] < history[0][1] or len(history) == 1
