"""``ca-i2p map build`` / ``ca-i2p map info``: site maps (a fused cloud + the mapping run's keyframes).

ca-i2p map build --out SITE --dataset 7scenes|rgbdv2|frames --root R --scenes S [--sequence Q]
                 [--frames A:B[,C:D...]] [--calibration community]
ca-i2p map build --out SITE --bag BAG [--image-topic T] [--info-topic T] [--depth-topic T]
                 [--pose-topic T | --map-frame F (poses from /tf)]
ca-i2p map info SITE [--verify]
"""

from __future__ import annotations

import argparse
import sys

from ca_i2p_core.cli.numbers import positive_float
from ca_i2p_core.config import AppearanceConfig, DataConfig, SiteConfig
from ca_i2p_core.data.build_pairs import DATASETS, BuildOptions, open_sources, parse_frame_ranges
from ca_i2p_core.data.frames import DataError
from ca_i2p_core.data.sevenscenes import CALIBRATIONS
from ca_i2p_core.site.build import build_site, dataset_frames
from ca_i2p_core.site.format import SiteError
from ca_i2p_core.site.load import load_site

BAG_DEFAULTS = {  # what `ca-i2p bag convert --with-depth` writes
    "image_topic": "/camera/color/image_raw",
    "info_topic": "/camera/color/camera_info",
    "depth_topic": "/camera/depth/image_raw",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="map_command", required=True, metavar="{build,info}")
    b = sub.add_parser("build", help="build a site map folder from posed RGB-D frames")
    b.add_argument("--out", required=True, help="the site folder to write")
    b.add_argument("--dataset", choices=DATASETS, help="a dataset sequence as input (or --bag)")
    b.add_argument("--root", help="dataset root (as for build-pairs)")
    b.add_argument("--scenes", nargs="*", default=[], help="the scene (one)")
    b.add_argument("--sequence", help="the sequence folder (default: the scene's only / first one)")
    b.add_argument("--frames", help="A:B[,C:D...]: frames A <= i < B, ... (default all)")
    b.add_argument("--calibration", default="community", choices=CALIBRATIONS, help="7-Scenes colour model")
    b.add_argument("--bag", help="a rosbag2 recording as input: colour, camera_info, registered depth, poses")
    for name, default in BAG_DEFAULTS.items():
        b.add_argument(f"--{name.replace('_', '-')}", default=default)
    b.add_argument("--pose-topic", help="PoseStamped topic of the camera's pose (default: /tf, map-frame -> camera)")
    b.add_argument(
        "--map-frame",
        default="map",
        help="the map frame: of the /tf poses, or the frame id --pose-topic's poses must carry (default map)",
    )
    s = SiteConfig()
    b.add_argument("--keyframe-translation", type=positive_float, default=s.keyframe_translation_m, help="metres")
    b.add_argument("--keyframe-rotation", type=positive_float, default=s.keyframe_rotation_deg, help="degrees")
    b.add_argument("--force", action="store_true", help="replace an existing site folder")
    b.add_argument("--quiet", action="store_true", help="no progress bars")
    i = sub.add_parser("info", help="what a site map holds")
    i.add_argument("site")
    i.add_argument("--verify", action="store_true", help="recompute the digest over the site's files")


def _dataset_input(args, cfg: SiteConfig):
    if not args.root or len(args.scenes) != 1:
        raise SiteError("--dataset needs --root and one scene (--scenes S)")
    opts = BuildOptions(dataset=args.dataset, root=args.root, out="", scenes=args.scenes, calibration=args.calibration)
    sources = open_sources(opts, DataConfig(max_depth=cfg.max_depth_m))
    if args.sequence:
        sources = [q for q in sources if getattr(q, "sequence", None) == args.sequence]
        if not sources:
            raise SiteError(f"--sequence {args.sequence}: not a sequence of {args.scenes[0]} under {args.root}")
    source = sources[0]
    chosen, frames = dataset_frames(source, parse_frame_ranges(args.frames))
    if not chosen:
        raise SiteError(f"--frames {args.frames}: no frames of {source.scene} there ({source.indices[0]}..)")
    provenance = {
        "input": f"{args.dataset} {source.scene}/{getattr(source, 'sequence', '')} frames {args.frames or 'all'}",
        "calibration": getattr(source, "calibration", "registered"),
    }
    return frames, len(chosen), provenance, "map"


def _bag_input(args):
    from ca_i2p.bag_frames import BagFrames  # rosbags only when a bag is read

    frames = BagFrames(args.bag, args.image_topic, args.info_topic, args.depth_topic, args.pose_topic, args.map_frame)
    topics = f"{args.image_topic}, {args.info_topic}, {args.depth_topic}, {args.pose_topic or '/tf'}"
    return frames, len(frames), {"input": f"bag {args.bag} ({topics})"}


def build(args) -> int:
    cfg = SiteConfig(keyframe_translation_m=args.keyframe_translation, keyframe_rotation_deg=args.keyframe_rotation)
    if bool(args.dataset) == bool(args.bag):
        raise SiteError("give one input: --dataset (with --root, --scenes) or --bag")
    if args.dataset:
        frames, total, provenance, frame_id = _dataset_input(args, cfg)
    else:
        frames, total, provenance = _bag_input(args)
        frame_id = args.map_frame
    provenance["command"] = "ca-i2p map build " + " ".join(sys.argv[3:])
    manifest = build_site(
        frames, args.out, AppearanceConfig(), cfg, provenance, frame_id, args.force, total, not args.quiet
    )
    c = manifest["counts"]
    print(
        f"wrote site {args.out}: {c['keyframes']} keyframes of {c['frames']} frames, {c['cloud_points']} cloud "
        f"points, {c['lifted_features']} lifted features ({manifest['seconds']} s)"
    )
    return 0


def info(args) -> int:
    site = load_site(args.site, AppearanceConfig(), verify=args.verify, log=print)
    m = site.manifest
    print(site.summary())
    print(f"  format     {m['format']} v{m['version']}, units {m.get('units')}, digest {m.get('digest', '')[:16]}")
    print(f"  provenance {m.get('provenance', {}).get('input', '')}")
    rule = m.get("keyframe_rule", {})
    every = f"{rule.get('translation_m')} m or {rule.get('rotation_deg')} deg"
    print(f"  keyframes  every {every} of {m['counts']['frames']} frames")
    lo, hi = site.points.min(axis=0), site.points.max(axis=0)
    print(f"  extent     {(hi - lo).round(2).tolist()} m, from {lo.round(2).tolist()}")
    if args.verify:
        print("  verified   the files match the digest")
    return 0


def run(args) -> int:
    try:
        return build(args) if args.map_command == "build" else info(args)
    except (SiteError, DataError, ValueError) as err:  # names the file / topic and what was expected
        print(f"ca-i2p map {args.map_command}: error: {err}", file=sys.stderr)
        return 2
