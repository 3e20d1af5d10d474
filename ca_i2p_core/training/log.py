"""Append-only CSV logs that survive an interrupt: on resume, rows past the resumed step are dropped
(they were written after the checkpoint that training restarts from)."""

from __future__ import annotations

import csv
from pathlib import Path


class CsvLog:
    def __init__(self, path, fields: list[str], resume_step: int | None = None):
        self.path, self.fields = Path(path), list(fields)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rows = []
        if resume_step is not None and self.path.is_file():
            with open(self.path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(float(r["step"])) <= resume_step]
        with open(self.path, "w", newline="") as f:
            writer = csv.DictWriter(f, self.fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.fields, extrasaction="ignore").writerow(
                {k: _fmt(row.get(k, "")) for k in self.fields}
            )


def _fmt(v):
    return f"{v:.6g}" if isinstance(v, float) else v
