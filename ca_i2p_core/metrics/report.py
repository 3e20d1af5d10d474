"""Per-scene then across-scene aggregation, the JSON form and a paper-style table.

JSON: ``{"pairs": int, "mean": {"IR", "FMR", "RR", "PIR", "RRE", "RTE"}, "per_scene": {scene: {...}}}``;
IR / FMR / RR / PIR in percent, RRE in degrees and RTE in metres (both over successful pairs only);
a value that no pair defines (no PIR given, no success) is null. Each scene also reports its pair
count under ``pairs``.
"""

from __future__ import annotations

import json

import numpy as np

METRICS = ("IR", "FMR", "RR", "PIR", "RRE", "RTE")
PERCENT = ("IR", "FMR", "RR", "PIR")


def _mean(values) -> float | None:
    values = [float(v) for v in values if v is not None]
    return float(np.mean(values)) if values else None


def median_p90(values) -> dict:
    """{"median", "p90"} of a latency list (None for both when it is empty)."""
    if len(values) == 0:
        return {"median": None, "p90": None}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def scene_metrics(results: list[dict]) -> dict:
    ok = [r for r in results if r["RR"]]
    m = {k: _mean([r[k] for r in results]) for k in ("IR", "FMR", "RR", "PIR")}
    m = {k: None if v is None else 100.0 * v for k, v in m.items()}
    m.update(RRE=_mean([r["RRE"] for r in ok]), RTE=_mean([r["RTE"] for r in ok]), pairs=len(results))
    return m


def aggregate(results: list[dict]) -> dict:
    """Average per scene, then the scene averages (scenes weigh equally, as in the paper)."""
    by_scene: dict[str, list[dict]] = {}
    for r in results:
        by_scene.setdefault(str(r["scene"]), []).append(r)
    per_scene = {s: scene_metrics(rs) for s, rs in sorted(by_scene.items())}
    mean = {k: _mean([m[k] for m in per_scene.values()]) for k in METRICS}
    return {"pairs": len(results), "mean": mean, "per_scene": per_scene}


def to_json(report: dict, path=None) -> str:
    text = json.dumps(report, indent=2)
    if path is not None:
        with open(path, "w") as f:
            f.write(text + "\n")
    return text


def format_table(report: dict, rows=METRICS, title: str | None = None) -> str:
    """Scenes as columns plus Mean; one row a metric (rows nobody defines are left out)."""
    scenes = list(report["per_scene"])
    columns = scenes + ["Mean"]
    values = {**report["per_scene"], "Mean": report["mean"]}
    rows = [r for r in rows if any(values[c].get(r) is not None for c in columns)]
    unit = {"RRE": "RRE (deg)", "RTE": "RTE (m)", **{k: f"{k} (%)" for k in PERCENT}}
    width = max(8, *(len(c) for c in columns))
    fmt = lambda r, v: "-" if v is None else (f"{v:.3f}" if r == "RTE" else f"{v:.1f}")  # noqa: E731
    lines = [title] if title else []
    lines.append(f"{'':10s}" + "".join(f"{c:>{width + 2}s}" for c in columns))
    for r in rows:
        lines.append(f"{unit[r]:10s}" + "".join(f"{fmt(r, values[c].get(r)):>{width + 2}s}" for c in columns))
    lines.append(
        f"{'pairs':10s}" + "".join(f"{values[c].get('pairs', report['pairs']):>{width + 2}d}" for c in columns)
    )
    return "\n".join(lines)
