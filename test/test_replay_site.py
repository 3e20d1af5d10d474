"""`ca-i2p replay BAG --map SITE`: the map-mode sample bag's images registered against a site map built from
the same sequence, without DDS and through a real node that loads the site from map_path."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from _dds import BAGS, dds_env, new_domain

from ca_i2p.cli import main as cli


@pytest.fixture(scope="module")
def site(tmp_path_factory, sevenscenes_root):
    out = tmp_path_factory.mktemp("site") / "redkitchen"
    args = ["map", "build", "--out", str(out), "--dataset", "7scenes", "--root", str(sevenscenes_root)]
    assert cli([*args, "--scenes", "redkitchen", "--frames", "560:700", "--quiet"]) == 0
    return out


def _replay(tmp_path, name: str, *extra: str) -> tuple[dict, str]:
    out = tmp_path / f"{name}.json"
    cmd = [sys.executable, "-m", "ca_i2p", "replay", str(BAGS / "redkitchen_map"), "--json", str(out), *extra]
    run = subprocess.run(cmd, env=dds_env(new_domain()), capture_output=True, text=True, timeout=400)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    return json.loads(out.read_text()), run.stdout


@pytest.mark.parametrize("how", [["--direct"], ["--fast"]], ids=["direct", "dds"])
def test_replay_against_a_site_registers_every_frame(site, tmp_path, how):
    summary, stdout = _replay(tmp_path, how[0].strip("-"), "--map", str(site), "--initial-pose", "gt", *how)
    assert f"site {site.name}" in stdout
    assert summary["frames_played"] == 5 and summary["RR"] == 100.0 and summary["wrong_poses"] == 0
    # the appearance source ran (from the frames' timings, or the node's /diagnostics over DDS); CA-I2P did not
    # (site_sources fallback: the keyframe matches gave every pose)
    assert {"appearance_features", "retrieval", "appearance_matching"} <= set(summary["stages_s"])
    assert "image_backbone" not in summary["stages_s"]


@pytest.mark.parametrize("how", [["--direct"], ["--fast"]], ids=["direct", "dds"])
def test_replay_with_odometry_moves_the_prior_between_frames(site, tmp_path, how):
    """Over DDS the odometry goes on /tf (odom -> camera) and the node moves its prior with it."""
    summary, stdout = _replay(
        tmp_path, f"odo_{how[0].strip('-')}", "--map", str(site), "--initial-pose", "gt", "--odometry", "gt-drift", *how
    )
    tracking = summary["tracking"]
    assert tracking["odometry"] and tracking["held_within_pct"] == 100.0 and tracking["refused_by_odometry"] == 0
    assert tracking["time_to_first_fix_s"] == 0.0 and "last fix + odometry" in stdout
    assert summary["RR"] == 100.0 and summary["wrong_poses"] == 0 and tracking["last_prior"] == "odometry"
    # the node ran with the simulated drift's noise model (2 % of the distance: alpha3 = 0.02^2) and fused its fixes
    assert (
        tracking["odometry_model"]["odom_alpha3"] == pytest.approx(4e-4)
        and tracking["odometry_model"]["odometry_fusion"]
    )


def test_replay_against_the_site_cloud_alone_runs_ca_i2p_only(site, tmp_path):
    summary, _ = _replay(tmp_path, "cloud", "--map", str(site / "cloud.ply"), "--direct", "--no-prior")
    assert summary["frames_played"] == 5 and "appearance_features" not in summary["stages_s"]


def test_replay_refuses_a_folder_that_is_not_a_site(tmp_path):
    cmd = [sys.executable, "-m", "ca_i2p", "replay", str(BAGS / "redkitchen_map"), "--map", str(tmp_path)]
    run = subprocess.run(cmd, env=dds_env(new_domain()), capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and str(tmp_path) in run.stderr and "Traceback" not in run.stderr


@pytest.mark.parametrize(
    "spec, message",
    [("wheel", "expected gt-drift or gt-drift:TRANS_PCT:ROT_DEG_PER_M"), ("gt-drift:2:-1", "finite and >= 0")],
)
def test_replay_refuses_an_odometry_it_cannot_make(spec, message):
    cmd = [
        sys.executable,
        "-m",
        "ca_i2p",
        "replay",
        str(BAGS / "redkitchen_map"),
        "--direct",
        "--odometry",
        spec,
    ]
    run = subprocess.run(cmd, env=dds_env(new_domain()), capture_output=True, text=True, timeout=300)
    assert run.returncode == 1 and message in run.stderr and "Traceback" not in run.stderr
