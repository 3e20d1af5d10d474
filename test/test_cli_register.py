"""`ca-i2p register` on a real 7-Scenes pair: .npy / .ply / .pcd clouds, JSON output, clear input errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from _tiny_pairs import build_tiny_pairs

from ca_i2p.cli import main as cli
from ca_i2p_core.checkpoint import save_checkpoint
from ca_i2p_core.config import get_config
from ca_i2p_core.data import load_pair, read_metadata
from ca_i2p_core.model import CAI2P
from ca_i2p_core.registrar import STAGES


@pytest.fixture(scope="module")
def case(sevenscenes_root, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("register")
    pairs = build_tiny_pairs(sevenscenes_root, tmp / "pairs")
    record = read_metadata(pairs / "metadata" / "val.pkl")[1]
    pair = load_pair(pairs / "data", record)
    cfg = get_config("compact")
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp / "untrained.pt", CAI2P(cfg), cfg)  # real network, untrained weights
    np.savetxt(tmp / "K.txt", pair.K)
    np.save(tmp / "cloud.npy", pair.points)
    ply = tmp / "cloud.ply"
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pair.points)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    ply.write_bytes(header.encode() + pair.points.astype("<f4").tobytes())
    image = pairs / "data" / record["image_file"]
    return {"tmp": tmp, "ckpt": ckpt, "image": image, "K": tmp / "K.txt", "npy": tmp / "cloud.npy", "ply": ply}


def _args(case, cloud, *extra):
    return [
        "register",
        "--checkpoint",
        str(case["ckpt"]),
        "--image",
        str(case["image"]),
        "--intrinsics",
        str(case["K"]),
        "--cloud",
        str(cloud),
        *extra,
    ]


def test_register_writes_pose_and_quality(case, capsys):
    out = case["tmp"] / "res.json"
    rc = cli(_args(case, case["ply"], "--json", str(out)))
    printed = capsys.readouterr().out
    d = json.loads(out.read_text())
    assert rc == (0 if d["success"] else 1)
    assert np.asarray(d["transform"]).shape == (4, 4)
    assert d["num_correspondences"] >= d["num_inliers"] >= 0
    for stage in STAGES:
        assert d["timings_s"][stage] >= 0.0
    assert ("T_cam_cloud" in printed) == d["success"] and "timings (s)" in printed
    # the same cloud as .npy gives the same registration (deterministic subsampling and matching)
    out2 = case["tmp"] / "res_npy.json"
    cli(_args(case, case["npy"], "--json", str(out2)))
    assert json.loads(out2.read_text())["num_correspondences"] == d["num_correspondences"]


def test_register_bad_inputs_exit_2_with_reason(case, capsys):
    assert cli(_args(case, case["tmp"] / "missing.pcd")) == 2
    assert "missing.pcd does not exist" in capsys.readouterr().err
    bad_k = case["tmp"] / "K_bad.txt"
    bad_k.write_text("1 2 3\n4 5 6\n")
    assert (
        cli(
            [
                "register",
                "--checkpoint",
                str(case["ckpt"]),
                "--image",
                str(case["image"]),
                "--intrinsics",
                str(bad_k),
                "--cloud",
                str(case["npy"]),
            ]
        )
        == 2
    )
    assert "K_bad.txt" in capsys.readouterr().err
    cut = case["tmp"] / "cut.pt"
    cut.write_bytes(case["ckpt"].read_bytes()[:1000])
    assert (
        cli(
            [
                "register",
                "--checkpoint",
                str(cut),
                "--image",
                str(case["image"]),
                "--intrinsics",
                str(case["K"]),
                "--cloud",
                str(case["npy"]),
            ]
        )
        == 2
    )
    assert "truncated or corrupt" in capsys.readouterr().err
