"""A handful of real 7-Scenes pairs built with build-pairs into a temporary folder (about a second)."""

from __future__ import annotations

from pathlib import Path

from ca_i2p_core.data.build_pairs import BuildOptions, build


def build_tiny_pairs(sevenscenes_root: Path, out: Path) -> Path:
    """train.pkl: images 0, 30 against fragments of frames 0-24 / 25-49; val.pkl: images of frames 600-649."""
    common = dict(
        dataset="7scenes", root=str(sevenscenes_root), out=str(out), scenes=["redkitchen"], frames_per_fragment=25
    )
    build(BuildOptions(**common, frames=(0, 50), image_stride=30, name="train"), progress=False)
    build(BuildOptions(**common, frames=(600, 650), image_stride=40, name="val"), progress=False)
    return out
