"""Microsoft 7-Scenes, raw release: ``<root>/<scene>/seq-XX/frame-NNNNNN.{color.png|color.jpg,depth.png,pose.txt}``.

Poses are camera-to-world of the depth camera, depth is millimetres with 65535 (raw release) or 0
for invalid. Colour and depth were never calibrated against each other; ``calibration`` picks how the
colour camera is modelled:

- ``none`` (default, what 2D3D-MATR did): one K (585, 320, 240) for both cameras, no offset;
- ``community``: colour K with focal 525 and depth points shifted -2.5 cm in x into the colour camera.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import DataConfig
from ca_i2p_core.data.frames import DataError, read_depth, read_pose_matrix
from ca_i2p_core.data.frames_layout import FrameFolder

SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
# Official split of the release (TrainSplit.txt / TestSplit.txt of each scene), sequence numbers.
SPLIT: dict[str, dict[str, tuple[int, ...]]] = {
    "chess": {"train": (1, 2, 4, 6), "test": (3, 5)},
    "fire": {"train": (1, 2), "test": (3, 4)},
    "heads": {"train": (2,), "test": (1,)},
    "office": {"train": (1, 3, 4, 5, 8, 10), "test": (2, 6, 7, 9)},
    "pumpkin": {"train": (2, 3, 6, 8), "test": (1, 7)},
    "redkitchen": {"train": (1, 2, 5, 7, 8, 11, 13), "test": (3, 4, 6, 12, 14)},
    "stairs": {"train": (2, 3, 5, 6), "test": (1, 4)},
}
CALIBRATIONS = ("none", "community")
SHAPE = (480, 640)


def split_sequences(scene: str, split: str) -> list[str]:
    """Sequence folder names of a scene's official split ('train', 'test' or 'all')."""
    if scene not in SPLIT:
        raise DataError(f"unknown 7-Scenes scene {scene!r}; expected one of {SCENES}")
    if split == "all":
        seqs: Sequence[int] = sorted(SPLIT[scene]["train"] + SPLIT[scene]["test"])
    elif split in ("train", "test"):
        seqs = SPLIT[scene][split]
    else:
        raise DataError(f"unknown 7-Scenes split {split!r}; expected 'train', 'test' or 'all'")
    return [f"seq-{s:02d}" for s in seqs]


def calibration_of(calibration: str, cfg: DataConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_color, K_depth, T_color_depth) of a calibration choice."""
    K_depth = geo.intrinsics(*cfg.sevenscenes_intrinsics)
    if calibration == "none":
        return K_depth.copy(), K_depth, np.eye(4)
    if calibration == "community":
        return (
            geo.intrinsics(*cfg.sevenscenes_community_intrinsics),
            K_depth,
            geo.make_pose(np.eye(3), cfg.sevenscenes_community_shift),
        )
    raise DataError(f"unknown 7-Scenes calibration {calibration!r}; expected one of {CALIBRATIONS}")


class SevenScenes(FrameFolder):
    """One sequence of one scene."""

    dataset = "7scenes"

    def __init__(
        self,
        root,
        scene: str = "redkitchen",
        sequence: str = "seq-01",
        calibration: str = "none",
        cfg: DataConfig | None = None,
    ):
        super().__init__(root, scene, sequence, cfg)
        self.calibration = calibration
        self.K, self.K_depth, self.depth_to_color = calibration_of(calibration, self.cfg)

    def depth_pose(self, index: int) -> np.ndarray:
        """T_world_depth as stored in the release."""
        return read_pose_matrix(self.path(index, "pose"))

    def pose(self, index: int) -> np.ndarray:
        """T_world_color."""
        return self.depth_pose(index) @ geo.invert(self.depth_to_color)

    def depth(self, index: int) -> np.ndarray:
        return read_depth(
            self.path(index, "depth"), self.cfg.sevenscenes_depth_scale, self.cfg.max_depth, (0, 65535), SHAPE
        )
