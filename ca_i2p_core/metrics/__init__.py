"""The paper's registration metrics (IR, FMR, RR, PIR, RRE, RTE) and their per-scene report."""

from ca_i2p_core.metrics.registration import evaluate_pair, patch_inlier_ratio
from ca_i2p_core.metrics.report import aggregate, format_table, median_p90, to_json

__all__ = ["evaluate_pair", "patch_inlier_ratio", "aggregate", "format_table", "median_p90", "to_json"]
