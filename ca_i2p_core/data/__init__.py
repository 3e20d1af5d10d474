"""Datasets: raw 7-Scenes, RGB-D Scenes V2 and plain frames-layout loaders, the 2D3D-MATR pair layout, ground truth,
Dataset."""

from ca_i2p_core.data.frames import DataError, RGBDFrame
from ca_i2p_core.data.frames_layout import FramesSequence
from ca_i2p_core.data.pairs import Pair, load_pair, read_metadata, write_metadata
from ca_i2p_core.data.rgbdv2 import RGBDScenesV2
from ca_i2p_core.data.sevenscenes import SevenScenes

__all__ = [
    "DataError",
    "RGBDFrame",
    "Pair",
    "load_pair",
    "read_metadata",
    "write_metadata",
    "RGBDScenesV2",
    "SevenScenes",
    "FramesSequence",
]
