"""``ca-i2p bag convert`` (dataset -> rosbag2 MCAP) and ``ca-i2p bag info`` (like ``ros2 bag info``)."""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime

from ca_i2p_core.cli.numbers import positive_float, positive_int
from ca_i2p_core.config import BagConfig
from ca_i2p_core.data.build_pairs import parse_frame_ranges
from ca_i2p_core.units import NS_PER_S
from msg_tools.bag_reader import BagReader
from msg_tools.bag_writer import COMPRESSIONS
from msg_tools.convert import DATASETS, MODES, ConvertOptions, convert


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bag_command", metavar="{convert,info}", required=True)
    c = sub.add_parser("convert", help="write a dataset as a rosbag2 MCAP bag")
    c.add_argument("--dataset", choices=DATASETS, required=True)
    c.add_argument("--root", required=True, help="dataset root (for 'pairs': the build-pairs data folder)")
    c.add_argument("--metadata", help="pairs metadata .pkl (--dataset pairs)")
    c.add_argument("--out", required=True, help="bag directory to create")
    c.add_argument("--frames", help="A:B[,C:D...] frame ranges [A, B), ... (one record range A:B for --dataset pairs)")
    c.add_argument(
        "--stride", type=positive_int, help="an image every K frames (default: 25 in pairs mode, 1 in map mode)"
    )
    c.add_argument(
        "--frame-rate",
        type=positive_float,
        default=BagConfig.frame_rate,
        help=f"Hz the frame indices are stamped at (default {BagConfig.frame_rate:g}, video; keyframe datasets "
        "such as apt0, 0.1-0.5 m apart, want about 1)",
    )
    c.add_argument(
        "--mode",
        choices=MODES,
        default="pairs",
        help="pairs: each image with its own fragment; map: one fused map, then the images",
    )
    c.add_argument("--compression", choices=COMPRESSIONS, default="zstd", help="MCAP chunk compression")
    c.add_argument("--with-depth", action="store_true", help="also write /camera/depth/image_raw (16UC1 mm)")
    c.add_argument(
        "--scene",
        help="7scenes scene (default redkitchen), rgbdv2 scene number (default 1) or "
        "frames-layout scene folder (required)",
    )
    c.add_argument(
        "--sequence", default=None, help="sequence folder (7scenes default seq-01; frames: the scene's only sequence)"
    )
    c.add_argument(
        "--depth-scale",
        type=positive_float,
        default=None,
        help="frames layout: depth PNG units a metre (default 1000, millimetres)",
    )
    c.add_argument("--calibration", default="none", choices=("none", "community"), help="7scenes colour model")
    c.add_argument("--force", action="store_true", help="replace an existing bag at --out")
    c.add_argument("--quiet", action="store_true", help="no progress bars")
    i = sub.add_parser("info", help="topics, types, counts, duration, size and checksums of a bag")
    i.add_argument("bag", help="bag directory or .mcap file")


def _time(ns: int) -> str:
    sec, rest = divmod(int(ns), NS_PER_S)
    text = datetime.fromtimestamp(sec, tz=UTC).strftime("%b %d %Y %H:%M:%S")
    return f"{text}.{rest:09d} UTC ({sec}.{rest:09d})"


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB"):
        if n < 1024:
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n:.1f} GiB"


def _chunk_compression(bag: BagReader) -> str:
    kinds = set().union(*(check.compressions for check in bag.integrity))
    return ", ".join(sorted(kinds)) or ("unknown, the file is truncated" if bag.truncated else "none")


def info_text(bag: BagReader) -> str:
    files = [bag.path.name] if bag.path.is_file() else sorted(p.name for p in bag.path.glob("*.mcap"))
    lines = [
        f"Files:             {', '.join(files)}",
        f"Bag size:          {_size(bag.size_bytes)}",
        "Storage id:        mcap",
        f"Chunk compression: {_chunk_compression(bag)}",
        f"Duration:          {bag.duration_ns / NS_PER_S:.9f}s",
        f"Start:             {_time(bag.start_ns)}",
        f"End:               {_time(bag.end_ns)}",
        f"Messages:          {bag.message_count}",
    ]
    topics = sorted(bag.topics.values(), key=lambda t: t.name)
    width = max((len(t.name) for t in topics), default=0)
    for k, t in enumerate(topics):
        qos = t.offered_qos[0] if t.offered_qos else None
        qos_text = (
            f" | QoS: {qos.reliability.name.lower()}, {qos.durability.name.lower()}, depth {qos.depth}" if qos else ""
        )
        lines.append(
            f"{'Topic information: ' if k == 0 else ' ' * 19}Topic: {t.name:<{width}} | Type: "
            f"{t.msgtype} | Count: {t.count}{qos_text}"
        )
    lines += [f"Checksums:         {check.text()}" for check in bag.integrity]
    lines += [f"DAMAGED:           {damage}" for damage in bag.damage]
    if bag.truncated:
        lines.append(f"TRUNCATED:         {bag.truncation}")
    return "\n".join(lines)


def run(args) -> int:
    try:
        if args.bag_command == "info":
            with BagReader(args.bag) as bag:
                print(info_text(bag))
                # exit 2 on a damaged or truncated bag: a script checking a recording must not take it as good
                return 2 if bag.damage or bag.truncated else 0
        opts = ConvertOptions(
            dataset=args.dataset,
            root=args.root,
            out=args.out,
            metadata=args.metadata,
            frames=parse_frame_ranges(args.frames),
            stride=args.stride,
            mode=args.mode,
            compression=args.compression,
            with_depth=args.with_depth,
            force=args.force,
            scene=args.scene,
            sequence=args.sequence,
            calibration=args.calibration,
            depth_scale=args.depth_scale,
        )
        summary = convert(opts, BagConfig(frame_rate=args.frame_rate), progress=not args.quiet)
    except ValueError as err:  # BagError, DataError, MessageError: all name what is wrong
        print(f"ca-i2p bag {args.bag_command}: error: {err}", file=sys.stderr)
        return 2
    counts = ", ".join(f"{t} {n}" for t, n in summary["counts"].items())
    extra = f", map {summary['map_points']} points" if summary["map_points"] is not None else ""
    print(f"wrote {summary['bag']} ({_size(summary['size_bytes'])}, {summary['seconds']:.1f} s{extra}): {counts}")
    return 0
