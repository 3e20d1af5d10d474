"""The 2D3D-MATR preprocessed layout, which ``ca-i2p build-pairs`` also writes::

    <out>/metadata/<split>.pkl           list of dicts, one per image / point-cloud pair
    <out>/data/<scene>/camera-intrinsics.txt
    <out>/data/<image_file>, <depth_file> (uint16 PNG, millimetres), <cloud_file> (.npy, (N, 3) float)

A record holds at least ``scene_name``, ``image_file``, ``depth_file``, ``cloud_file`` (paths relative
to ``<out>/data``), ``overlap`` and ``cloud_to_image`` (4x4 ``T_cam_cloud``). Records written here add
``pair_id``, ``image_frame``, ``cloud_frames``, ``dataset`` and ``calibration``; readers must not need them.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ca_i2p_core.cloud_io import CloudFormatError, read_cloud
from ca_i2p_core.data.frames import DataError, check_pose, read_color, read_depth, read_intrinsics_txt, require_file

REQUIRED_KEYS = ("scene_name", "image_file", "depth_file", "cloud_file", "overlap", "cloud_to_image")
DEPTH_SCALE = 1000.0  # the layout stores depth in millimetres
MAX_DEPTH = 6.0


@dataclass
class Pair:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres aligned with the image, 0 = invalid
    K: np.ndarray  # (3, 3) float64 intrinsics of the image
    points: np.ndarray  # (N, 3) float32 cloud in its own frame
    cloud_to_image: np.ndarray  # (4, 4) float64 T_cam_cloud
    scene: str
    pair_id: str
    overlap: float
    record: dict = field(default_factory=dict)
    # build-pairs --appearance: ((N, 64) float32 lifted descriptors, (N,) bool seen) of ``points``
    appearance: tuple[np.ndarray, np.ndarray] | None = None


def pair_id_of(record: dict) -> str:
    """A stable name of a pair: the record's ``pair_id`` or scene / image stem / cloud stem."""
    if "pair_id" in record:
        return str(record["pair_id"])
    stem = lambda p: Path(p).name.split(".")[0]  # noqa: E731
    return f"{record['scene_name']}/{stem(record['image_file'])}/{stem(record['cloud_file'])}"


def check_record(record, where: str) -> dict:
    if not isinstance(record, dict):
        raise DataError(f"{where}: expected a dict, got {type(record).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in record]
    if missing:
        raise DataError(f"{where}: missing keys {missing}; expected {list(REQUIRED_KEYS)}")
    try:
        float(record["overlap"])
    except (TypeError, ValueError):
        raise DataError(f"{where}: overlap {record['overlap']!r} is not a number; expected 0..1") from None
    T = np.asarray(record["cloud_to_image"], dtype=np.float64)
    if T.shape != (4, 4):
        raise DataError(f"{where}: cloud_to_image has shape {T.shape}, expected 4x4")
    check_pose(T, f"{where}: cloud_to_image")
    return record


def read_metadata(path) -> list[dict]:
    path = require_file(Path(path), "pairs metadata pickle")
    try:
        with open(path, "rb") as f:
            records = pickle.load(f)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as err:
        raise DataError(f"{path}: not a readable metadata pickle ({err})") from None
    if not isinstance(records, list):
        raise DataError(f"{path}: expected a list of pair dicts, got {type(records).__name__}")
    return [check_record(r, f"{path} entry {i}") for i, r in enumerate(records)]


def write_metadata(path, records: list[dict]) -> None:
    """Plain pickle of plain types (numpy arrays for transforms, as the original release)."""
    for i, r in enumerate(records):
        check_record(r, f"record {i} for {path}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump(list(records), f, protocol=4)


def _fragment_cloud(path: Path) -> np.ndarray:
    """A pair's fragment cloud: float32, non-empty and finite (build-pairs writes it so)."""
    try:
        pts = read_cloud(require_file(path, "point cloud (.npy)"), np.float32)
    except CloudFormatError as err:
        raise DataError(str(err)) from None
    if len(pts) == 0 or not np.all(np.isfinite(pts)):
        raise DataError(f"{path}: cloud has shape {pts.shape}; expected a non-empty finite (N, 3) array")
    return pts


def _fragment_appearance(path: Path, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A fragment's lifted point descriptors (build-pairs --appearance), one row a point of its cloud."""
    with np.load(require_file(path, "point descriptors (.npz)")) as f:
        descriptors, seen = f["descriptors"].astype(np.float32), f["seen"].astype(bool)
    if len(descriptors) != len(points) or len(seen) != len(points):
        raise DataError(f"{path}: {len(descriptors)} descriptors for a cloud of {len(points)} points; rebuild pairs")
    return descriptors, seen


def load_pair(
    data_root, record: dict, depth_scale: float = DEPTH_SCALE, max_depth: float = MAX_DEPTH, with_image: bool = True
) -> Pair:
    """Read one record's image, depth, intrinsics and cloud (paths relative to ``data_root``)."""
    data_root = Path(data_root)
    check_record(record, f"metadata entry {pair_id_of(record) if isinstance(record, dict) else record!r}")
    K = read_intrinsics_txt(data_root / record["scene_name"] / "camera-intrinsics.txt")
    depth = read_depth(data_root / record["depth_file"], depth_scale, max_depth, (0, 65535))
    if with_image:
        image = read_color(data_root / record["image_file"], depth.shape)
    else:
        image = np.zeros(depth.shape + (3,), np.uint8)
    points = _fragment_cloud(data_root / record["cloud_file"])
    lifted = record.get("appearance_file")
    return Pair(
        image=image,
        depth=depth,
        K=K,
        points=points,
        cloud_to_image=check_pose(
            np.asarray(record["cloud_to_image"], dtype=np.float64),
            f"metadata entry {pair_id_of(record)}: cloud_to_image",
        ),
        scene=str(record["scene_name"]),
        pair_id=pair_id_of(record),
        overlap=float(record["overlap"]),
        record=record,
        appearance=_fragment_appearance(data_root / lifted, points) if lifted else None,
    )
