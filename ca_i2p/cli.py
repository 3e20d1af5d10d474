"""The ``ca-i2p`` command: one entry point, one module a subcommand.

Each subcommand module defines ``add_arguments(parser)`` and ``run(args) -> int``. Modules are
imported only when their subcommand runs, so ``ca-i2p build-pairs`` works without ROS or rosbags.
This package sits above every package it dispatches to (test/test_architecture.py reads the module
names below as imports).
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "build-pairs": ("ca_i2p_core.cli.build_pairs", "build image / point-cloud pairs from a dataset"),
    "train": ("ca_i2p_core.cli.train", "train a CA-I2P model"),
    "eval": ("ca_i2p_core.cli.evaluate", "evaluate a checkpoint on a pairs metadata file"),
    "register": ("ca_i2p_core.cli.register", "register one image against one point cloud"),
    "bench": ("ca_i2p.bench", "benchmarks: registration stages, messages, DDS images, node load, map crop"),
    "map": ("ca_i2p.site_map", "build a site map (cloud + keyframes) and show what one holds"),
    "bag": ("msg_tools.cli", "convert datasets to rosbag2 MCAP bags and inspect bags"),
    "replay": ("ca_i2p.replay", "replay a bag through the localization node and score it"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="ca-i2p", description="CA-I2P image-to-point-cloud registration")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    if argv[0] not in SUBCOMMANDS:
        parser.error(f"unknown command {argv[0]!r}; expected one of {', '.join(SUBCOMMANDS)}")
    module = importlib.import_module(SUBCOMMANDS[argv[0]][0])
    if hasattr(module, "main"):  # a command with kinds of its own (bench)
        return module.main(argv[1:])
    sub_parser = argparse.ArgumentParser(prog=f"ca-i2p {argv[0]}", description=SUBCOMMANDS[argv[0]][1])
    module.add_arguments(sub_parser)
    return int(module.run(sub_parser.parse_args(argv[1:])) or 0)


if __name__ == "__main__":
    sys.exit(main())
