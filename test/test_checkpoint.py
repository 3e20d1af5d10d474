"""Checkpoints: round trip with config and metadata, fp16 storage, clear errors for bad files."""

from __future__ import annotations

import pytest
import torch

from ca_i2p_core.checkpoint import (
    DEFAULT_CHECKPOINT,
    CheckpointError,
    config_differences,
    load_checkpoint,
    load_into_model,
    save_checkpoint,
)
from ca_i2p_core.config import get_config


def _net(width=16):
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(3, width), torch.nn.GroupNorm(4, width), torch.nn.Linear(width, width))


def test_round_trip_keeps_weights_config_and_metadata(tmp_path):
    cfg = get_config("compact", "M1")
    net = _net()
    meta = {"data": {"pairs": 3, "scenes": ["redkitchen"]}, "metrics": {"val": {"RR": 0.5}}}
    save_checkpoint(tmp_path / "a.pt", net, cfg, meta)
    state, cfg2, meta2 = load_checkpoint(tmp_path / "a.pt")
    assert cfg2 == cfg and cfg2.caa.ice is False
    assert meta2["data"] == meta["data"] and meta2["metrics"] == meta["metrics"]
    assert meta2["storage_dtype"] == "float32"
    for k, v in net.state_dict().items():
        assert torch.equal(state[k], v)
    assert not list(tmp_path.glob(".*.tmp")), "atomic write left a temp file"


def test_half_storage_is_smaller_and_loads_as_float32(tmp_path):
    cfg = get_config("compact")
    net = _net(512)
    full = save_checkpoint(tmp_path / "full.pt", net, cfg)
    half = save_checkpoint(tmp_path / "half.pt", net, cfg, half=True)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    state, _, meta = load_checkpoint(half)
    assert meta["storage_dtype"] == "float16"
    for k, v in net.state_dict().items():
        assert state[k].dtype == torch.float32
        torch.testing.assert_close(state[k], v, atol=2e-3, rtol=1e-3)


def test_missing_truncated_and_foreign_files(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")
    good = save_checkpoint(tmp_path / "good.pt", _net(), get_config("compact"))
    data = good.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"model": _net().state_dict()}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a CA-I2P checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    torch.save(_net(), tmp_path / "pickled_module.pt")
    with pytest.raises(CheckpointError, match="safe .weights_only. load refuses"):
        load_checkpoint(tmp_path / "pickled_module.pt")


def test_default_path_error_names_the_recipe(tmp_path, monkeypatch):
    """A source tree without the shipped file (a clone without it, a broken install) says how to make it."""
    import ca_i2p_core.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "DEFAULT_CHECKPOINT", tmp_path / "ca_i2p_compact_m8.pt")
    with pytest.raises(CheckpointError, match="make train-compact"):
        checkpoint.load_checkpoint()


def test_mismatch_names_the_differences(tmp_path):
    a, b = get_config("compact"), get_config("paper")
    diffs = config_differences(a, b)
    assert any(d.startswith("image.base_width: 32 != 128") for d in diffs)
    net = _net()
    state = net.state_dict()
    with pytest.raises(CheckpointError, match="another architecture.*image.base_width"):
        load_into_model(net, state, a, b)
    with pytest.raises(CheckpointError, match="another shape"):
        load_into_model(_net(8), state, a, a)
    with pytest.raises(CheckpointError, match="missing"):
        load_into_model(_net(), {k: v for k, v in list(state.items())[1:]}, a, a)


def test_real_network_from_another_config_is_refused(tmp_path):
    from ca_i2p_core.model import CAI2P

    m1, m8 = get_config("compact", "M1"), get_config("compact", "M8")
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "m1.pt", CAI2P(m1), m1, half=True)
    state, cfg, _ = load_checkpoint(path)
    model = CAI2P(m8)
    with pytest.raises(CheckpointError, match=r"another architecture.*caa\.ice: False != True"):
        load_into_model(model, state, cfg, m8, source=str(path))
    with pytest.raises(CheckpointError, match="does not fit the model.*missing"):
        load_into_model(model, state, cfg)  # no config to compare: the weights tell
    same = CAI2P(m1)
    load_into_model(same, state, cfg, m1)
    assert all(torch.equal(same.state_dict()[k], v) for k, v in state.items())


MEDIUM_PAIRS = ("redkitchen/seq-01/000620/000675-025f", "redkitchen/seq-01/000600/000650-025f")


@pytest.fixture(scope="module")
def shipped():
    assert DEFAULT_CHECKPOINT.is_file(), f"the package ships {DEFAULT_CHECKPOINT}; it is missing"
    return DEFAULT_CHECKPOINT


def test_shipped_checkpoint_is_small_fp16_and_self_describing(shipped):
    assert shipped.stat().st_size <= 25 * 2**20
    _, cfg, meta = load_checkpoint()
    assert cfg.name == "compact" and (cfg.caa.ice, cfg.caa.pce, cfg.caa.cmcf, cfg.gos.enabled) == (True,) * 4
    assert meta["storage_dtype"] == "float16"
    assert "7-Scenes" in meta["data"]["train"]["attribution"] and meta["metrics"]["eval"]["mean"]["RR"] is not None
    assert (shipped.parent / "README.md").read_text().count("7-Scenes") >= 1


def test_shipped_checkpoint_registers_medium_overlap_validation_pairs(shipped, sevenscenes_root, tmp_path):
    from ca_i2p_core.data import load_pair
    from ca_i2p_core.data.build_pairs import BuildOptions, build
    from ca_i2p_core.metrics.registration import registration_rmse
    from ca_i2p_core.registrar import Registrar

    _, _, meta = load_checkpoint()
    (calibration,) = meta["data"]["train"]["calibration"]  # the colour model it was trained with
    records, _ = build(
        BuildOptions(
            dataset="7scenes",
            root=str(sevenscenes_root),
            out=str(tmp_path),
            scenes=["redkitchen"],
            frames=(600, 700),
            frames_per_fragment=25,
            image_stride=5,
            name="val",
            calibration=calibration,
        ),
        progress=False,
    )
    # The two lowest-overlap (0.64, 0.67) of the 12 medium validation pairs (overlap 0.6-0.8), all of which
    # the shipped checkpoint registers (RMSE 0.031 and 0.012 m when it was shipped; docs/results.md).
    medium = [r for r in records if r["pair_id"] in MEDIUM_PAIRS]
    assert len(medium) == 2 and all(0.6 <= r["overlap"] < 0.8 for r in medium)
    registrar = Registrar.from_checkpoint()
    for record in medium:
        pair = load_pair(tmp_path / "data", record)
        res = registrar.register(pair.image, pair.K, pair.points)
        assert res.success, f"{pair.pair_id} (overlap {pair.overlap:.2f}): {res.reason}"
        rmse = registration_rmse(pair.points, pair.cloud_to_image, res.transform)
        assert rmse < 0.10, f"{pair.pair_id} (overlap {pair.overlap:.2f}): RMSE {rmse:.3f} m"
