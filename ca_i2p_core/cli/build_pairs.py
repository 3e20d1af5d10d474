"""``ca-i2p build-pairs``: raw 7-Scenes / RGB-D Scenes V2 / frames-layout frames -> 2D3D-MATR pair layout."""

from __future__ import annotations

import argparse
import sys

from ca_i2p_core.cli.numbers import non_negative_float, positive_float, positive_int
from ca_i2p_core.config import DataConfig
from ca_i2p_core.data.build_pairs import DATASETS, BuildOptions, build, format_summary, parse_frames
from ca_i2p_core.data.frames import DataError
from ca_i2p_core.data.sevenscenes import CALIBRATIONS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = DataConfig()
    parser.add_argument("--dataset", required=True, choices=DATASETS)
    parser.add_argument(
        "--root",
        required=True,
        help="dataset root (7-Scenes: <root>/<scene>/seq-XX; "
        "RGB-D V2: <root>/imgs, <root>/pc; frames: <root>/<scene>/{camera-intrinsics.txt,<seq>/})",
    )
    parser.add_argument("--out", required=True, help="output folder (metadata/, data/)")
    parser.add_argument(
        "--scenes",
        nargs="*",
        default=[],
        help="scene names (7-Scenes, frames) or numbers (RGB-D V2); default: every scene under --root",
    )
    parser.add_argument(
        "--split", default="all", help="train / test (7-Scenes), train / val / test (RGB-D V2), or all (default)"
    )
    parser.add_argument("--frames", default=None, help="A:B, use only frames A <= i < B for images and fragments")
    parser.add_argument("--frames-per-fragment", type=positive_int, default=d.fragment_frames)
    parser.add_argument("--image-stride", type=positive_int, default=d.image_stride)
    parser.add_argument(
        "--min-overlap",
        type=non_negative_float,
        default=None,
        help=f"default {d.min_overlap_7scenes} (7-Scenes) / {d.min_overlap_rgbdv2} (RGB-D V2) / "
        f"{d.min_overlap_frames} (frames)",
    )
    parser.add_argument("--voxel-size", type=positive_float, default=d.fragment_voxel, help="fragment grid, metres")
    parser.add_argument(
        "--calibration",
        default="none",
        choices=CALIBRATIONS,
        help="7-Scenes colour/depth model: none (K 585 for both, as 2D3D-MATR) or community",
    )
    parser.add_argument(
        "--depth-scale",
        type=positive_float,
        default=None,
        help=f"frames layout: depth PNG units a metre (default {d.frames_depth_scale:g}, millimetres)",
    )
    parser.add_argument("--name", default=None, help="metadata/<name>.pkl (default: the split)")
    parser.add_argument(
        "--appearance",
        action="store_true",
        help="also lift XFeat descriptors onto every fragment's points from its frames that are no pair's image "
        "(the input of point.appearance_input; cloud-...-appearance.npz next to each cloud)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    try:
        frames = parse_frames(args.frames)
    except DataError as err:
        print(f"ca-i2p build-pairs: error: {err}", file=sys.stderr)
        return 2
    opts = BuildOptions(
        dataset=args.dataset,
        root=args.root,
        out=args.out,
        scenes=list(args.scenes),
        split=args.split,
        frames=frames,
        frames_per_fragment=args.frames_per_fragment,
        image_stride=args.image_stride,
        min_overlap=args.min_overlap,
        voxel_size=args.voxel_size,
        calibration=args.calibration,
        depth_scale=args.depth_scale,
        name=args.name,
        appearance=args.appearance,
    )
    try:
        _, summary = build(opts, progress=not args.quiet)
    except DataError as err:  # names the file / option and what was expected
        print(f"ca-i2p build-pairs: error: {err}", file=sys.stderr)
        return 2
    print(format_summary(summary))
    print(f"wrote {args.out}/metadata/{summary['name']}.pkl")
    return 0
