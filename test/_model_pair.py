"""One real 7-Scenes pair for the model tests: image of frame 0 against the fragment fused from
frames 25-49 (overlap ~0.93), built once per pytest run with the data layer's build-pairs."""

from __future__ import annotations

from pathlib import Path

from _tiny_pairs import build_tiny_pairs

from ca_i2p_core.data.dataset import PairDataset
from ca_i2p_core.data.pairs import load_pair, read_metadata

PAIR_ID = "redkitchen/seq-01/000000/000025-025f"
_built: dict = {}


def tiny_root(tmp_path_factory, sevenscenes_root: Path) -> Path:
    if "root" not in _built:
        _built["root"] = build_tiny_pairs(sevenscenes_root, tmp_path_factory.mktemp("model_pairs"))
    return _built["root"]


def real_pair(tmp_path_factory, sevenscenes_root: Path, cfg):
    """(record, Pair, PairDataset sample without augmentation) of PAIR_ID."""
    root = tiny_root(tmp_path_factory, sevenscenes_root)
    records = [r for r in read_metadata(root / "metadata" / "train.pkl") if r["pair_id"] == PAIR_ID]
    assert records, f"build-pairs did not produce {PAIR_ID}"
    sample = PairDataset(root / "data", records, cfg, train=False)[0]
    return records[0], load_pair(root / "data", records[0]), sample
