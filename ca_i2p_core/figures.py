"""PNG figures: correspondence overlays (the paper's Fig. 5), feature t-SNE with MMD (Fig. 4), training curves,
trajectories, cumulative distributions.

matplotlib runs headless (Agg) and is imported only here, so the library itself does not need it.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def correspondence_figure(
    path,
    image: np.ndarray,
    K: np.ndarray,
    cloud: np.ndarray,
    cloud_to_image: np.ndarray,
    pixels: np.ndarray,
    points: np.ndarray,
    inliers: np.ndarray,
    title: str = "",
    max_lines: int = 300,
    seed: int = 0,
) -> Path:
    """Image (left) beside the cloud seen from the ground-truth camera (right, coloured by depth); a line
    per correspondence from its pixel to its point, green for inliers and red for outliers."""
    plt = _plt()
    h, w = image.shape[:2]
    cam = geometry.transform(cloud_to_image, np.asarray(cloud, dtype=np.float64))
    keep = geometry.visible(cam, K, w, h)
    uv, z = geometry.project(cam[keep], K)
    far_first = np.argsort(-z)
    fig = plt.figure(figsize=(12.8, 5.2), dpi=100)
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.93))
    ax.imshow(image, cmap=None if image.ndim == 3 else "gray", extent=(0, w, h, 0))
    ax.add_patch(plt.Rectangle((w, 0), w, h, color="black"))
    ax.scatter(uv[far_first, 0] + w, uv[far_first, 1], c=z[far_first], s=0.6, cmap="turbo", linewidths=0)
    pixels, points, inliers = np.asarray(pixels), np.asarray(points), np.asarray(inliers, dtype=bool)
    if len(pixels):
        pick = np.random.default_rng(seed).permutation(len(pixels))[:max_lines]
        p_uv, _ = geometry.project(geometry.transform(cloud_to_image, points[pick]), K)
        for i, (a, b) in enumerate(zip(pixels[pick], p_uv, strict=True)):
            if np.all(np.isfinite(b)):
                ax.plot([a[0], b[0] + w], [a[1], b[1]], lw=0.5, color="lime" if inliers[pick[i]] else "red")
    n_in = int(inliers.sum())
    ax.set_title(f"{title}  {n_in} / {len(pixels)} inliers (green), {len(pixels) - n_in} outliers (red)")
    ax.set_xlim(0, 2 * w)
    ax.set_ylim(h, 0)
    ax.axis("off")
    return _save(fig, path)


def mmd(x: np.ndarray, y: np.ndarray) -> float:
    """Squared maximum mean discrepancy (biased estimate) with a Gaussian kernel whose bandwidth is the
    median pairwise distance of the pooled samples. Features are L2-normalised first, as matching sees them."""
    x = _unit(np.asarray(x, dtype=np.float64))
    y = _unit(np.asarray(y, dtype=np.float64))
    z = np.concatenate([x, y])
    d2 = np.maximum(np.sum(z * z, 1)[:, None] + np.sum(z * z, 1)[None] - 2 * z @ z.T, 0.0)
    sigma2 = np.median(d2[np.triu_indices(len(z), 1)]) or 1.0
    k = np.exp(-d2 / sigma2)
    n = len(x)
    return float(k[:n, :n].mean() + k[n:, n:].mean() - 2 * k[:n, n:].mean())


def _unit(a: np.ndarray) -> np.ndarray:
    return a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)


def tsne_figure(
    path, image_features: np.ndarray, point_features: np.ndarray, title: str = "", max_samples: int = 500, seed: int = 0
) -> float:
    """2-D t-SNE of image (blue) and point (orange) features in one embedding; returns their MMD."""
    from sklearn.manifold import TSNE

    plt = _plt()
    rng = np.random.default_rng(seed)
    img = np.asarray(image_features)[rng.permutation(len(image_features))[:max_samples]]
    pts = np.asarray(point_features)[rng.permutation(len(point_features))[:max_samples]]
    value = mmd(img, pts)
    both = _unit(np.concatenate([img, pts]).astype(np.float64))
    emb = TSNE(n_components=2, perplexity=min(30.0, (len(both) - 1) / 3), init="pca", random_state=seed).fit_transform(
        both
    )
    fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
    ax.scatter(emb[: len(img), 0], emb[: len(img), 1], s=4, label=f"image ({len(img)})")
    ax.scatter(emb[len(img) :, 0], emb[len(img) :, 1], s=4, label=f"points ({len(pts)})")
    ax.legend(loc="best")
    ax.set_title(f"{title}  MMD = {value:.4f}".strip())
    ax.set_xticks([])
    ax.set_yticks([])
    _save(fig, path)
    return value


def read_csv(path) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def training_curves(path, train_csv, val_csv) -> Path:
    """Loss terms against step (left) and validation RR / IR of every validation set against step (right)."""
    plt = _plt()
    train, val = read_csv(train_csv), read_csv(val_csv)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    if train:
        steps = np.array([float(r["step"]) for r in train])
        for key in [k for k in train[0] if k.startswith("loss")]:
            vals = np.array([float(r[key]) if r[key] not in ("", "nan") else np.nan for r in train])
            a.plot(steps, _smooth(vals), label=key.replace("loss_", ""), lw=1)
        a.legend(loc="best")
    a.set_xlabel("step")
    a.set_ylabel("loss (moving average)")
    a.grid(alpha=0.3)
    for name in dict.fromkeys(r.get("set") or "val" for r in val):  # validation sets, in log order
        rows = [r for r in val if (r.get("set") or "val") == name]
        val_steps = [float(r["step"]) for r in rows]
        for key, style in (("RR", "-o"), ("IR", "--s")):
            b.plot(val_steps, [float(r[key]) if r[key] else np.nan for r in rows], style, ms=4, label=f"{name} {key}")
    if val:
        b.legend(loc="best")
    b.set_xlabel("step")
    b.set_ylabel("%  (metrics are in percent)")
    b.set_ylim(0, 100)
    b.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def _smooth(v: np.ndarray, window: int = 25) -> np.ndarray:
    """Trailing moving average that ignores NaNs (short runs are left as they are)."""
    if len(v) < 2 * window:
        return v
    out = np.empty_like(v)
    for i in range(len(v)):
        seg = v[max(0, i - window + 1) : i + 1]
        out[i] = np.nanmean(seg) if np.any(np.isfinite(seg)) else np.nan
    return out


def cdf_figure(path, named: dict[str, dict[str, np.ndarray]], labels: dict[str, str], title: str) -> Path:
    """One panel per quantity (``labels``: key -> axis label), one cumulative curve per named set."""
    fig, axes = _plt().subplots(1, len(labels), figsize=(4 * len(labels), 3.6), tight_layout=True)
    for ax, (key, label) in zip(axes, labels.items(), strict=True):
        for name, values in named.items():
            v = np.sort(values[key])
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=name)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share")
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    _plt().close(fig)
    return path


def trajectory_figure(path, estimated: dict, truth: dict, title: str) -> Path:
    """Top (xy) and side (xz) views of the true camera positions and the localizer's; ``estimated`` and
    ``truth`` map a stamp to a 4x4 T_cloud_cam."""
    plt = _plt()
    stamps = sorted(truth)
    gt = np.array([truth[s][:3, 3] for s in stamps]).reshape(-1, 3)
    est = np.array([estimated[s][:3, 3] for s in stamps if s in estimated]).reshape(-1, 3)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    for ax, (i, j, names) in zip(axes, [(0, 1, "xy"), (0, 2, "xz")], strict=True):
        ax.plot(gt[:, i], gt[:, j], "-o", color="tab:green", ms=3, label="ground truth")
        if len(est):
            ax.plot(est[:, i], est[:, j], "x", color="tab:red", ms=6, label="localizer")
        ax.set_xlabel(f"{names[0]} (m)")
        ax.set_ylabel(f"{names[1]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
