"""Rigid transforms, quaternions, pinhole projection, depth back-projection, voxel grids.

Conventions used everywhere in the package:
- a pose ``T_a_b`` is a 4x4 matrix that maps points in frame b to frame a (``p_a = T_a_b @ p_b``);
- quaternions are ``(w, x, y, z)`` unless a function says otherwise;
- pixels are ``(u, v)`` = (column, row), as OpenCV takes them;
- depth maps are float metres with 0 meaning "no depth".
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

ROTATION_TOLERANCE = 1e-4


class GeometryError(ValueError):
    """Raised for a matrix or quaternion that is not what the caller promised."""


def validate_rotation(R: np.ndarray, atol: float = ROTATION_TOLERANCE, what: str = "rotation") -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise GeometryError(f"{what}: expected a finite 3x3 rotation matrix, got shape {R.shape}")
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > atol or np.linalg.det(R) < 0:
        raise GeometryError(
            f"{what}: not orthonormal with det +1 (|R R^T - I| = {err:.2e}, "
            f"det = {np.linalg.det(R):.4f}, tolerance {atol:g})"
        )
    return R


def validate_pose(T: np.ndarray, atol: float = ROTATION_TOLERANCE, what: str = "pose") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise GeometryError(f"{what}: expected a finite 4x4 rigid transform, got shape {T.shape}")
    if np.abs(T[3] - [0, 0, 0, 1]).max() > atol:
        raise GeometryError(f"{what}: last row must be [0 0 0 1], got {T[3].tolist()}")
    validate_rotation(T[:3, :3], atol, what)
    return T


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation closest to a nearly orthonormal matrix (SVD), e.g. one stored to 4 decimals."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def make_pose(R: np.ndarray, t: npt.ArrayLike) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ t)


def compose(*transforms: np.ndarray) -> np.ndarray:
    """compose(A, B, C) = A @ B @ C."""
    out = np.eye(4)
    for T in transforms:
        out = out @ T
    return out


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to Nx3 points."""
    return points @ T[:3, :3].T + T[:3, 3]


def quat_to_matrix(q, order: str = "wxyz") -> np.ndarray:
    """Unit rotation matrix of a quaternion; the quaternion is normalised first."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    if order == "xyzw":
        q = q[[3, 0, 1, 2]]
    elif order != "wxyz":
        raise ValueError(f"quaternion order must be 'wxyz' or 'xyzw', got {order!r}")
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise GeometryError(f"quaternion {q.tolist()} has zero (or non-finite) norm; expected a rotation")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray, order: str = "wxyz") -> np.ndarray:
    """Quaternion with w >= 0 of a rotation matrix (Shepperd's method, stable for all angles)."""
    R = validate_rotation(R, atol=1e-3)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q) / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return q if order == "wxyz" else q[[1, 2, 3, 0]]


def rotation_angle_deg(R: np.ndarray) -> float:
    """Geodesic angle of a rotation (used for RRE)."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def validate_intrinsics(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise GeometryError(f"intrinsics: expected a finite 3x3 matrix, got shape {K.shape}")
    if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise GeometryError(f"intrinsics: not invertible or non-positive focal length: {K.tolist()}")
    return K


def project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame Nx3 points -> (Nx2 pixels (u, v), N depths). Points behind the camera get NaN pixels."""
    z = points[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (points[:, :2] / z[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    uv[z <= 0] = np.nan
    return uv, z


def in_image(uv: np.ndarray, width: int, height: int, margin: float = 0.0) -> np.ndarray:
    """Boolean mask of pixels inside the image (NaN pixels are outside)."""
    u, v = uv[:, 0], uv[:, 1]
    with np.errstate(invalid="ignore"):
        return (u >= -0.5 + margin) & (u < width - 0.5 - margin) & (v >= -0.5 + margin) & (v < height - 0.5 - margin)


def visible(
    points_cam: np.ndarray, K: np.ndarray, width: int, height: int, min_depth: float = 1e-3, max_depth: float = np.inf
) -> np.ndarray:
    """Frustum test: points in front of the camera, within range, projecting inside the image."""
    uv, z = project(points_cam, K)
    return in_image(uv, width, height) & (z > min_depth) & (z <= max_depth)


def depth_to_meters(
    depth_raw: np.ndarray, scale: float, max_depth: float = 6.0, invalid_values=(0, 65535)
) -> np.ndarray:
    """uint16 depth PNG -> float32 metres; invalid and too-far values become 0."""
    depth_raw = np.asarray(depth_raw)
    invalid = np.isin(depth_raw, np.asarray(invalid_values, dtype=depth_raw.dtype))
    depth = depth_raw.astype(np.float32) / np.float32(scale)
    depth[invalid | (depth > max_depth)] = 0.0
    return depth


def backproject(depth: np.ndarray, K: np.ndarray, pixels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Depth map (metres, 0 = invalid) -> (Nx3 camera points, Nx2 integer pixels (u, v)) of valid pixels.

    With ``pixels`` given (Mx2 integer u, v), back-projects just those and returns all M points
    (invalid ones have z = 0).
    """
    if pixels is None:
        v, u = np.nonzero(depth > 0)
    else:
        u, v = pixels[:, 0].astype(int), pixels[:, 1].astype(int)
    z = depth[v, u].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1), np.stack([u, v], axis=1)


def random_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A rotation about a uniformly random axis by an angle uniform in [0, max_deg] (Rodrigues)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def random_subset(n: int, cap: int, rng=0) -> np.ndarray:
    """Sorted indices of ``cap`` of ``n`` items drawn without replacement (all ``n`` when n <= cap).
    ``rng``: a seed (the same seed picks the same items every time) or a numpy Generator."""
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(rng).choice(n, cap, replace=False))


def voxel_downsample(points: np.ndarray, voxel: float, *extra: np.ndarray):
    """Grid subsampling: one point per occupied voxel, the mean of its points (deterministic).

    Extra per-point arrays (colours, ...) are averaged the same way and returned after the points.
    """
    if voxel <= 0:
        raise ValueError(f"voxel size must be positive, got {voxel}")
    if len(points) == 0:
        return (points.reshape(0, 3), *extra) if extra else points.reshape(0, 3)
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    if np.prod(dims.astype(np.float64)) < 2.0**62:
        # one int64 a voxel (x-major, so the order equals the lexicographic one): 1-D unique is ~10x faster
        linear = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        _, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    else:
        _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)

    def mean(a):
        flat = np.asarray(a, dtype=np.float64).reshape(len(a), -1)
        sums = np.stack(
            [np.bincount(inverse, weights=flat[:, c], minlength=len(counts)) for c in range(flat.shape[1])], axis=1
        )
        return (sums / counts[:, None]).reshape((len(counts),) + a.shape[1:]).astype(a.dtype)

    down = mean(points)
    return (down, *[mean(a) for a in extra]) if extra else down
