"""One RGB-D frame and the file readers behind it, each failing with an error that names the file.

A frame carries the colour image, the depth map of the depth camera, the ground-truth pose of the
colour camera and the calibration between the two cameras, so that every consumer (pair building,
ground truth, bag writing) moves depth into the image with one call instead of re-deriving it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ca_i2p_core import geometry as geo


class DataError(ValueError):
    """A dataset file is missing or is not what the loader expected; the message names the file."""


def require_file(path: Path, what: str) -> Path:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: {what} not found")
    return path


def read_color(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """PNG or JPEG -> (H, W, 3) uint8 RGB."""
    path = require_file(path, "colour image")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: not a readable image; expected an 8-bit colour PNG or JPEG")
    if shape is not None and img.shape[:2] != tuple(shape):
        raise DataError(f"{path}: colour image is {img.shape[1]}x{img.shape[0]}, expected {shape[1]}x{shape[0]}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_raw(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """16-bit single-channel depth PNG -> (H, W) uint16, checked for dtype and size."""
    path = require_file(path, "depth image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DataError(f"{path}: not a readable image; expected a 16-bit depth PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(
            f"{path}: depth image is {raw.dtype} with shape {raw.shape}; expected a single-channel uint16 PNG"
        )
    if shape is not None and raw.shape != tuple(shape):
        raise DataError(f"{path}: depth image is {raw.shape[1]}x{raw.shape[0]}, expected {shape[1]}x{shape[0]}")
    return raw


def read_depth(
    path: Path, scale: float, max_depth: float, invalid_values=(0, 65535), shape: tuple[int, int] | None = None
) -> np.ndarray:
    """Depth PNG -> (H, W) float32 metres, 0 where invalid or farther than ``max_depth``."""
    return geo.depth_to_meters(read_depth_raw(path, shape), scale, max_depth, invalid_values)


def write_depth_mm(path: Path, depth_m: np.ndarray) -> None:
    """float metres -> uint16 millimetre PNG (0 = invalid), the 2D3D-MATR layout."""
    mm = np.round(np.asarray(depth_m, dtype=np.float64) * 1000.0)
    mm[~np.isfinite(mm) | (mm < 0) | (mm > 65534)] = 0
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), mm.astype(np.uint16)):
        raise DataError(f"{path}: could not write the depth PNG")


POSE_TOLERANCE = 1e-3  # datasets store rotations to ~1e-4; anything worse is a broken file


def check_pose(T: np.ndarray, path) -> np.ndarray:
    """Validate a stored pose and snap its rotation to the nearest exact one, so that inverses and
    compositions downstream stay rigid (a 1e-4 error would be 0.3 mm at 3 m)."""
    try:
        T = geo.validate_pose(T, atol=POSE_TOLERANCE, what=f"{path}: pose")
    except geo.GeometryError as err:
        raise DataError(str(err)) from None
    return geo.make_pose(geo.nearest_rotation(T[:3, :3]), T[:3, 3])


def _read_text_matrix(path: Path, what: str, shape: tuple) -> tuple[Path, np.ndarray]:
    """A whitespace-separated numeric text matrix of the given shape, or a DataError naming the file."""
    path = require_file(path, what)
    try:
        M = np.loadtxt(path, dtype=np.float64)
    except ValueError as err:
        raise DataError(f"{path}: not a {shape[0]}x{shape[1]} numeric matrix ({err})") from None
    if M.shape != shape:
        raise DataError(f"{path}: {what} has shape {M.shape}, expected a {shape[0]}x{shape[1]} matrix")
    return path, M


def read_pose_matrix(path: Path) -> np.ndarray:
    """A 4x4 whitespace-separated text matrix (7-Scenes ``frame-NNNNNN.pose.txt``)."""
    path, T = _read_text_matrix(path, "pose file", (4, 4))
    return check_pose(T, path)


def read_intrinsics_txt(path: Path) -> np.ndarray:
    """A 3x3 text matrix (``camera-intrinsics.txt`` of 7-Scenes and of the 2D3D-MATR release)."""
    path, K = _read_text_matrix(path, "camera intrinsics file", (3, 3))
    try:
        return geo.validate_intrinsics(K)
    except geo.GeometryError as err:
        raise DataError(f"{path}: {err}") from None


def write_intrinsics_txt(path: Path, K: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, np.asarray(K, dtype=np.float64), fmt="%.18e")


def register_depth(
    depth: np.ndarray, K_depth: np.ndarray, depth_to_color: np.ndarray, K_color: np.ndarray, shape: tuple[int, int]
) -> np.ndarray:
    """Render a depth-camera depth map into the colour camera (nearest surface wins, holes stay 0)."""
    if np.allclose(depth_to_color, np.eye(4)) and np.allclose(K_depth, K_color) and depth.shape == tuple(shape):
        return depth.astype(np.float32, copy=True)
    pts, _ = geo.backproject(depth, K_depth)
    uv, z = geo.project(geo.transform(depth_to_color, pts), K_color)
    h, w = shape
    keep = geo.in_image(uv, w, h) & (z > 0)
    u = np.round(uv[keep, 0]).astype(np.int64)
    v = np.round(uv[keep, 1]).astype(np.int64)
    flat = np.full(h * w, np.inf)
    np.minimum.at(flat, v * w + u, z[keep])
    flat[~np.isfinite(flat)] = 0.0
    return flat.reshape(h, w).astype(np.float32)


@dataclass
class RGBDFrame:
    """One frame of an RGB-D sequence.

    ``pose`` is ``T_world_cam`` of the colour camera (the camera whose image is registered).
    ``depth`` is in the depth camera; ``depth_to_color`` = ``T_color_depth``, so the depth camera's
    pose is ``pose @ depth_to_color`` (the identity when the cameras are taken to coincide).
    """

    color: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres in the depth camera, 0 = invalid
    pose: np.ndarray  # (4, 4) T_world_color
    K: np.ndarray  # (3, 3) colour intrinsics
    K_depth: np.ndarray  # (3, 3) depth intrinsics
    depth_to_color: np.ndarray = field(default_factory=lambda: np.eye(4))  # T_color_depth
    dataset: str = ""
    scene: str = ""
    sequence: str = ""
    index: int = -1
    color_path: str = ""
    depth_path: str = ""
    calibration: str = "none"

    @property
    def frame_id(self) -> str:
        return f"{self.scene}/{self.sequence}/{self.index:06d}" if self.sequence else f"{self.scene}/{self.index:06d}"

    def points(self, pixel_stride: int = 1) -> np.ndarray:
        """Valid depth pixels back-projected into the colour camera frame, (N, 3) float64 metres."""
        v, u = np.nonzero(self.depth[::pixel_stride, ::pixel_stride] > 0)
        pts, _ = geo.backproject(self.depth, self.K_depth, np.stack([u, v], axis=1) * pixel_stride)
        return geo.transform(self.depth_to_color, pts)

    def point_colors(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) uint8 RGB of colour-camera points at their nearest pixel; black where they fall outside."""
        uv, _ = geo.project(points, self.K)
        inside = geo.in_image(uv, self.color.shape[1], self.color.shape[0])
        rgb = np.zeros((len(points), 3), np.uint8)
        u, v = np.round(uv[inside]).astype(int).T
        rgb[inside] = self.color[v, u]
        return rgb

    def depth_in_color(self) -> np.ndarray:
        """Depth map aligned with the colour image under ``K`` (the raw depth when the cameras coincide)."""
        return register_depth(self.depth, self.K_depth, self.depth_to_color, self.K, self.color.shape[:2])
