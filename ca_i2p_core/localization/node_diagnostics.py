"""What the localizer node reports on /diagnostics, without ROS.

``FrameStats`` holds what the node's threads count (frames by fate, input rates, latencies, registration
stage times, the last outcome); ``diagnostics_values`` turns a snapshot of it and the core's state into the
key/values; ``Unpaired`` says why images are dropped unpaired; ``level_and_message`` chooses the status
level and the one-line message; ``report`` does all of it for one diagnostics period. The node only wraps
the result in a DiagnosticStatus.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ca_i2p_core.localization.localizer_core import TRACKING, LocalizerCore, Outcome
from ca_i2p_core.localization.map_index import MapStats
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.site_status import site_diagnostics
from ca_i2p_core.localization.stamp_sync import ApproximateSync
from ca_i2p_core.localization.work_queue import Rate
from ca_i2p_core.metrics.report import median_p90
from ca_i2p_core.units import NS_PER_S

# frames_received = localized + failed + dropped + unsynced + reset_discarded once idle (bad_input is part
# of failed); frames_reset_discarded: queued or being registered when ~/reset or a new /initialpose came;
# frames_refused_odometry (part of failed): a pose that disagreed with the odometry since the last fix
STAT_KEYS = (
    "frames_received",
    "frames_localized",
    "frames_failed",
    "frames_dropped",
    "frames_bad_input",
    "frames_reset_discarded",
    "frames_refused_odometry",
)
RATES = ("image", "camera_info", "points", "processed")  # input topics, and frames registered
LATENCY_WINDOW = 100  # frames the latency and stage-time statistics are taken over
FRAME_WORKER, MAP_WORKER = "ca_i2p_registration", "ca_i2p_map"  # the node's worker threads, by name
STOPPED = {  # what /diagnostics says when a worker thread has died
    FRAME_WORKER: "the registration worker thread has stopped: no frame is processed",
    MAP_WORKER: "the map worker thread has stopped: no new map is taken",
}


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus's levels, with its values."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class StatsSnapshot:
    counts: dict[str, int]
    rates: dict[str, float]  # per RATES key, Hz
    latencies: list[float]  # s from image stamp to result, oldest first
    stage_times: list[dict[str, float]]  # the registrar's timings of each frame
    last_outcome: Outcome | None
    success_age_s: float | None  # since the last pose; None: never
    input_age_s: float | None  # since the last image arrived; None: never


class FrameStats:
    """What happened to the frames, shared by the node's threads (the executor counts what arrives, the
    frame worker what became of each frame); a snapshot sees counters and last outcome that agree."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self._clock = clock
        self._lock = threading.Lock()
        self._rates = {k: Rate(clock=clock) for k in RATES}
        self._counts = dict.fromkeys(STAT_KEYS, 0)
        self._latencies: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._stage_times: deque[dict[str, float]] = deque(maxlen=LATENCY_WINDOW)
        self._last_outcome: Outcome | None = None
        self._last_success: float | None = None
        self._last_image: float | None = None

    def reset(self) -> None:
        """A new configuration starts afresh; the input rates go on (they are the topics')."""
        with self._lock:
            self._counts = dict.fromkeys(STAT_KEYS, 0)
            self._latencies.clear()
            self._stage_times.clear()
            self._last_outcome = self._last_success = self._last_image = None

    def count(self, *keys: str) -> None:
        with self._lock:
            for key in keys:
                self._counts[key] += 1

    def tick(self, topic: str) -> None:
        with self._lock:
            self._rates[topic].tick()

    def image_arrived(self) -> None:
        """An image came (input_timeout_s runs from here); it is a frame received, whatever becomes of it."""
        with self._lock:
            self._last_image = self._clock()
            self._counts["frames_received"] += 1

    def record(self, out: Outcome, latency_s: float) -> None:
        """A frame's outcome from the worker, ``latency_s`` after its image stamp."""
        with self._lock:
            self._rates["processed"].tick()
            self._latencies.append(latency_s)
            if not out.bad_input:  # registration stage times of frames that reached the registrar
                self._stage_times.append(out.timings)
            self._counts["frames_bad_input"] += int(out.bad_input)
            self._counts["frames_refused_odometry"] += int(out.kind == "odometry")
            if out.success:
                self._counts["frames_localized"] += 1
                self._last_success = self._clock()
            elif out.discarded:
                self._counts["frames_reset_discarded"] += 1
            else:
                self._counts["frames_failed"] += 1
            self._last_outcome = out

    def snapshot(self) -> StatsSnapshot:
        now = self._clock()
        with self._lock:
            return StatsSnapshot(
                counts=dict(self._counts),
                rates={k: r.hz() for k, r in self._rates.items()},
                latencies=list(self._latencies),
                stage_times=list(self._stage_times),
                last_outcome=self._last_outcome,
                success_age_s=None if self._last_success is None else now - self._last_success,
                input_age_s=None if self._last_image is None else now - self._last_image,
            )


def diagnostics_values(
    core: LocalizerCore,
    p: LocalizerParams,
    snap: StatsSnapshot,
    unsynced: int,
    map_stats: MapStats | None,
    active: bool,
) -> dict[str, str]:
    """The key/values of the node's DiagnosticStatus. ``unsynced``: images the stamp sync dropped unpaired;
    ``map_stats``: the map in use (map mode), None before one was indexed."""
    out, latencies = snap.last_outcome, snap.latencies
    values = {
        "state": core.state,
        "cloud_mode": p.cloud_mode,
        "prior": core.prior_source,
        "mode": out.mode if out else "none",  # how the last frame matched: prior (tracking) or global
        "last_prior": out.prior if out else "none",  # the last frame's prior: odometry when /tf moved it
        **{k: str(v) for k, v in snap.counts.items()},
        "frames_unsynced": str(unsynced),
        "rate_hz": f"{snap.rates['processed']:.2f}",
        "image_rate_hz": f"{snap.rates['image']:.2f}",
        "camera_info_rate_hz": f"{snap.rates['camera_info']:.2f}",
        "points_rate_hz": f"{snap.rates['points']:.2f}",
        "latency_s": f"{latencies[-1]:.3f}" if latencies else "nan",
        "latency_median_s": f"{median_p90(latencies)['median']:.3f}" if latencies else "nan",
        "inliers": str(out.num_inliers) if out else "0",
        "last_success_age_s": "never" if snap.success_age_s is None else f"{snap.success_age_s:.2f}",
        "last_reason": out.reason if out and not out.success else "",
        "last_stamp_ns": str(out.stamp_ns) if out else "0",
    }
    values |= _stage_values(snap.stage_times)
    if core.prior_covariance is not None:  # how well the prior is known (largest position spread)
        values["prior_position_sigma_m"] = f"{np.sqrt(np.max(np.diag(core.prior_covariance)[:3])):.3f}"
    if p.cloud_mode == "map":
        values |= _map_values(core, out, map_stats)
    values["input_age_s"] = "never" if snap.input_age_s is None else f"{snap.input_age_s:.2f}"
    values["active"] = str(active).lower()
    return values


def _stage_values(stage_times: list[dict[str, float]]) -> dict[str, str]:
    """Median and p90 of each registration stage (prepare, backbones, ..., pnp, total) over the frames."""
    values = {}
    for stage in sorted({k for t in stage_times for k in t}):
        times = median_p90([t[stage] for t in stage_times if stage in t])
        values[f"time_{stage}_median_s"] = f"{times['median']:.4f}"
        values[f"time_{stage}_p90_s"] = f"{times['p90']:.4f}"
    return values


def _map_values(core: LocalizerCore, out: Outcome | None, stats: MapStats | None) -> dict[str, str]:
    """Map mode: the map's size and how it was built, a site's keyframes, and how frames without a prior
    are searched."""
    values = {"map_points": str(0 if core.map_points is None else len(core.map_points))}
    if stats is not None:
        values |= {
            "map_source": stats.source or "topic",
            "map_cells": str(stats.cells),
            "map_global_points": str(stats.global_points),
            "map_index_mib": f"{stats.nbytes / 2**20:.1f}",
            "map_load_s": f"{stats.load_s:.3f}",
            "map_build_s": f"{stats.build_s:.3f}",
        }
    values |= site_diagnostics(out, core.keyframes)
    if core.prior is None:
        size = f"its {stats.global_points}-point downsample" if stats is not None else "a subsample"
        values["search"] = f"no prior: registering against the whole map ({size})"
    return values


@dataclass(frozen=True)
class UnpairedImages:
    text: str  # for the diagnostics message
    key: str  # warning throttle key: the partner topics that are too far
    warning: str  # for the log, with how many images were dropped


class Unpaired:
    """Images the stamp sync dropped unpaired since the last look, and why: a partner topic stamped beyond
    sync_slop_s of them (or with nothing queued)."""

    def __init__(self) -> None:
        self._seen = 0  # sync.unsynced at the last look

    def since_last(self, sync: ApproximateSync, sync_slop_s: float) -> UnpairedImages | None:
        """None while images pair (or none was dropped since the last call)."""
        unsynced, last = sync.unsynced, self._seen
        self._seen = unsynced
        far = {t: g for t, g in sync.gaps_ns().items() if g is None or g > sync.slop_ns}
        if unsynced <= last or not far:
            return None
        gaps = ", ".join(f"{t} {'none queued' if g is None else f'{g / NS_PER_S:.3f} s away'}" for t, g in far.items())
        text = f"images do not pair (sync_slop_s {sync_slop_s:g}): nearest {gaps}"
        return UnpairedImages(text, f"unpaired:{','.join(far)}", f"{unsynced - last} images dropped: {text}")


def silent_partners(sync: ApproximateSync) -> list[str]:
    """Partner topics that have sent nothing while more images came than the sync queue holds: images are
    not processed without them."""
    if sync.received[sync.anchor] <= sync.queue_size:
        return []
    return [t for t in sync.others if sync.received[t] == 0]


def stale_age(input_age_s: float | None, input_timeout_s: float) -> float | None:
    """The input's age when it is older than input_timeout_s (0: no timeout), else None."""
    if input_timeout_s and input_age_s is not None and input_age_s > input_timeout_s:
        return input_age_s
    return None


def stopped_workers(workers: Sequence[threading.Thread]) -> list[str]:
    """What /diagnostics says of each worker thread that has died."""
    return [STOPPED[w.name] for w in workers if not w.is_alive()]


def level_and_message(
    state: str, search: str | None, stale_s: float | None, active: bool, unpaired: str, stopped: list[str]
) -> tuple[Level, str]:
    """The status level and message: OK while tracking, else WARN; STALE without images for ``stale_s``;
    WARN when inactive or when images do not pair (``unpaired``, unless already worse); ERROR, naming
    them, when worker threads have ``stopped``. ``search``: how frames without a prior are registered."""
    level = Level.OK if state == TRACKING else Level.WARN
    message = state + (f" ({search})" if search else "")
    if stale_s is not None:
        level, message = Level.STALE, f"{message}; no image for {stale_s:.1f} s"
    if not active:  # a deactivated lifecycle node: configured, subscribed to nothing
        level, message = Level.WARN, f"inactive (lifecycle): no input is processed; {message}"
    if unpaired and level in (Level.OK, Level.WARN):
        level, message = Level.WARN, f"{message}; {unpaired}"
    if stopped:
        level, message = Level.ERROR, "; ".join(stopped)
    return level, message


@dataclass(frozen=True)
class Report:
    level: Level
    message: str
    values: dict[str, str]
    warning: tuple[str, str] | None  # (throttle key, text) for the log: images dropped unpaired


def report(
    core: LocalizerCore,
    p: LocalizerParams,
    snap: StatsSnapshot,
    sync: ApproximateSync,
    unpaired: Unpaired,
    map_stats: MapStats | None,
    active: bool,
    workers: Sequence[threading.Thread],
) -> Report:
    """One period's diagnostics: values, level and message (``unpaired`` remembers what it has reported)."""
    values = diagnostics_values(core, p, snap, sync.unsynced, map_stats, active)
    found = unpaired.since_last(sync, p.sync_slop_s)
    stale_s = stale_age(snap.input_age_s, p.input_timeout_s)
    why = "" if found is None else found.text
    level, message = level_and_message(core.state, values.get("search"), stale_s, active, why, stopped_workers(workers))
    return Report(level, message, values, None if found is None else (found.key, found.warning))
