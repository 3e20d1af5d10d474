"""Scoring a localizer run against ground truth (``ca-i2p replay``), without bags or DDS.

A frame counts as registered when the RMSE of its cloud under the estimated vs the true pose is below
``metric.rr_rmse``; RRE / RTE are averaged over registered frames. Frame accounting: every image played
is processed (a pose came back), failed (processed, no pose) or dropped (never processed: superseded by
a newer frame or lost); the three add up to frames_played.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import MetricConfig
from ca_i2p_core.metrics.registration import registration_rmse, rotation_translation_errors
from ca_i2p_core.metrics.report import median_p90


@dataclass
class Result:
    """What came back for one played frame."""

    stamp_ns: int
    T_cloud_cam: np.ndarray | None = None
    latency_s: float | None = None


@dataclass
class Truth:
    """Ground truth of one frame: the camera's pose in the cloud frame and the cloud its RMSE is taken over."""

    T_cloud_cam: np.ndarray
    points: np.ndarray
    cloud_frame: str


def score(
    results: dict[int, Result],
    truth: dict[int, Truth],
    played: int,
    failed: int,
    cfg: MetricConfig | None = None,
    stage_timings: list[dict] | None = None,
) -> dict:
    """The replay summary; ``stage_timings`` (one registrar timings dict a processed frame) adds per-stage
    median / p90 seconds."""
    cfg = cfg or MetricConfig()
    processed = [r for r in results.values() if r.T_cloud_cam is not None]
    ok, wrong, rre, rte = 0, 0, [], []
    for r in processed:
        if r.stamp_ns not in truth or r.T_cloud_cam is None:  # (every processed frame has a pose; narrows the type)
            continue
        t = truth[r.stamp_ns]
        gt, est = geo.invert(t.T_cloud_cam), geo.invert(r.T_cloud_cam)  # T_cam_cloud, as the metrics take
        e_r, e_t = rotation_translation_errors(gt, est)
        moved = float(np.linalg.norm(r.T_cloud_cam[:3, 3] - t.T_cloud_cam[:3, 3]))  # where the camera is said to be
        wrong += bool(moved > cfg.wrong_pose_m or e_r > cfg.wrong_pose_deg)
        rmse = registration_rmse(t.points, gt, est) if len(t.points) else float("inf")
        if rmse < cfg.rr_rmse:
            ok += 1
            rre.append(e_r)
            rte.append(e_t)
    latencies = [r.latency_s for r in processed if r.latency_s is not None]
    stages = sorted({k for t in stage_timings or [] for k in t})
    return {
        "frames_played": played,
        "frames_processed": len(processed),
        "frames_dropped": played - len(processed) - failed,
        "frames_failed": failed,
        "RR": 100.0 * ok / played if played else 0.0,
        "rr_rmse_m": cfg.rr_rmse,
        "wrong_poses": wrong,  # camera positions off by more than wrong_pose_m, or rotations by wrong_pose_deg
        "wrong_pose_limits": [cfg.wrong_pose_m, cfg.wrong_pose_deg],
        "RRE": float(np.mean(rre)) if rre else None,
        "RTE": float(np.mean(rte)) if rte else None,
        "latency_s": median_p90(latencies),
        "stages_s": {k: median_p90([t[k] for t in stage_timings or [] if k in t]) for k in stages},
    }


def _num(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_summary(s: dict, title: str) -> str:
    lat = s["latency_s"]
    lines = [
        title,
        f"  frames   played {s['frames_played']}  processed {s['frames_processed']}  dropped {s['frames_dropped']}"
        f"  failed {s['frames_failed']}",
        f"  RR (%)   {s['RR']:.1f}      (RMSE < {s['rr_rmse_m']:g} m over the frame's cloud, of the frames played)",
        f"  RRE (deg) {_num(s['RRE'], '.2f')}   RTE (m) {_num(s['RTE'], '.3f')}   (over registered frames)",
        f"  wrong    {s['wrong_poses']} poses published with the camera off by more than "
        f"{s['wrong_pose_limits'][0]:g} m or {s['wrong_pose_limits'][1]:g} deg",
        f"  latency  median {_num(lat['median'], '.3f')} s   p90 {_num(lat['p90'], '.3f')} s",
    ]
    if s.get("stages_s"):
        lines.append(
            "  stages   "
            + "  ".join(f"{k} {_num(v['median'], '.3f')}" for k, v in s["stages_s"].items())
            + "   (median s)"
        )
    return "\n".join(lines)
