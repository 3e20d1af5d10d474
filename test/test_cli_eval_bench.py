"""`ca-i2p eval` (table, metrics JSON + latency, figures) and `ca-i2p bench` (--json schema) on real frames."""

from __future__ import annotations

import json

import pytest
import torch
from _tiny_pairs import build_tiny_pairs

from ca_i2p.cli import main as cli
from ca_i2p_core.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from ca_i2p_core.config import get_config
from ca_i2p_core.figures import mmd
from ca_i2p_core.model import CAI2P
from ca_i2p_core.registrar import STAGES

MODEL_STAGES = STAGES[1:-1]  # the model's and PnP's stages (prepare and total are not per-stage rows)


@pytest.fixture(scope="module")
def setup(sevenscenes_root, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalbench")
    cfg = get_config("compact")
    torch.manual_seed(0)
    return {
        "tmp": tmp,
        "pairs": build_tiny_pairs(sevenscenes_root, tmp / "pairs"),
        "ckpt": save_checkpoint(tmp / "untrained.pt", CAI2P(cfg), cfg),
    }


def test_eval_table_json_and_figures(setup, capsys):
    tmp, pairs = setup["tmp"], setup["pairs"]
    rc = cli(
        [
            "eval",
            "--checkpoint",
            str(setup["ckpt"]),
            "--data-root",
            str(pairs / "data"),
            "--metadata",
            str(pairs / "metadata" / "val.pkl"),
            "--max-pairs",
            "2",
            "--json",
            str(tmp / "m.json"),
            "--figures",
            str(tmp / "fig"),
            "--export",
            str(tmp / "shipped.pt"),
            "--no-progress",
            "--set",
            "gos.readout=mutual_argmax",
            "--set",
            "pnp.usac_max_iterations=2000",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "RR (%)" in printed and "redkitchen" in printed and "latency per registration" in printed
    report = json.loads((tmp / "m.json").read_text())
    assert report["pairs"] == 2 and set(report["mean"]) == {"IR", "FMR", "RR", "PIR", "RRE", "RTE"}
    assert report["per_scene"]["redkitchen"]["pairs"] == 2
    assert 0 <= report["mean"]["PIR"] <= 100  # scored from the registration's own patch pairs
    assert 0 < report["latency_s"]["median"] <= report["latency_s"]["p90"]
    overlays = sorted(p.name for p in (tmp / "fig").glob("*.png") if not p.name.startswith("tsne"))
    assert len(overlays) == 2 and all(n.startswith(("ok_", "fail_")) for n in overlays)
    assert len(list((tmp / "fig").glob("tsne_*.png"))) == 1 and report["mmd"] > 0
    # the export is the shipping form: fp16, weights only, the evaluation embedded
    state, cfg, meta = load_checkpoint(tmp / "shipped.pt")
    assert meta["storage_dtype"] == "float16" and "training_state" not in read_checkpoint(tmp / "shipped.pt")
    assert meta["metrics"]["eval"]["mean"] == report["mean"] and meta["metrics"]["eval"]["data"]["pairs"] == 2
    assert (tmp / "shipped.pt").stat().st_size < 0.6 * setup["ckpt"].stat().st_size
    assert report["overrides"] == ["gos.readout=mutual_argmax", "pnp.usac_max_iterations=2000"]
    # shipped with the values it was measured with
    assert cfg.gos.readout == "mutual_argmax" and cfg.pnp.usac_max_iterations == 2000


@pytest.mark.parametrize(
    "item, message",
    [
        ("gos.readout", "expected SECTION.KEY=VALUE"),
        ("image.base_width=8", "a key of matching, gos, pnp, metric"),
        ("pnp.usac_max_iterations=many", "pnp.usac_max_iterations is a int"),
        ("gos.enabled=yes", "expected true or false"),
    ],
)
def test_eval_set_refuses_bad_overrides(setup, capsys, item, message):
    pairs = setup["pairs"]
    assert (
        cli(
            [
                "eval",
                "--checkpoint",
                str(setup["ckpt"]),
                "--data-root",
                str(pairs / "data"),
                "--metadata",
                str(pairs / "metadata" / "val.pkl"),
                "--set",
                item,
                "--no-progress",
            ]
        )
        == 2
    )
    assert message in capsys.readouterr().err


def test_mmd_separates_shifted_features():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(200, 16, generator=g), torch.randn(200, 16, generator=g)
    assert mmd(a.numpy(), b.numpy()) < 0.02 < mmd(a.numpy(), (b + 1.5).numpy())


def test_bench_pairs_json_schema(setup, capsys):
    """--pairs: per-stage median / p90 over real pairs, their RR, GOS vs top-k and two solvers in one run."""
    out, pairs = setup["tmp"] / "bench.json", setup["pairs"]
    assert (
        cli(
            [
                "bench",
                "--checkpoint",
                str(setup["ckpt"]),
                "--pairs",
                str(pairs / "metadata" / "val.pkl"),
                "--data-root",
                str(pairs / "data"),
                "--max-pairs",
                "2",
                "--solver",
                "usac",
                "usac_magsac",
                "--set",
                "pnp.usac_max_iterations=2000",
                "--runs",
                "1",
                "--warmup",
                "0",
                "--no-progress",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "GOS / top-k end-to-end median" in printed and "no reliable pose" in printed and "RR (%)" in printed
    d = json.loads(out.read_text())
    assert d["config"] == "compact" and d["weights"] == str(setup["ckpt"]) and d["pairs"] == 2
    assert d["pairs_per_scene"] == {"redkitchen": 2} and d["image_sizes"] == [[640, 480]] and d["peak_memory_mb"] > 0
    assert set(d["runs"]) == {"gos/usac", "topk/usac", "gos/usac_magsac", "topk/usac_magsac"}
    assert set(d["gos_topk_ratio"]) == {"usac", "usac_magsac"} and all(x > 0 for x in d["gos_topk_ratio"].values())
    for name, run in d["runs"].items():
        assert run["solver"] == name.split("/")[1] and run["gos"] == name.startswith("gos/")
        assert 0 < run["total_s"]["median"] <= run["total_s"]["p90"]
        assert set(MODEL_STAGES) <= set(run["stages"])
        assert all(0 <= s["median"] <= s["p90"] for s in run["stages"].values())
        assert 0 <= run["RR"] <= 100 and set(run["RR_per_scene"]) == {"redkitchen"}
        assert len(run["per_pair"]) == 2 and run["registered"] == sum(p["success"] for p in run["per_pair"])
        for p in run["per_pair"]:
            assert 0 <= p["pnp_s"] <= p["total_s"] and p["success"] == (p["reason"] == "")
            assert p["RR"] is False or p["RMSE"] < 0.1
    # random weights: no solver returns a pose, each says why there is none
    assert all(run["registered"] == 0 < run["no_reliable_pose"] for run in d["runs"].values())


def test_bench_defaults_to_the_shipped_pairs_and_labels_random_weights(capsys, tmp_path):
    out = tmp_path / "bench.json"
    assert (
        cli(["bench", "--random-init", "--max-pairs", "1", "--warmup", "0", "--no-progress", "--json", str(out)]) == 0
    )
    assert "random init (UNTRAINED compact)" in capsys.readouterr().out
    d = json.loads(out.read_text())
    assert d["weights"].startswith("random init") and d["pairs"] == 3 and len(d["pairs_per_scene"]) == 3
    assert set(d["runs"]) == {"gos/usac", "topk/usac"}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--pairs", "x.pkl"], "--pairs needs --data-root"),
        (["--random-init", "--checkpoint", "x.pt"], "exclude each other"),
        (["--random-init", "--max-pairs", "1", "--solver", "ransac"], "pnp.solver must be one of"),
    ],
)
def test_bench_refuses_bad_arguments(capsys, argv, message):
    assert cli(["bench", *argv]) == 2
    assert message in capsys.readouterr().err
