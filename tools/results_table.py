"""Markdown rows from `ca-i2p eval --json` reports, for docs/results.md.

    python tools/results_table.py "shipped v1=work/eval/shipped_v1_apt0.json" "M8 stage 3=work/eval/m8_apt0.json"

Each argument is LABEL=REPORT.json; a row per report: label, pairs, IR, FMR, RR, PIR, RRE, RTE
(RRE / RTE are means over registered pairs, '-' when none registered).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

KEYS = ("IR", "FMR", "RR", "PIR", "RRE", "RTE")


def row(label: str, path: str) -> str:
    report = json.loads(Path(path).read_text())
    mean = report["mean"]
    cells = [
        f"{mean[k]:.3f}"
        if k == "RTE" and mean.get(k) is not None
        else f"{mean[k]:.1f}"
        if mean.get(k) is not None
        else "-"
        for k in KEYS
    ]
    return f"| {label} | {report['pairs']} | " + " | ".join(cells) + " |"


def main(args: list[str]) -> int:
    if not args or any("=" not in a for a in args):
        print(__doc__, file=sys.stderr)
        return 2
    print("| model | pairs | IR (%) | FMR (%) | RR (%) | PIR (%) | RRE (deg) | RTE (m) |")
    print("|---|---|---|---|---|---|---|---|")
    for a in args:
        label, path = a.split("=", 1)
        print(row(label, path))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
