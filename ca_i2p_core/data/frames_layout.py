"""The plain "frames" layout: one folder a scene, RGB-D frames already registered to the colour camera::

    <root>/<scene>/camera-intrinsics.txt               3x3 K of the colour camera
    <root>/<scene>/<seq>/frame-NNNNNN.color.{jpg,png}  colour
    <root>/<scene>/<seq>/frame-NNNNNN.depth.png        uint16, ``depth_scale`` units a metre (1000: mm),
                                                       0 = invalid, same pixel grid and K as the colour
    <root>/<scene>/<seq>/frame-NNNNNN.pose.txt         4x4 T_world_cam of the colour camera, metres

Frame numbers keep their source's numbering and may have gaps. 7-Scenes uses the same file names
(``sevenscenes.py`` builds on ``FrameFolder``) but its depth is not registered to its colour.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ca_i2p_core.config import DataConfig
from ca_i2p_core.data.frames import DataError, RGBDFrame, read_color, read_depth, read_intrinsics_txt, read_pose_matrix

FRAME_RE = re.compile(r"^frame-(\d{6})\.pose\.txt$")
INTRINSICS_FILE = "camera-intrinsics.txt"


class FrameFolder:
    """The frame files of one ``<scene>/<seq>`` folder; subclasses say what the camera model is (``K``,
    ``K_depth``, ``depth_to_color``, ``calibration``) and how ``pose`` and ``depth`` are read."""

    dataset = "frames"
    K: np.ndarray
    K_depth: np.ndarray
    depth_to_color: np.ndarray
    calibration: str

    def __init__(self, root, scene: str, sequence: str, cfg: DataConfig | None = None):
        self.cfg = cfg or DataConfig()
        self.root, self.scene, self.sequence = Path(root), scene, sequence
        self.folder = self.root / scene / sequence
        if not self.folder.is_dir():
            raise DataError(f"{self.folder}: sequence folder not found (expected <root>/<scene>/<seq>)")
        self.indices = sorted(int(m.group(1)) for p in self.folder.iterdir() if (m := FRAME_RE.match(p.name)))
        if not self.indices:
            raise DataError(
                f"{self.folder}: no frames (expected frame-NNNNNN.pose.txt, .depth.png, .color.png or .color.jpg)"
            )

    def __len__(self) -> int:
        return len(self.indices)

    def path(self, index: int, kind: str) -> Path:
        """kind: 'color', 'depth' or 'pose'; colour may be PNG or JPEG."""
        stem = self.folder / f"frame-{index:06d}"
        if kind == "color":
            png = Path(f"{stem}.color.png")
            return png if png.is_file() else Path(f"{stem}.color.jpg")
        return Path(f"{stem}.depth.png") if kind == "depth" else Path(f"{stem}.pose.txt")

    def pose(self, index: int) -> np.ndarray:
        raise NotImplementedError

    def depth(self, index: int) -> np.ndarray:
        raise NotImplementedError

    def frame(self, index: int, color: bool = True) -> RGBDFrame:
        """The frame; ``color=False`` skips decoding the image (fragment fusion needs only depth)."""
        depth = self.depth(index)
        color_path = self.path(index, "color")
        img = read_color(color_path, depth.shape) if color else np.zeros(depth.shape + (3,), np.uint8)
        return RGBDFrame(
            color=img,
            depth=depth,
            pose=self.pose(index),
            K=self.K,
            K_depth=self.K_depth,
            depth_to_color=self.depth_to_color,
            dataset=self.dataset,
            scene=self.scene,
            sequence=self.sequence,
            index=index,
            color_path=str(color_path),
            depth_path=str(self.path(index, "depth")),
            calibration=self.calibration,
        )


class FramesSequence(FrameFolder):
    """One sequence of a scene in the frames layout (depth registered to colour, one K for both)."""

    def __init__(
        self,
        root,
        scene: str,
        sequence: str,
        cfg: DataConfig | None = None,
        depth_scale: float | None = None,
        K: np.ndarray | None = None,
    ):
        super().__init__(root, scene, sequence, cfg)
        self.depth_scale = self.cfg.frames_depth_scale if depth_scale is None else float(depth_scale)
        if self.depth_scale <= 0:
            raise DataError(f"depth scale {self.depth_scale}: expected units a metre > 0 (1000 for millimetres)")
        self.K = read_intrinsics_txt(self.root / scene / INTRINSICS_FILE) if K is None else np.asarray(K, float)
        self.K_depth, self.depth_to_color = self.K, np.eye(4)  # depth registered to the colour camera
        self.calibration = "registered"
        self._shape: tuple[int, int] | None = None

    def pose(self, index: int) -> np.ndarray:
        return read_pose_matrix(self.path(index, "pose"))

    def depth(self, index: int) -> np.ndarray:
        depth = read_depth(self.path(index, "depth"), self.depth_scale, self.cfg.max_depth, (0,), self._shape)
        self._shape = self._shape or depth.shape  # every frame of a sequence has the first one's size
        return depth


def scene_sequences(root, scenes: list[str] | None = None) -> list[tuple[str, str]]:
    """(scene, sequence) of every sequence folder under ``root`` (or under the named scenes) that
    holds frames; a scene needs its camera-intrinsics.txt."""
    root = Path(root)
    names = scenes or sorted(p.name for p in root.iterdir() if (p / INTRINSICS_FILE).is_file())
    found = []
    for scene in names:
        if not (root / scene / INTRINSICS_FILE).is_file():
            raise DataError(
                f"{root / scene}: not a frames-layout scene (expected {INTRINSICS_FILE} and "
                f"<seq>/frame-NNNNNN.* folders)"
            )
        seqs = sorted(
            p.name for p in (root / scene).iterdir() if p.is_dir() and any(FRAME_RE.match(f.name) for f in p.iterdir())
        )
        found += [(scene, q) for q in seqs]
    return found
