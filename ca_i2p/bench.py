"""``ca-i2p bench [KIND] ...``: every benchmark behind one command, each printing a table.

    ca-i2p bench [registration] [--site SITE] [--threads 2] ...   per-stage latency and memory of a registration
    ca-i2p bench messages [--points N]                            numpy <-> ROS message conversion
    ca-i2p bench dds-images [--frames N] [--rate HZ]              640x480 images a best-effort subscriber receives
    ca-i2p bench load [--rate HZ] [--seconds S]                   the node under sustained load over DDS
    ca-i2p bench map-crop [--sizes N ...]                         map mode's per-frame crop against map size

Without a KIND (or with options first) it is ``registration``.
"""

from __future__ import annotations

import argparse
import importlib

KINDS = {
    "registration": ("ca_i2p_core.cli.bench", "per-stage latency and memory of one registration"),
    "messages": ("msg_tools.benchmark", "numpy <-> ROS message conversion and CDR (de)serialization"),
    "dds-images": ("ca_i2p_ros.bench_dds_images", "how many camera images a best-effort subscriber receives"),
    "load": ("ca_i2p_ros.bench_load", "the localizer node under sustained load over real DDS"),
    "map-crop": ("ca_i2p.bench_map_crop", "map mode's per-frame crop: brute force against the voxel index"),
}


def main(argv: list[str]) -> int:
    kind = argv[0] if argv and argv[0] in KINDS else "registration"
    rest = argv[1:] if argv and argv[0] == kind else argv
    module_name, help_text = KINDS[kind]
    module = importlib.import_module(module_name)
    others = ", ".join(k for k in KINDS if k != kind)
    parser = argparse.ArgumentParser(
        prog=f"ca-i2p bench {kind}", description=help_text, epilog=f"other benchmarks: ca-i2p bench {{{others}}}"
    )
    module.add_arguments(parser)
    return int(module.run(parser.parse_args(rest)) or 0)
