"""``ca-i2p register``: one image against one point cloud; prints the pose and its quality.

    ca-i2p register --image frame.color.jpg --intrinsics K.txt --cloud cloud.ply [--checkpoint CKPT] [--json OUT]

Exit status: 0 registered, 1 registration failed (the reason is printed), 2 bad input.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ca_i2p_core import geometry


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", default=None, help="checkpoint .pt (default: the shipped compact M8)")
    p.add_argument("--image", required=True, help="colour or grey image (PNG / JPEG)")
    p.add_argument("--intrinsics", required=True, help="text file with the 3x3 camera matrix K")
    p.add_argument("--cloud", required=True, help="point cloud: .npy (N x 3+), .ply or .pcd (ascii / binary)")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    p.add_argument("--json", default=None, help="write the result as JSON here")


def result_to_dict(res) -> dict:
    T = np.asarray(res.transform, dtype=np.float64)
    out = {
        "success": bool(res.success),
        "reason": res.reason,
        "transform": T.tolist(),
        "num_correspondences": int(res.num_correspondences),
        "num_inliers": int(res.num_inliers),
        "inlier_ratio": float(res.num_inliers / res.num_correspondences) if res.num_correspondences else 0.0,
        "timings_s": {k: float(v) for k, v in res.timings.items()},
        "warnings": list(res.warnings),
    }
    if res.success:
        out["translation"] = T[:3, 3].tolist()
        out["quaternion_wxyz"] = geometry.matrix_to_quat(T[:3, :3]).tolist()
    if res.covariance is not None:
        sd = np.sqrt(np.clip(np.diag(np.asarray(res.covariance)), 0, None))
        out["covariance"] = np.asarray(res.covariance).tolist()
        out["sigma_translation_m"] = sd[:3].tolist()
        out["sigma_rotation_deg"] = np.degrees(sd[3:]).tolist()
    return out


def print_result(d: dict) -> None:
    if not d["success"]:
        print(
            f"registration FAILED: {d['reason']} ({d['num_correspondences']} correspondences, "
            f"{d['num_inliers']} inliers)"
        )
    else:
        print("T_cam_cloud =")
        for row in d["transform"]:
            print("  " + " ".join(f"{v:+.6f}" for v in row))
        print(
            f"translation (m) {np.round(d['translation'], 4).tolist()}  quaternion wxyz "
            f"{np.round(d['quaternion_wxyz'], 5).tolist()}"
        )
        print(
            f"{d['num_inliers']} PnP inliers of {d['num_correspondences']} correspondences "
            f"({100 * d['inlier_ratio']:.1f} %)"
        )
        if "sigma_translation_m" in d:
            print(
                f"1-sigma: position {np.round(d['sigma_translation_m'], 4).tolist()} m, rotation "
                f"{np.round(d['sigma_rotation_deg'], 3).tolist()} deg"
            )
    print("timings (s): " + ", ".join(f"{k} {v:.3f}" for k, v in d["timings_s"].items()))
    for note in d["warnings"]:
        print(f"warning: {note}")


def run(args) -> int:
    from ca_i2p_core.cloud_io import read_cloud
    from ca_i2p_core.data.frames import read_color, read_intrinsics_txt
    from ca_i2p_core.registrar import Registrar

    try:
        image = read_color(Path(args.image))
        K = read_intrinsics_txt(Path(args.intrinsics))
        cloud = read_cloud(args.cloud)
        registrar = Registrar.from_checkpoint(args.checkpoint, device=args.device)
        res = registrar.register(image, K, cloud)
    except ValueError as err:  # CheckpointError / DataError / CloudFormatError / GeometryError are ValueErrors
        print(f"ca-i2p register: {err}", file=sys.stderr)
        return 2
    d = result_to_dict(res)
    print_result(d)
    if args.json:
        from ca_i2p_core.cli import write_json

        if not write_json(args.json, d, "register"):
            return 2
    return 0 if res.success else 1
