"""One synchronized camera frame as the localizer takes it, and its checks: the node builds it from
messages, ``ca-i2p replay --direct`` from a bag's samples. The model assumes a pinhole camera, so a raw
image is undistorted here, before anything else sees it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.localization.params import LocalizerParams


class FrameError(ValueError):
    """Input the node cannot register (it logs the message, publishes nothing, keeps running)."""


@dataclass
class Frame:
    stamp_ns: int
    image: np.ndarray  # (H, W, 3) uint8 RGB
    K: np.ndarray  # (3, 3)
    width: int  # camera_info's size
    height: int
    points: np.ndarray | None = None  # scan mode: (N, 3) in cloud_frame; map mode: None (the stored map)
    cloud_frame: str = ""
    camera_frame: str = ""
    odometry: np.ndarray | None = None  # (4, 4) T_odom_cam at the stamp (odom_frame -> camera on /tf), if known


def undistort(image: np.ndarray, cam) -> np.ndarray:
    """The model assumes a pinhole camera: remove the distortion of a msg_tools CameraModel (K kept)."""
    if not cam.distorted:
        return image
    import cv2

    if cam.distortion_model == "equidistant":
        return cv2.fisheye.undistortImage(image, cam.K, cam.D[:4], Knew=cam.K)
    return cv2.undistort(image, cam.K, cam.D)


def camera_image(rgb: np.ndarray, cam, rectified: bool) -> tuple[np.ndarray, np.ndarray]:
    """(pinhole image, its K) from a camera image and its msg_tools CameraModel: a rectified image
    (image_rect, ``rectified``) already is one, with P's left 3x3 as intrinsics; a raw one is undistorted."""
    if rectified:
        return rgb, cam.projection()[:, :3].copy()
    return undistort(rgb, cam), cam.K


def validate_frame(frame: Frame, params: LocalizerParams) -> None:
    """Raise FrameError naming what is wrong with a frame before it reaches the model."""
    img = frame.image
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise FrameError(f"image: expected (H, W, 3) uint8 RGB, got shape {img.shape} dtype {img.dtype}")
    if (img.shape[1], img.shape[0]) != (frame.width, frame.height):
        raise FrameError(
            f"image is {img.shape[1]}x{img.shape[0]} but camera_info says {frame.width}x{frame.height}; "
            "expected the camera_info of this image (same size)"
        )
    try:
        geo.validate_intrinsics(frame.K)
    except geo.GeometryError as err:
        raise FrameError(f"camera_info: {err}") from None
    if frame.points is not None:
        pts = frame.points
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise FrameError(f"point cloud: expected (N, 3) points, got shape {pts.shape}")
        if len(pts) == 0:
            raise FrameError(
                "point cloud has no finite points (empty, or every point NaN/inf); expected a scan of the scene"
            )
        if len(pts) > params.max_cloud_points:
            raise FrameError(
                f"point cloud has {len(pts)} points, more than max_cloud_points = {params.max_cloud_points}"
            )
