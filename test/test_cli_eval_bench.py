"""`ca-i2p eval` (table, metrics JSON + latency, figures) and `ca-i2p bench` (--json schema) on real frames."""
from __future__ import annotations

import json

import pytest
import torch
from _tiny_pairs import build_tiny_pairs

from ca_i2p_core.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from ca_i2p_core.cli import main as cli
from ca_i2p_core.config import get_config
from ca_i2p_core.figures import mmd
from ca_i2p_core.model import CAI2P

ISSUE_STAGES = ("image_backbone", "point_backbone", "transformer", "caa", "coarse_matching", "fine_matching", "pnp")


@pytest.fixture(scope="module")
def setup(sevenscenes_root, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalbench")
    cfg = get_config("compact")
    torch.manual_seed(0)
    return {"tmp": tmp, "pairs": build_tiny_pairs(sevenscenes_root, tmp / "pairs"),
            "ckpt": save_checkpoint(tmp / "untrained.pt", CAI2P(cfg), cfg)}


def test_eval_table_json_and_figures(setup, capsys):
    tmp, pairs = setup["tmp"], setup["pairs"]
    rc = cli(["eval", "--checkpoint", str(setup["ckpt"]), "--data-root", str(pairs / "data"), "--metadata",
              str(pairs / "metadata" / "val.pkl"), "--max-pairs", "2", "--json", str(tmp / "m.json"),
              "--figures", str(tmp / "fig"), "--export", str(tmp / "shipped.pt"), "--no-progress",
              "--set", "gos.readout=mutual_argmax", "--set", "pnp.iterations=2000"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "RR (%)" in printed and "redkitchen" in printed and "latency per registration" in printed
    report = json.loads((tmp / "m.json").read_text())
    assert report["pairs"] == 2 and set(report["mean"]) == {"IR", "FMR", "RR", "PIR", "RRE", "RTE"}
    assert report["per_scene"]["redkitchen"]["pairs"] == 2
    assert 0 <= report["mean"]["PIR"] <= 100          # scored from the registration's own patch pairs
    assert 0 < report["latency_s"]["median"] <= report["latency_s"]["p90"]
    overlays = sorted(p.name for p in (tmp / "fig").glob("*.png") if not p.name.startswith("tsne"))
    assert len(overlays) == 2 and all(n.startswith(("ok_", "fail_")) for n in overlays)
    assert len(list((tmp / "fig").glob("tsne_*.png"))) == 1 and report["mmd"] > 0
    # the export is the shipping form: fp16, weights only, the evaluation embedded
    state, cfg, meta = load_checkpoint(tmp / "shipped.pt")
    assert meta["storage_dtype"] == "float16" and "training_state" not in read_checkpoint(tmp / "shipped.pt")
    assert meta["metrics"]["eval"]["mean"] == report["mean"] and meta["metrics"]["eval"]["data"]["pairs"] == 2
    assert (tmp / "shipped.pt").stat().st_size < 0.6 * setup["ckpt"].stat().st_size
    assert report["overrides"] == ["gos.readout=mutual_argmax", "pnp.iterations=2000"]
    assert cfg.gos.readout == "mutual_argmax" and cfg.pnp.iterations == 2000      # shipped with the measured values


@pytest.mark.parametrize("item, message", [("gos.readout", "expected SECTION.KEY=VALUE"),
                                           ("image.base_width=8", "inference setting"),
                                           ("pnp.iterations=many", "pnp.iterations is a int"),
                                           ("gos.enabled=yes", "expected true or false")])
def test_eval_set_refuses_bad_overrides(setup, capsys, item, message):
    pairs = setup["pairs"]
    assert cli(["eval", "--checkpoint", str(setup["ckpt"]), "--data-root", str(pairs / "data"), "--metadata",
                str(pairs / "metadata" / "val.pkl"), "--set", item, "--no-progress"]) == 2
    assert message in capsys.readouterr().err


def test_mmd_separates_shifted_features():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(200, 16, generator=g), torch.randn(200, 16, generator=g)
    assert mmd(a.numpy(), b.numpy()) < 0.02 < mmd(a.numpy(), (b + 1.5).numpy())


def test_bench_json_schema(setup, capsys):
    out = setup["tmp"] / "bench.json"
    assert cli(["bench", "--checkpoint", str(setup["ckpt"]), "--points", "4000", "--runs", "1", "--warmup", "0",
                "--json", str(out)]) == 0
    assert "GOS / top-k total time" in capsys.readouterr().out
    d = json.loads(out.read_text())
    assert d["config"] == "compact" and d["points"] == 4000 and d["image_size"] == [640, 480]
    assert d["peak_memory_mb"] > 0
    for variant in ("gos", "topk"):
        run = d["runs"][variant]
        assert run["total_s"] > 0 and set(ISSUE_STAGES) <= set(run["stages"])
        assert sum(run["stages"][s] for s in ISSUE_STAGES) <= run["total_s"] * 1.01
