"""node_diagnostics without ROS: the frame counters, the /diagnostics key/values and the level and message
the node publishes, on a clock the test moves."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from ca_i2p_core.localization import node_diagnostics as diag
from ca_i2p_core.localization.localizer_core import Outcome
from ca_i2p_core.localization.map_index import MapStats
from ca_i2p_core.localization.node_diagnostics import Level
from ca_i2p_core.localization.params import LocalizerParams
from ca_i2p_core.localization.stamp_sync import ApproximateSync

S = 1_000_000_000


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _core(state="not_initialized", prior=None, prior_covariance=None, map_points=None, keyframes=None):
    return SimpleNamespace(
        state=state,
        prior_source="none" if prior is None else "last_pose",
        prior=prior,
        prior_covariance=prior_covariance,
        map_points=map_points,
        keyframes=keyframes,
    )


def test_each_outcome_lands_in_exactly_one_counter():
    stats = diag.FrameStats(Clock())
    for _ in range(3):
        stats.image_arrived()
    stats.record(Outcome(1, True, timings={"total": 0.5}), latency_s=0.6)
    stats.record(Outcome(2, False, "odometry disagrees", kind="odometry", timings={"total": 0.4}), latency_s=0.5)
    stats.record(Outcome(3, False, "bad image", bad_input=True, timings={"total": 0.01}), latency_s=0.1)
    stats.record(Outcome(4, False, "reset meanwhile", discarded=True, kind="discarded"), latency_s=0.2)
    stats.count("frames_dropped")
    snap = stats.snapshot()
    assert snap.counts == {
        "frames_received": 3,
        "frames_localized": 1,
        "frames_failed": 2,  # the odometry refusal and the bad input
        "frames_dropped": 1,
        "frames_bad_input": 1,
        "frames_reset_discarded": 1,
        "frames_refused_odometry": 1,
    }
    assert snap.latencies == [0.6, 0.5, 0.1, 0.2] and snap.last_outcome.stamp_ns == 4
    assert [t.get("total") for t in snap.stage_times] == [0.5, 0.4, None]  # bad input never reached the model


def test_ages_and_rates_follow_the_clock_and_a_reset_keeps_the_rates():
    clock = Clock()
    stats = diag.FrameStats(clock)
    assert stats.snapshot().input_age_s is None and stats.snapshot().success_age_s is None
    for _ in range(10):
        stats.tick("image")
    stats.image_arrived()
    stats.record(Outcome(1, True), latency_s=0.1)
    clock.now += 2.5
    snap = stats.snapshot()
    assert snap.input_age_s == pytest.approx(2.5) and snap.success_age_s == pytest.approx(2.5)
    assert snap.rates["image"] == pytest.approx(10 / 5.0) and snap.rates["processed"] == pytest.approx(1 / 5.0)
    stats.reset()
    after = stats.snapshot()
    assert set(after.counts.values()) == {0} and after.last_outcome is None and after.input_age_s is None
    assert after.rates["image"] == pytest.approx(2.0)
    clock.now += 10  # beyond the rate window
    assert stats.snapshot().rates["image"] == 0.0


def _values(core, p, stats=None, map_stats=None, active=True):
    stats = stats or diag.FrameStats(Clock())
    return diag.diagnostics_values(core, p, stats.snapshot(), 7, map_stats, active)


def test_values_before_any_frame_in_scan_mode():
    values = _values(_core(), LocalizerParams(cloud_mode="scan"), active=False)
    assert values["state"] == "not_initialized" and values["cloud_mode"] == "scan" and values["prior"] == "none"
    assert values["frames_unsynced"] == "7" and values["frames_received"] == "0"
    assert (values["latency_s"], values["last_success_age_s"], values["last_stamp_ns"]) == ("nan", "never", "0")
    assert (values["input_age_s"], values["active"]) == ("never", "false")
    assert not any(k.startswith(("map_", "time_", "site_")) for k in values) and "search" not in values
    assert list(values)[-2:] == ["input_age_s", "active"]


def test_values_after_frames_carry_the_last_outcome_and_stage_times():
    stats = diag.FrameStats(Clock())
    for k, total in enumerate((0.2, 0.4, 0.6)):
        stats.record(Outcome(k + 1, True, num_inliers=50, timings={"total": total, "pnp": 0.01}), latency_s=0.3)
    stats.record(Outcome(9, False, "too few inliers", num_inliers=3, timings={"total": 0.5}), latency_s=0.7)
    cov = np.diag([0.04, 0.09, 0.01, 1e-4, 1e-4, 1e-4])
    values = _values(_core("lost", prior=np.eye(4), prior_covariance=cov), LocalizerParams(), stats)
    assert values["last_reason"] == "too few inliers" and values["inliers"] == "3" and values["last_stamp_ns"] == "9"
    assert values["latency_s"] == "0.700" and values["latency_median_s"] == "0.300"
    assert values["time_total_median_s"] == "0.4500" and values["time_pnp_p90_s"] == "0.0100"
    assert values["prior_position_sigma_m"] == "0.300"  # the largest position spread


def test_map_mode_values_say_how_a_frame_without_prior_is_searched():
    p = LocalizerParams(cloud_mode="map")
    empty = _values(_core(), p)
    assert empty["map_points"] == "0" and empty["search"] == "no prior: registering against the whole map (a subsample)"
    stats = MapStats("site.pcd", 1000, 0, 40, 300, 3 * 2**20, 0.25, 0.5)
    values = _values(_core(map_points=np.zeros((1000, 3))), p, map_stats=stats)
    assert values["map_points"] == "1000" and values["map_source"] == "site.pcd" and values["map_index_mib"] == "3.0"
    assert values["search"] == "no prior: registering against the whole map (its 300-point downsample)"
    assert "search" not in _values(_core(prior=np.eye(4), map_points=np.zeros((1000, 3))), p, map_stats=stats)


@pytest.mark.parametrize(
    "state, search, stale_s, active, unpaired, stopped, expected",
    [
        ("tracking", None, None, True, "", [], (Level.OK, "tracking")),
        ("not_initialized", "no prior", None, True, "", [], (Level.WARN, "not_initialized (no prior)")),
        ("lost", None, 3.21, True, "", [], (Level.STALE, "lost; no image for 3.2 s")),
        ("tracking", None, None, False, "", [], (Level.WARN, "inactive (lifecycle): no input is processed; tracking")),
        ("tracking", None, None, True, "images do not pair", [], (Level.WARN, "tracking; images do not pair")),
        ("lost", None, 3.0, True, "images do not pair", [], (Level.STALE, "lost; no image for 3.0 s")),
        (
            "tracking",
            None,
            None,
            True,
            "x",
            ["worker a died", "worker b died"],
            (Level.ERROR, "worker a died; worker b died"),
        ),
    ],
)
def test_level_and_message(state, search, stale_s, active, unpaired, stopped, expected):
    assert diag.level_and_message(state, search, stale_s, active, unpaired, stopped) == expected


def test_stale_only_past_a_nonzero_timeout():
    assert diag.stale_age(None, 2.0) is None
    assert diag.stale_age(1.0, 2.0) is None
    assert diag.stale_age(2.5, 2.0) == 2.5
    assert diag.stale_age(100.0, 0.0) is None  # 0: no timeout


def _sync() -> ApproximateSync:
    return ApproximateSync("image", ["camera_info"], int(0.02 * S), queue_size=3)


def test_unpaired_images_are_reported_once_per_drop_with_the_gap():
    sync, unpaired = _sync(), diag.Unpaired()
    assert unpaired.since_last(sync, 0.02) is None
    for k in range(5):  # camera_info 5 s before each image: nothing pairs, old images fall out of the queue
        sync.add("camera_info", (10 + k) * S - 5 * S, "info")
        sync.add("image", (10 + k) * S, "image")
    found = unpaired.since_last(sync, 0.02)
    assert found.text == "images do not pair (sync_slop_s 0.02): nearest camera_info 5.000 s away", found
    assert found.key == "unpaired:camera_info" and found.warning.startswith("2 images dropped: images do not pair")
    assert unpaired.since_last(sync, 0.02) is None  # nothing new dropped since


def test_silent_partners_only_once_more_images_came_than_the_queue_holds():
    sync = _sync()
    for k in range(3):
        sync.add("image", (10 + k) * S, "image")
    assert diag.silent_partners(sync) == []
    sync.add("image", 13 * S, "image")
    assert diag.silent_partners(sync) == ["camera_info"]


def test_a_dead_worker_makes_the_report_an_error_and_unpaired_images_a_warning():
    sync = _sync()
    for k in range(5):
        sync.add("camera_info", (10 + k) * S - 5 * S, "info")
        sync.add("image", (10 + k) * S, "image")
    dead = threading.Thread(target=lambda: None, name=diag.FRAME_WORKER)
    dead.start()
    dead.join()
    p, snap = LocalizerParams(cloud_mode="scan"), diag.FrameStats(Clock()).snapshot()
    report = diag.report(_core("tracking"), p, snap, sync, diag.Unpaired(), None, True, [dead])
    assert report.level == Level.ERROR and report.message == diag.STOPPED[diag.FRAME_WORKER]
    assert report.warning[0] == "unpaired:camera_info" and report.values["frames_unsynced"] == "2"
    alive = diag.report(_core("tracking"), p, snap, sync, diag.Unpaired(), None, True, [])
    assert alive.level == Level.WARN and alive.message.startswith("tracking; images do not pair")
