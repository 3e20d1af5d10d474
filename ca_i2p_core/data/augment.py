"""Seeded training augmentation of one image / cloud pair (numpy + OpenCV, no torch).

Every number and probability is in ``AugmentConfig``; every draw comes from the caller's
``numpy.random.Generator`` (``PairDataset._rng``), so a seed reproduces a sample. Three groups:

- ``photometric``: brightness, contrast, saturation, hue, gamma, Gaussian / motion blur, Gaussian
  noise, JPEG re-encoding, each with its own probability. The image only; geometry is untouched.
- ``warp_view``: zoom (scale about the pixel origin, then a random crop back to the input size, so
  batching and token grids are unchanged) and an in-plane rotation of the camera about its optical
  axis. A camera-frame point p is seen by the new camera at Rz p, so ``cloud_to_image`` becomes
  Rz T and a pixel moves by the affine map K' Rz K^-1 (Rz keeps z, so depth values do not change and
  the depth map is only resampled, nearest-neighbour, never across invalid pixels; 0 outside).
- ``augment_cloud``: density (keep a random share), region dropout (balls), and depth-like noise
  along the ray from the image camera's centre with a sigma proportional to the range.

Pixels and point indices change: ground truth must be computed on the result (``PairDataset`` does).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtri

from ca_i2p_core import geometry as geo

# RGB <-> YIQ (NTSC): hue is a rotation of the (I, Q) chroma plane, luma Y stays
_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ_TO_RGB = np.linalg.inv(_RGB_TO_YIQ)
# 65536 quantiles of N(0, 1): a uint16 draw picks one, 3x faster than rng.standard_normal for an image
_NORMAL = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


def draw(rng: np.random.Generator, prob: float) -> bool:
    return bool(rng.random() < prob)


def uniform(rng: np.random.Generator, bounds) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _color(img: np.ndarray, rng: np.random.Generator, cfg) -> np.ndarray:
    """Brightness, contrast, saturation, hue on a float32 (H, W, 3) image (0-255)."""
    if draw(rng, cfg.brightness_prob):
        img *= np.float32(1.0 + uniform(rng, (-cfg.brightness, cfg.brightness)))
    if draw(rng, cfg.contrast_prob):
        mean = img.mean()
        img = (img - mean) * np.float32(1.0 + uniform(rng, (-cfg.contrast, cfg.contrast))) + mean
    if draw(rng, cfg.saturation_prob):
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)[..., None]
        img = gray + (img - gray) * np.float32(1.0 + uniform(rng, (-cfg.saturation, cfg.saturation)))
    if draw(rng, cfg.hue_prob):
        a = np.radians(uniform(rng, (-cfg.hue_deg, cfg.hue_deg)))
        rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        img = img @ (_YIQ_TO_RGB @ rot @ _RGB_TO_YIQ).T.astype(np.float32)
    return img


def _motion_kernel(rng: np.random.Generator, cfg) -> np.ndarray:
    length = int(rng.integers(cfg.motion_blur_length[0], cfg.motion_blur_length[1] + 1))
    kernel = np.zeros((length, length), np.float32)
    kernel[length // 2, :] = 1.0
    centre = ((length - 1) / 2.0, (length - 1) / 2.0)
    rotated = cv2.warpAffine(kernel, cv2.getRotationMatrix2D(centre, rng.uniform(0.0, 180.0), 1.0), (length, length))
    return rotated / rotated.sum()


def photometric(image: np.ndarray, rng: np.random.Generator, cfg) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> a new (H, W, 3) uint8 RGB image of the same shape."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"photometric augmentation: expected an (H, W, 3) uint8 RGB image, got {image.dtype} {image.shape}"
        )
    out = np.clip(_color(image.astype(np.float32), rng, cfg), 0, 255).astype(np.uint8)
    if draw(rng, cfg.gamma_prob):
        gamma = np.exp(uniform(rng, np.log(cfg.gamma)))  # log-uniform: as likely darker as brighter
        out = cv2.LUT(out, (255.0 * (np.arange(256) / 255.0) ** gamma + 0.5).astype(np.uint8))
    if draw(rng, cfg.blur_prob):
        out = cv2.GaussianBlur(out, (0, 0), uniform(rng, cfg.blur_sigma))
    if draw(rng, cfg.motion_blur_prob):
        out = cv2.filter2D(out, -1, _motion_kernel(rng, cfg))
    if draw(rng, cfg.noise_prob):
        noise = _NORMAL[rng.integers(0, len(_NORMAL), out.shape, dtype=np.uint16)]
        out = cv2.add(out, noise * np.float32(uniform(rng, cfg.noise_sigma)), dtype=cv2.CV_8U)  # saturating
    if draw(rng, cfg.jpeg_prob):
        quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        _, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        assert decoded is not None  # the bytes imencode just wrote
        out = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    return out


@dataclass
class View:
    """An image / depth pair seen by a zoomed and rolled camera."""

    image: np.ndarray  # (H, W, 3) uint8, border pixels replicated
    depth: np.ndarray  # (H, W) float32 metres, 0 = invalid or from outside the input
    K: np.ndarray  # (3, 3) new intrinsics
    cloud_to_image: np.ndarray  # (4, 4) Rz @ T_cam_cloud
    pixel_map: np.ndarray  # (2, 3) affine map old pixel (u, v, 1) -> new pixel
    zoom: float
    roll_deg: float  # rotation of the camera about its optical axis


def warp_view(
    image: np.ndarray, depth: np.ndarray, K: np.ndarray, cloud_to_image: np.ndarray, rng: np.random.Generator, cfg
) -> View | None:
    """Random zoom / crop and in-plane rotation; None when neither was drawn (nothing changes)."""
    if image.shape[:2] != depth.shape:
        raise ValueError(f"view augmentation: image {image.shape[:2]} and depth {depth.shape} differ in size")
    zoom = uniform(rng, cfg.zoom_range) if draw(rng, cfg.zoom_prob) else 1.0
    roll = uniform(rng, (-cfg.rotation_deg, cfg.rotation_deg)) if draw(rng, cfg.rotation_prob) else 0.0
    if zoom == 1.0 and roll == 0.0:
        return None
    h, w = depth.shape
    # crop offset inside the scaled image (zoom > 1); a zoom below 1 pads instead
    x0, y0 = rng.uniform(0.0, 1.0, size=2) * (zoom - 1.0) * np.array([w, h])
    K = np.asarray(K, dtype=np.float64)
    K_new = np.diag([zoom, zoom, 1.0]) @ K
    K_new[:2, 2] -= (x0, y0)
    a = np.radians(roll)
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    pixel_map = (K_new @ Rz @ np.linalg.inv(K))[:2]  # last row is (0, 0, 1): affine
    new_image = cv2.warpAffine(image, pixel_map, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    new_depth = cv2.warpAffine(
        np.ascontiguousarray(depth, dtype=np.float32),
        pixel_map,
        (w, h),
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return View(new_image, new_depth, K_new, geo.make_pose(Rz, np.zeros(3)) @ cloud_to_image, pixel_map, zoom, roll)


def augment_cloud(points: np.ndarray, cloud_to_image: np.ndarray, rng: np.random.Generator, cfg):
    """(points', keep, changed): density change, ball dropout, noise along the camera rays.
    ``points'`` is a new array (fewer rows when points were dropped) or ``points`` itself when unchanged;
    ``keep`` (N,) bool says which input rows it holds (what travels with the points follows it)."""
    n = len(points)
    keep = np.ones(n, bool)
    changed = False
    if draw(rng, cfg.density_prob) and n:
        keep = np.zeros(n, bool)
        keep[geo.random_subset(n, max(1, round(uniform(rng, cfg.density_keep) * n)), rng)] = True
        changed = True
    if draw(rng, cfg.dropout_prob) and n:
        floor = (1.0 - cfg.dropout_max_share) * keep.sum()  # the balls remove at most this share
        for _ in range(int(rng.integers(cfg.dropout_balls[0], cfg.dropout_balls[1] + 1))):
            centre = points[rng.choice(np.nonzero(keep)[0])]
            inside = np.sum((points - centre) ** 2, axis=1) < uniform(rng, cfg.dropout_radius) ** 2
            if (keep & ~inside).sum() >= floor:  # else skip this ball
                keep &= ~inside
                changed = True
    out = points[keep] if not keep.all() else points
    if draw(rng, cfg.depth_noise_prob) and len(out):
        centre = geo.invert(cloud_to_image)[:3, 3]  # camera centre in the cloud frame
        ray = out.astype(np.float64) - centre
        dist = np.linalg.norm(ray, axis=1, keepdims=True)
        step = rng.standard_normal((len(out), 1)) * cfg.depth_noise * dist
        out = (out + ray / np.maximum(dist, 1e-9) * step).astype(points.dtype)
        changed = True
    return out, keep, changed
