"""Mean training loss over a window of steps ending at given steps, one row per run (docs/results.md).

    python tools/loss_windows.py runs/cl_rk_noaug_xfeat runs/cl_rk_noaug_effnet --steps 1000 2000 3250
    python tools/loss_windows.py runs/cl2x_rk_holo --steps 2000 4000 --window 1000 --scene hololens

Reads each run's train_log.csv; a cell is the mean of ``--column`` over the ``--window`` steps up to and
including the step (fewer when the run starts later), blank when the run has not reached the step.
``--scene`` keeps only the steps that drew that scene (train_log.csv's ``scene`` column; logs written
before it existed have none, and give blank cells).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def windows(log: Path, column: str, steps: list[int], window: int, scene: str | None = None) -> list[float | None]:
    with open(log) as f:
        rows = list(csv.DictReader(f))
    last = max((int(r["step"]) for r in rows), default=0)
    picked = {int(r["step"]): float(r[column]) for r in rows if r[column] and scene in (None, r.get("scene"))}
    out: list[float | None] = []
    for end in steps:
        values = [v for s, v in picked.items() if end - window < s <= end]
        out.append(sum(values) / len(values) if values and last >= end else None)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run directories (holding train_log.csv)")
    p.add_argument("--steps", type=int, nargs="+", required=True)
    p.add_argument("--window", type=int, default=250)
    p.add_argument("--column", default="loss_coarse")
    p.add_argument("--scene", help="only the steps that drew this scene (e.g. hololens, redkitchen)")
    args = p.parse_args()
    print(f"| run | {' | '.join(f'{s:,}' for s in args.steps)} |")
    print("|---|" + "---|" * len(args.steps))
    for run in args.runs:
        cells = windows(Path(run) / "train_log.csv", args.column, args.steps, args.window, args.scene)
        print(f"| {Path(run).name} | " + " | ".join("" if c is None else f"{c:.3f}" for c in cells) + " |")


if __name__ == "__main__":
    main()
