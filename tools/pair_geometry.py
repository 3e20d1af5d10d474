"""How far apart a pairs file's image camera and cloud frame are, and a subset with bounded geometry.

    python tools/pair_geometry.py work/pairs_xscene/metadata/{redkitchen_train,apt0,hololens}.pkl \
        --figure docs/figures/pair_geometry.png
    python tools/pair_geometry.py work/pairs_xscene/metadata/apt0.pkl --max-rotation-deg 10 \
        --max-translation-m 0.4 --min-overlap 0.6 --write work/pairs_xscene/metadata/apt0_easy.pkl

Prints, per file, the 10th / 50th / 90th percentiles of the relative rotation (degrees) and translation
(metres) of ``cloud_to_image`` (a fragment lies in its first camera's frame, so this is how far the
image's camera is from the fragment's) and of the pair overlap. Rooms differ here as much as in their
look: a cross-scene number mixes both unless the pairs' geometry is matched (docs/results.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ca_i2p_core.data.pairs import read_metadata, write_metadata
from ca_i2p_core.figures import cdf_figure
from ca_i2p_core.geometry import rotation_angle_deg

LABELS = {"rotation_deg": "rotation (deg)", "translation_m": "translation (m)", "overlap": "overlap"}


def geometry(records: list[dict]) -> dict[str, np.ndarray]:
    T = np.array([r["cloud_to_image"] for r in records], dtype=np.float64)
    return {
        "rotation_deg": np.array([rotation_angle_deg(t[:3, :3]) for t in T]),
        "translation_m": np.linalg.norm(T[:, :3, 3], axis=1),
        "overlap": np.array([float(r["overlap"]) for r in records]),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("metadata", nargs="+", type=Path, help="pairs .pkl files")
    p.add_argument("--max-rotation-deg", type=float, default=np.inf)
    p.add_argument("--max-translation-m", type=float, default=np.inf)
    p.add_argument("--min-overlap", type=float, default=0.0)
    p.add_argument("--write", type=Path, help="write the pairs within the bounds here (one input file only)")
    p.add_argument("--figure", type=Path, help="PNG of the three quantities' cumulative distributions")
    args = p.parse_args()
    if args.write and len(args.metadata) != 1:
        p.error("--write takes one input file")
    print("| pairs file | pairs | rotation (deg) p10 / p50 / p90 | translation (m) | overlap | within bounds |")
    print("|---|---|---|---|---|---|")
    named = {}
    for path in args.metadata:
        records = read_metadata(path)
        g = named[path.stem] = geometry(records)
        keep = (
            (g["rotation_deg"] <= args.max_rotation_deg)
            & (g["translation_m"] <= args.max_translation_m)
            & (g["overlap"] >= args.min_overlap)
        )
        cells = [" / ".join(f"{v:.2f}" for v in np.percentile(g[k], [10, 50, 90])) for k in g]
        print(f"| {path.name} | {len(records)} | {' | '.join(cells)} | {int(keep.sum())} |")
        if args.write:
            write_metadata(args.write, [r for r, k in zip(records, keep, strict=True) if k])
            print(f"wrote {int(keep.sum())} pairs to {args.write}")
    if args.figure:
        cdf_figure(args.figure, named, LABELS, "image camera against its fragment's frame, per pairs file")


if __name__ == "__main__":
    main()
