"""Scoring a localizer run against ground truth (``ca-i2p replay``), without bags or DDS.

``tracking`` adds what a robot sees: fixes and the pose it holds between them (moved by odometry when
there is one) within ``metric.wrong_pose_m``, time to the first fix, the longest time without one.

A frame counts as registered when the RMSE of its cloud under the estimated vs the true pose is below
``metric.rr_rmse``; RRE / RTE are averaged over registered frames. Frame accounting: every image played
is processed (a pose came back), failed (processed, no pose) or dropped (never processed: superseded by
a newer frame or lost); the three add up to frames_played. ``frames`` has each frame with ground truth
(pose, registered, wrong, RRE / RTE), for tools that ask which views failed (tools/map_coverage.py).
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
    frames: dict[int, dict] = {s: {"stamp_ns": s, "pose": False, "registered": False, "wrong": False} for s in truth}
    for r in processed:
        if r.stamp_ns not in truth or r.T_cloud_cam is None:  # (every processed frame has a pose; narrows the type)
            continue
        t = truth[r.stamp_ns]
        gt, est = geo.invert(t.T_cloud_cam), geo.invert(r.T_cloud_cam)  # T_cam_cloud, as the metrics take
        e_r, e_t = rotation_translation_errors(gt, est)
        moved = float(np.linalg.norm(r.T_cloud_cam[:3, 3] - t.T_cloud_cam[:3, 3]))  # where the camera is said to be
        is_wrong = bool(moved > cfg.wrong_pose_m or e_r > cfg.wrong_pose_deg)
        wrong += is_wrong
        rmse = registration_rmse(t.points, gt, est) if len(t.points) else float("inf")
        registered = bool(rmse < cfg.rr_rmse)
        if registered:
            ok += 1
            rre.append(e_r)
            rte.append(e_t)
        frames[r.stamp_ns].update(pose=True, registered=registered, wrong=is_wrong, RRE=float(e_r), RTE=float(e_t))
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
        "frames": [frames[s] for s in sorted(frames)],  # each frame with ground truth: which to look at
    }


def tracking(
    results: dict[int, Result],
    truth: dict[int, Truth],
    odometry: dict[int, np.ndarray] | None = None,
    cfg: MetricConfig | None = None,
) -> dict:
    """How a robot fares on the frames with ground truth, in time order: fixes within ``wrong_pose_m``, the
    pose it holds at every frame (the fix, else the last fix moved by ``odometry`` (stamp -> T_odom_cam), else
    the last fix as it is) within ``wrong_pose_m``, time to the first fix and the longest time without one."""
    cfg = cfg or MetricConfig()
    stamps = sorted(truth)
    if not stamps:
        return {}
    within = held_within = 0
    fix = None  # (stamp, T_cloud_cam) of the last fix
    fixes = []
    for s in stamps:
        r = results.get(s)
        if r is not None and r.T_cloud_cam is not None:
            fix = (s, r.T_cloud_cam)
            fixes.append(s)
        held = None if fix is None else fix[1]
        if fix is not None and fix[0] != s and odometry and fix[0] in odometry and s in odometry:
            held = fix[1] @ geo.invert(odometry[fix[0]]) @ odometry[s]
        true_centre = truth[s].T_cloud_cam[:3, 3]
        within += bool(
            fix is not None and fix[0] == s and np.linalg.norm(fix[1][:3, 3] - true_centre) <= cfg.wrong_pose_m
        )
        held_within += bool(held is not None and np.linalg.norm(held[:3, 3] - true_centre) <= cfg.wrong_pose_m)
    edges = [stamps[0], *fixes, stamps[-1]]
    return {
        "within_m": cfg.wrong_pose_m,
        "fixes_within_pct": 100.0 * within / len(stamps),
        "held_within_pct": 100.0 * held_within / len(stamps),
        "time_to_first_fix_s": (fixes[0] - stamps[0]) / 1e9 if fixes else None,
        "longest_without_fix_s": max(b - a for a, b in zip(edges[:-1], edges[1:], strict=True)) / 1e9,
        "odometry": bool(odometry),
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
    t = s.get("tracking")
    if t:
        first = "never" if t["time_to_first_fix_s"] is None else f"{t['time_to_first_fix_s']:.1f} s"
        held = "last fix + odometry" if t["odometry"] else "last fix"
        lines.append(
            f"  tracking fixes within {t['within_m']:g} m {t['fixes_within_pct']:.1f} %   pose held within "
            f"{t['within_m']:g} m {t['held_within_pct']:.1f} % ({held})"
        )
        lines.append(
            f"           first fix after {first}   longest without a fix {t['longest_without_fix_s']:.1f} s"
            + (f"   refused by odometry {t['refused_by_odometry']}" if "refused_by_odometry" in t else "")
        )
    if s.get("stages_s"):
        lines.append(
            "  stages   "
            + "  ".join(f"{k} {_num(v['median'], '.3f')}" for k, v in s["stages_s"].items())
            + "   (median s)"
        )
    return "\n".join(lines)
