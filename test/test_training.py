"""The trainer on real 7-Scenes pairs: checkpoints, CSV logs, validation / best.pt, resume (after a clean
stop and after SIGINT), curves, and DDP with two CPU processes (gloo) through torchrun."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from _tiny_pairs import build_tiny_pairs

from ca_i2p.cli import main as cli
from ca_i2p_core.checkpoint import load_checkpoint, read_checkpoint
from ca_i2p_core.training.log import CsvLog
from ca_i2p_core.training.trainer import EpochSampler

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def pairs(sevenscenes_root, tmp_path_factory):
    return build_tiny_pairs(sevenscenes_root, tmp_path_factory.mktemp("pairs"))


def _train_args(pairs, out, *extra):
    return [
        "train",
        "--config",
        "compact",
        "--ablation",
        "M8",
        "--data-root",
        str(pairs / "data"),
        "--metadata",
        str(pairs / "metadata" / "train.pkl"),
        "--val-metadata",
        str(pairs / "metadata" / "val.pkl"),
        "--out",
        str(out),
        "--val-pairs",
        "1",
        "--num-workers",
        "0",
        "--no-progress",
        "--threads",
        "1",
        *extra,
    ]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_epoch_sampler_splits_ranks_and_skips_seen_items():
    full = EpochSampler(10, seed=3, epoch=0).indices
    assert sorted(full) == list(range(10))
    assert EpochSampler(10, seed=3, epoch=1).indices != full  # a new order every epoch
    assert EpochSampler(10, seed=3, epoch=0, skip=4).indices == full[4:]
    r0, r1 = (EpochSampler(10, 3, 0, rank=r, world_size=2).indices for r in (0, 1))
    assert len(r0) == len(r1) == 5 and sorted(r0 + r1) == list(range(10))
    odd = [EpochSampler(7, 3, 0, rank=r, world_size=2).indices for r in (0, 1)]
    assert len(odd[0]) == len(odd[1]) == 4 and set(odd[0] + odd[1]) == set(range(7))  # padded


def test_epoch_sampler_balances_scenes():
    groups = ["big"] * 90 + ["small"] * 10
    order = EpochSampler(100, seed=1, epoch=0, groups=groups).indices
    small = sum(groups[i] == "small" for i in order)
    assert len(order) == 100 and 35 <= small <= 65  # uniform draws would give ~10
    assert EpochSampler(100, seed=1, epoch=0, groups=groups).indices == order  # seeded
    assert EpochSampler(100, seed=1, epoch=0, groups=groups, skip=7).indices == order[7:]
    assert sorted(EpochSampler(10, 3, 0, groups=["one"] * 10).indices) == list(range(10))  # one scene: a permutation


def test_cross_scene_validation_picks_best_and_refuses_a_training_scene(pairs, tmp_path, capsys):
    out = tmp_path / "cross"
    val = str(pairs / "metadata" / "val.pkl")
    assert cli(_train_args(pairs, out, "--max-steps", "1", "--cross-val-metadata", val)) == 2
    assert "also in the training pairs" in capsys.readouterr().err  # same scene: not cross-scene
    other = tmp_path / "other.pkl"
    from ca_i2p_core.data import read_metadata, write_metadata

    write_metadata(other, [{**r, "scene_name": "elsewhere"} for r in read_metadata(val)])
    elsewhere = pairs / "data" / "elsewhere"
    if not elsewhere.exists():
        elsewhere.symlink_to(pairs / "data" / "redkitchen")
    assert cli(_train_args(pairs, out, "--max-steps", "1", "--val-every", "1", "--cross-val-metadata", str(other))) == 0
    rows = _rows(out / "val_log.csv")
    assert [r["set"] for r in rows] == ["in_scene", "cross_scene"]
    meta = read_checkpoint(out / "best.pt")["metadata"]
    assert meta["metrics"]["selected_by"] == "cross_scene" and set(meta["metrics"]["val"]) == {
        "in_scene",
        "cross_scene",
    }
    assert meta["data"]["cross_scene"]["scenes"] == ["elsewhere"]
    train = str(pairs / "metadata" / "train.pkl")  # several metadata files are concatenated
    assert cli(_train_args(pairs, tmp_path / "two", "--max-steps", "0", "--metadata", train, train)) == 0
    assert read_checkpoint(tmp_path / "two" / "last.pt")["metadata"]["data"]["train"]["pairs"] == 8


def test_csv_log_drops_rows_after_the_resumed_step(tmp_path):
    log = CsvLog(tmp_path / "log.csv", ["step", "loss"])
    for step in range(1, 6):
        log.write({"step": step, "loss": 1.0 / step})
    CsvLog(tmp_path / "log.csv", ["step", "loss"], resume_step=3).write({"step": 4, "loss": 9.0})
    assert [(r["step"], r["loss"]) for r in _rows(tmp_path / "log.csv")] == [
        ("1", "1"),
        ("2", "0.5"),
        ("3", "0.333333"),
        ("4", "9"),
    ]


def test_train_validate_resume_to_epoch_end(pairs, tmp_path):
    out = tmp_path / "run"
    assert (
        cli(_train_args(pairs, out, "--epochs", "1", "--max-steps", "2", "--val-every", "2", "--save-every", "1")) == 0
    )
    last = read_checkpoint(out / "last.pt")
    assert last["training_state"]["step"] == 2 and last["training_state"]["step_in_epoch"] == 2
    assert (out / "best.pt").is_file() and (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    val = _rows(out / "val_log.csv")
    assert [r["step"] for r in val] == ["2"] and val[0]["pairs"] == "1" and val[0]["RR"] != ""
    assert val[0]["set"] == "in_scene"
    weights_at_2 = last["state_dict"]

    # resume: 4 training pairs = 4 steps an epoch, so it runs steps 3 and 4, then closes the epoch
    assert cli(_train_args(pairs, out, "--resume", "--epochs", "1")) == 0
    assert [r["step"] for r in _rows(out / "train_log.csv")] == ["1", "2", "3", "4"]
    assert {r["scene"] for r in _rows(out / "train_log.csv")} == {"redkitchen"}  # per-scene loss curves read it
    state = read_checkpoint(out / "last.pt")
    ts = state["training_state"]
    assert (ts["step"], ts["epoch"], ts["step_in_epoch"]) == (4, 1, 0)
    adam_steps = {float(s["step"]) for s in ts["optimizer"]["state"].values()}
    assert adam_steps == {4.0}, "Adam moments were not carried over the resume"
    assert ts["scheduler"]["last_epoch"] == 1
    assert state["config"].caa.ice and state["config"].gos.enabled
    moved = [k for k, v in weights_at_2.items() if v.is_floating_point() and not torch.equal(v, state["state_dict"][k])]
    assert moved, "steps 3-4 did not change the weights"

    weights, cfg, meta = load_checkpoint(out / "epoch_001.pt")
    assert meta["training"]["ablation"] == "M8" and meta["training"]["step"] == 4
    assert meta["data"]["train"]["pairs"] == 4 and meta["data"]["train"]["image_frames"] == [0, 30]
    assert meta["data"]["in_scene"]["image_frames"][0] >= 600 and "7-Scenes" in meta["data"]["train"]["attribution"]
    assert meta["metrics"]["val_step"] == 4 and set(meta["metrics"]["val"]["in_scene"]) >= {"RR", "IR", "FMR"}
    assert meta["metrics"]["selected_by"] == "in_scene"


def test_sigint_saves_last_checkpoint_and_resume_continues(pairs, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ca_i2p", *_train_args(pairs, out, "--epochs", "50", "--save-every", "1000")],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    log, deadline = out / "train_log.csv", time.time() + 120
    while not (log.is_file() and _rows(log)):  # interrupt once the first step is logged
        assert proc.poll() is None and time.time() < deadline, proc.communicate()[1][-2000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "continue with --resume" in err
    step = read_checkpoint(out / "last.pt")["training_state"]["step"]
    assert step >= 1
    assert cli(_train_args(pairs, out, "--resume", "--max-steps", str(step + 1))) == 0
    assert [int(r["step"]) for r in _rows(out / "train_log.csv")] == list(range(1, step + 2))


def test_init_starts_from_another_runs_weights_at_step_0(pairs, tmp_path, capsys):
    first, tuned = tmp_path / "first", tmp_path / "tuned"
    assert cli(_train_args(pairs, first, "--max-steps", "1")) == 0
    assert cli(_train_args(pairs, tuned, "--init", str(first / "last.pt"), "--max-steps", "0")) == 0
    a, b = read_checkpoint(first / "last.pt"), read_checkpoint(tuned / "last.pt")
    assert b["training_state"]["step"] == 0 and not b["training_state"]["optimizer"]["state"]  # fresh Adam
    assert all(torch.equal(b["state_dict"][k], v) for k, v in a["state_dict"].items())
    assert b["metadata"]["training"]["options"]["init"] == str(first / "last.pt")
    assert b["metadata"]["training"]["init"]["training"]["step"] == 1  # provenance of the start
    assert cli(_train_args(pairs, tuned, "--resume", "--max-steps", "0")) == 0
    assert read_checkpoint(tuned / "last.pt")["metadata"]["training"]["init"]["path"] == str(first / "last.pt")
    m1 = [a for a in _train_args(pairs, tmp_path / "m1", "--init", str(first / "last.pt")) if a != "M8"]
    m1.insert(m1.index("--ablation") + 1, "M1")
    assert cli(m1) == 2
    assert "another architecture" in capsys.readouterr().err
    # --init-drop-modules: the M1 takes every weight of the M8 but its ICE / PCE / CMCF modules
    assert (
        cli(
            [
                *m1[:-2],
                "--out",
                str(tmp_path / "m1b"),
                "--init",
                str(first / "last.pt"),
                "--init-drop-modules",
                "--max-steps",
                "0",
            ]
        )
        == 0
    )
    c = read_checkpoint(tmp_path / "m1b" / "last.pt")
    assert not c["config"].caa.ice and not any(k.startswith(("ice", "pce", "cmcf")) for k in c["state_dict"])
    assert all(torch.equal(v, a["state_dict"][k]) for k, v in c["state_dict"].items())
    assert c["metadata"]["training"]["init"]["dropped_modules"] == ["ice", "pce", "cmcf"]


def test_ddp_two_cpu_processes_gloo(pairs, tmp_path):
    out = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "ca_i2p",
        *_train_args(pairs, out, "--max-steps", "2"),
    ]
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    state = read_checkpoint(out / "last.pt")
    assert state["training_state"]["step"] == 2 and state["training_state"]["world_size"] == 2
    assert len(state["training_state"]["rng"]) == 2
    assert state["metadata"]["training"]["world_size"] == 2
    # 4 pairs over 2 ranks = 2 steps an epoch: the epoch closed, so epoch_001.pt exists
    assert (out / "epoch_001.pt").is_file()
    assert [r["step"] for r in _rows(out / "train_log.csv")] == ["1", "2"]


def test_bad_inputs_exit_2_with_reason(pairs, tmp_path, capsys):
    assert cli(_train_args(pairs, tmp_path / "a", "--metadata", str(tmp_path / "none.pkl"))) == 2
    assert "none.pkl" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "last.pt").write_bytes(b"PK\x03\x04 cut short")
    assert cli(_train_args(pairs, tmp_path / "b", "--resume")) == 2
    assert "truncated or corrupt" in capsys.readouterr().err
