"""`ca-i2p replay` on the pairs sample bag: --direct (no DDS) and --fast (a real node over DDS) agree,
and the frame accounting adds up; --record writes the node's outputs beside the ground truth."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from _dds import BAGS, dds_env, new_domain, shipped_checkpoint

KEYS = {
    "frames",
    "frames_played",
    "frames_processed",
    "frames_dropped",
    "frames_failed",
    "RR",
    "rr_rmse_m",
    "wrong_poses",
    "wrong_pose_limits",
    "tracking",
    "RRE",
    "RTE",
    "latency_s",
    "stages_s",
}
POSE = "/ca_i2p_localizer/pose"


def _replay(tmp_path, name: str, *extra: str) -> dict:
    out = tmp_path / f"{name}.json"
    cmd = [
        sys.executable,
        "-m",
        "ca_i2p",
        "replay",
        str(BAGS / "redkitchen_pairs"),
        "--json",
        str(out),
        "--record",
        str(tmp_path / f"{name}_bag"),
        *extra,
    ]
    run = subprocess.run(cmd, env=dds_env(new_domain()), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    assert "frames   played 4" in run.stdout
    return json.loads(out.read_text())


def _poses(bag_dir) -> dict:
    from msg_tools.bag_reader import BagReader
    from msg_tools.poses import pose_to_matrix, stamp_of

    with BagReader(bag_dir) as bag:
        if POSE not in bag.topics:
            return {}
        return {stamp_of(m.msg): pose_to_matrix(m.msg) for m in bag.messages([POSE])}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    return tmp, _replay(tmp, "direct", "--direct"), _replay(tmp, "dds", "--fast")


def test_accounting_adds_up_and_json_has_every_key(runs):
    _, direct, dds = runs
    for summary in (direct, dds):
        assert set(summary) == KEYS and set(summary["latency_s"]) == {"median", "p90"}
        assert summary["frames_played"] == 4
        assert summary["frames_played"] == (
            summary["frames_processed"] + summary["frames_dropped"] + summary["frames_failed"]
        )
        assert summary["frames_dropped"] == 0  # --direct never drops; --fast waits for every result
        frames = summary["frames"]  # one record a frame, in stamp order, adding up to the totals
        assert len(frames) == 4 and [f["stamp_ns"] for f in frames] == sorted(f["stamp_ns"] for f in frames)
        assert sum(f["pose"] for f in frames) == summary["frames_processed"]
        assert 100.0 * sum(f["registered"] for f in frames) / 4 == summary["RR"]
        assert sum(f["wrong"] for f in frames) == summary["wrong_poses"]
        # per-stage times: from the frames' timings (--direct), from the node's /diagnostics (over DDS)
        assert {"prepare", "point_backbone", "pnp", "total"} <= set(summary["stages_s"])
        assert 0 < summary["stages_s"]["pnp"]["median"] < summary["stages_s"]["total"]["median"]
    assert direct["frames_processed"] == dds["frames_processed"]


def test_direct_and_dds_give_the_same_poses(runs):
    tmp, _, _ = runs
    direct, dds = _poses(tmp / "direct_bag"), _poses(tmp / "dds_bag")
    assert set(direct) == set(dds)
    for stamp, T in direct.items():
        np.testing.assert_allclose(dds[stamp][:3, 3], T[:3, 3], atol=1e-3)
        np.testing.assert_allclose(dds[stamp][:3, :3], T[:3, :3], atol=1e-3)


def test_record_holds_outputs_beside_ground_truth_and_a_plot(runs):
    from msg_tools.bag_reader import BagReader

    tmp, _, _ = runs
    for name in ("direct_bag", "dds_bag"):
        with BagReader(tmp / name) as bag:
            topics = bag.topics
        assert topics["/ground_truth/pose"].count == 4
        assert topics["/ca_i2p_localizer/status"].count == 4  # one state per processed frame
        assert (tmp / name / "trajectories.png").stat().st_size > 10_000


def test_replay_is_accurate_with_the_shipped_checkpoint(runs):
    shipped_checkpoint()
    _, direct, dds = runs
    assert direct["RR"] >= 75.0 and dds["RR"] >= 75.0


def test_missing_bag_is_a_clear_error(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "ca_i2p", "replay", str(tmp_path / "nope"), "--direct"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 1 and "no such bag" in run.stderr


def test_initial_pose_gt_seeds_the_prior_the_same_way_direct_and_over_dds(tmp_path):
    """--initial-pose gt: over DDS the replay waits until the node reports the prior from
    /initialpose (or fails); both paths then give the same poses."""
    shipped_checkpoint()
    direct = _replay(tmp_path, "direct_gt", "--direct", "--initial-pose", "gt")
    dds = _replay(tmp_path, "dds_gt", "--fast", "--initial-pose", "gt")
    assert direct["RR"] >= 75.0 and dds["RR"] >= 75.0
    a, b = _poses(tmp_path / "direct_gt_bag"), _poses(tmp_path / "dds_gt_bag")
    assert set(a) == set(b) and a
    for stamp, T in a.items():
        np.testing.assert_allclose(b[stamp][:3, 3], T[:3, 3], atol=1e-3)
