"""University of Washington RGB-D Scenes Dataset v2: ``<root>/imgs/scene_XX/NNNNN-{color,depth}.png``
and ``<root>/pc/XX.pose`` (one line per frame, ``qw qx qy qz tx ty tz``, camera-to-world, metres).

Depth is registered to colour in the release, so one K serves both; depth scale and intrinsics are
parameters (defaults in ``DataConfig``: 0.1 mm units, f = 525 at (320, 240)).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import DataConfig
from ca_i2p_core.data.frames import DataError, RGBDFrame, check_pose, read_color, read_depth, require_file

SPLIT = {"train": tuple(range(1, 9)), "val": (9, 10), "test": (11, 12, 13, 14)}
FRAME_RE = re.compile(r"^(\d{5})-color\.png$")
SHAPE = (480, 640)


def split_scenes(split: str) -> list[int]:
    if split == "all":
        return sorted(s for scenes in SPLIT.values() for s in scenes)
    if split not in SPLIT:
        raise DataError(f"unknown RGB-D Scenes V2 split {split!r}; expected one of {sorted(SPLIT)} or 'all'")
    return list(SPLIT[split])


def scene_number(scene) -> int:
    """'scene_01', '01' or 1 -> 1."""
    m = re.fullmatch(r"(?:scene_)?(\d+)", str(scene))
    if not m:
        raise DataError(f"RGB-D Scenes V2 scene {scene!r}: expected 'scene_XX' or a number")
    return int(m.group(1))


def read_pose_file(path: Path) -> np.ndarray:
    """``XX.pose`` -> (N, 4, 4) T_world_cam, line i = frame i."""
    path = require_file(path, "RGB-D Scenes V2 pose file")
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise DataError(f"{path}: not a table of numbers ({err})") from None
    if rows.shape[1] != 7 or len(rows) == 0:
        raise DataError(f"{path}: has {rows.shape[1]} columns, expected 7 (qw qx qy qz tx ty tz)")
    poses = np.empty((len(rows), 4, 4))
    for i, r in enumerate(rows):
        try:
            poses[i] = geo.make_pose(geo.quat_to_matrix(r[:4]), r[4:])
        except geo.GeometryError as err:
            raise DataError(f"{path}: line {i + 1}: {err}") from None
    return poses


class RGBDScenesV2:
    """One scene of the UW release."""

    dataset = "rgbdv2"

    def __init__(
        self,
        root,
        scene=1,
        cfg: DataConfig | None = None,
        depth_scale: float | None = None,
        K: np.ndarray | None = None,
    ):
        self.cfg = cfg or DataConfig()
        self.root = Path(root)
        self.number = scene_number(scene)
        self.scene = f"scene_{self.number:02d}"
        self.depth_scale = self.cfg.rgbdv2_depth_scale if depth_scale is None else float(depth_scale)
        self.K = geo.validate_intrinsics(geo.intrinsics(*self.cfg.rgbdv2_intrinsics) if K is None else K)
        self.folder = self.root / "imgs" / self.scene
        if not self.folder.is_dir():
            raise DataError(f"{self.folder}: RGB-D Scenes V2 scene folder not found (expected <root>/imgs/scene_XX)")
        self.indices = sorted(int(m.group(1)) for p in self.folder.iterdir() if (m := FRAME_RE.match(p.name)))
        if not self.indices:
            raise DataError(f"{self.folder}: no frames (expected NNNNN-color.png and NNNNN-depth.png)")
        self.pose_path = self.root / "pc" / f"{self.number:02d}.pose"
        self.poses = read_pose_file(self.pose_path)
        if self.indices[-1] >= len(self.poses):
            raise DataError(
                f"{self.pose_path}: has {len(self.poses)} poses but frame {self.indices[-1]} exists "
                f"in {self.folder}; expected one line per frame"
            )

    def __len__(self) -> int:
        return len(self.indices)

    def path(self, index: int, kind: str) -> Path:
        return self.folder / f"{index:05d}-{kind}.png"

    def pose(self, index: int) -> np.ndarray:
        if not 0 <= index < len(self.poses):
            raise DataError(f"{self.pose_path}: no pose for frame {index} (file has {len(self.poses)} lines)")
        return check_pose(self.poses[index], self.pose_path)

    def depth(self, index: int) -> np.ndarray:
        return read_depth(self.path(index, "depth"), self.depth_scale, self.cfg.max_depth, (0,), SHAPE)

    def frame(self, index: int, color: bool = True) -> RGBDFrame:
        img = read_color(self.path(index, "color"), SHAPE) if color else np.zeros(SHAPE + (3,), np.uint8)
        return RGBDFrame(
            color=img,
            depth=self.depth(index),
            pose=self.pose(index),
            K=self.K,
            K_depth=self.K,
            dataset=self.dataset,
            scene=self.scene,
            sequence="",
            index=index,
            color_path=str(self.path(index, "color")),
            depth_path=str(self.path(index, "depth")),
            calibration="registered",
        )
