"""Shared test helpers: where the real data lives (``CA_I2P_SHARED``, default ``../shared``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CA_I2P_SHARED", REPO.parent / "shared"))
SEVENSCENES_ROOT = SHARED / "data" / "7scenes"
RGBDV2_ROOT = SHARED / "data" / "rgbd-scenes-v2"
FRAMES_ROOT = SHARED / "data"  # frames layout: hololens/, bundlefusion-apt0/


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.fail(f"real data missing at {path}; set CA_I2P_SHARED to the folder holding data/")
    return path


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _require(SHARED)


@pytest.fixture(scope="session")
def sevenscenes_root() -> Path:
    return _require(SEVENSCENES_ROOT)


@pytest.fixture(scope="session")
def rgbdv2_root() -> Path:
    return _require(RGBDV2_ROOT)


@pytest.fixture(scope="session")
def frames_root() -> Path:
    _require(FRAMES_ROOT / "hololens" / "camera-intrinsics.txt")
    return _require(FRAMES_ROOT / "bundlefusion-apt0" / "camera-intrinsics.txt").parents[1]


@pytest.fixture(scope="session")
def built_pairs(tmp_path_factory, sevenscenes_root):
    """A small real build: redkitchen frames 0-99, fragments of 25 frames, an image every 25."""
    from ca_i2p_core.data.build_pairs import BuildOptions, build

    out = tmp_path_factory.mktemp("pairs")
    opts = BuildOptions(
        dataset="7scenes",
        root=str(sevenscenes_root),
        out=str(out),
        scenes=["redkitchen"],
        frames=(0, 100),
        frames_per_fragment=25,
        image_stride=25,
        name="slice",
    )
    records, summary = build(opts, progress=False)
    return out, records, summary
