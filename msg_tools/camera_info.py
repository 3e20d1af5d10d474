"""sensor_msgs/CameraInfo <-> (K, width, height, distortion model and D, R, P)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ca_i2p_core import geometry as geo
from msg_tools.errors import MessageError
from msg_tools.typestore import float_array, float_sequence, header, make, msgtype_of

# distortion model -> number of coefficients (image_geometry's conventions)
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
# real lenses stay far below this (fisheye and rational coefficients are O(1)-O(10)); beyond it the
# undistorted image is garbage that would still be registered
MAX_DISTORTION_COEFFICIENT = 1000.0


@dataclass
class CameraModel:
    K: np.ndarray  # (3, 3)
    width: int
    height: int
    distortion_model: str = "plumb_bob"
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    P: np.ndarray | None = None  # (3, 4); None = [K | 0]
    frame_id: str = ""

    def projection(self) -> np.ndarray:
        return np.hstack([self.K, np.zeros((3, 1))]) if self.P is None else self.P

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.D != 0))


def _check_distortion(model: str, D: np.ndarray, what: str) -> None:
    """A distortion the node can undo (OpenCV's models with their coefficient counts, finite, bounded).
    An empty D means no distortion (common in simulators), and so does an all-zero D of any model name."""
    expected = DISTORTION_MODELS.get(model)
    if D.size and expected is not None and D.size != expected:
        raise MessageError(f"{what}: distortion model {model!r} takes {expected} coefficients, got {D.size}")
    if not D.size or not np.any(D):
        return
    if expected is None:
        raise MessageError(
            f"{what}: distortion model {model!r} with non-zero coefficients; expected one of "
            f"{sorted(DISTORTION_MODELS)} (or an all-zero D)"
        )
    if not np.all(np.isfinite(D)) or np.max(np.abs(D)) > MAX_DISTORTION_COEFFICIENT:
        raise MessageError(
            f"{what}: distortion coefficients {D.tolist()}: expected finite values within "
            f"+-{MAX_DISTORTION_COEFFICIENT:g}"
        )


def make_camera_info(cam: CameraModel, stamp_ns: int = 0, flavor: str = "rosbags"):
    """CameraModel -> CameraInfo message (binning 0, full-image ROI)."""
    K = geo.validate_intrinsics(cam.K)
    if cam.width <= 0 or cam.height <= 0:
        raise MessageError(f"camera info: width x height must be positive, got {cam.width}x{cam.height}")
    D = np.asarray(cam.D, dtype=np.float64).reshape(-1)
    _check_distortion(cam.distortion_model, D, "camera info")
    roi = make("sensor_msgs/msg/RegionOfInterest", flavor, x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make(
        "sensor_msgs/msg/CameraInfo",
        flavor,
        header=header(cam.frame_id, stamp_ns, flavor),
        height=int(cam.height),
        width=int(cam.width),
        distortion_model=str(cam.distortion_model),
        d=float_sequence(D, flavor),
        k=float_array(K, 9),
        r=float_array(cam.R, 9),
        p=float_array(cam.projection(), 12),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def camera_info_to_model(msg) -> CameraModel:
    """CameraInfo message -> CameraModel; an uncalibrated (all-zero) K is an error."""
    what = f"{msgtype_of(msg)} (frame {msg.header.frame_id!r})"
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.any(K):
        raise MessageError(f"{what}: K is all zeros (uncalibrated camera); expected fx, fy, cx, cy")
    try:
        geo.validate_intrinsics(K)
    except geo.GeometryError as err:
        raise MessageError(f"{what}: {err}") from None
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise MessageError(f"{what}: width x height must be positive, got {msg.width}x{msg.height}")
    D = np.asarray(msg.d, dtype=np.float64).reshape(-1)
    _check_distortion(str(msg.distortion_model), D, what)
    P = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)
    R = np.asarray(msg.r, dtype=np.float64).reshape(3, 3)
    return CameraModel(
        K=K,
        width=int(msg.width),
        height=int(msg.height),
        distortion_model=str(msg.distortion_model),
        D=D,
        R=R if np.any(R) else np.eye(3),
        P=P if np.any(P) else None,
        frame_id=str(msg.header.frame_id),
    )
