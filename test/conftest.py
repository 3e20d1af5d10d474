"""Shared test helpers: where the real data lives (``CA_I2P_SHARED``, default ``../shared``)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CA_I2P_SHARED", REPO.parent / "shared"))
SEVENSCENES_ROOT = SHARED / "data" / "7scenes"
RGBDV2_ROOT = SHARED / "data" / "rgbd-scenes-v2"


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
