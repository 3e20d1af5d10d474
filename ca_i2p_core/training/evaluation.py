"""Registration metrics of a model on metadata records: the same ``Registrar.register`` call as inference
(image, K and cloud only; depth is read for the metrics alone). Shared by validation and ``ca-i2p eval``."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from ca_i2p_core.data import Pair, load_pair
from ca_i2p_core.metrics import aggregate, evaluate_pair, median_p90

if TYPE_CHECKING:
    from ca_i2p_core.registrar import RegistrationResult


@dataclass
class PairOutcome:
    pair: Pair
    result: RegistrationResult
    metrics: dict  # evaluate_pair's dict
    latency_s: float


def spread_subset(records: list, cap: int | None) -> list:
    """At most ``cap`` records, evenly spaced through the list (so a capped validation keeps its spread)."""
    if cap is None or cap <= 0 or len(records) <= cap:
        return list(records)
    return [records[i] for i in np.unique(np.linspace(0, len(records) - 1, cap).round().astype(int))]


def evaluate_records(
    registrar, data_root, records: list, metric_cfg, progress: bool = True, on_pair=None, desc: str = "eval"
) -> tuple[dict, list[PairOutcome]]:
    """Register every record, score it, aggregate. ``on_pair(outcome)`` sees each pair (figures)."""
    outcomes = []
    for record in tqdm(records, desc=desc, disable=not progress, leave=False):
        pair = load_pair(data_root, record)
        start = time.perf_counter()
        result = registrar.register(pair.image, pair.K, pair.points)
        latency = time.perf_counter() - start
        # PIR needs the ground-truth overlap of the very patches register() built (evaluation only: uses depth)
        overlap = registrar.patch_overlap(pair.image, pair.K, pair.points, pair.depth, pair.cloud_to_image)
        metrics = evaluate_pair(
            result.pixels,
            result.points,
            result.transform if result.success else None,
            pair,
            metric_cfg,
            patch_pairs=result.patch_pairs,
            patch_overlap=overlap,
        )
        outcome = PairOutcome(pair, result, metrics, latency)
        outcomes.append(outcome)
        if on_pair is not None:
            on_pair(outcome)
    report = aggregate([o.metrics for o in outcomes])
    report["latency_s"] = median_p90([o.latency_s for o in outcomes])
    return report, outcomes
