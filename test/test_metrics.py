"""Metrics on constructed cases from a real pair, the report and its table."""

import numpy as np
import pytest

from ca_i2p_core import geometry as geo
from ca_i2p_core.config import MetricConfig
from ca_i2p_core.data import ground_truth as gt
from ca_i2p_core.data import load_pair
from ca_i2p_core.metrics import aggregate, evaluate_pair, format_table, patch_inlier_ratio, to_json


@pytest.fixture(scope="module")
def pair_and_corr(built_pairs):
    out, records, _ = built_pairs
    r = [r for r in records if r["image_frame"] != r["cloud_frames"][0]][0]
    pair = load_pair(out / "data", r)
    pixels, idx = gt.correspondences(pair.depth, pair.K, pair.points, pair.cloud_to_image, 0.0375, 8.0, 4)
    return pair, pixels.astype(np.float64), pair.points[idx]


def test_ground_truth_pose_and_depth_correspondences(pair_and_corr):
    pair, pixels, points = pair_and_corr
    m = evaluate_pair(pixels, points, pair.cloud_to_image, pair)
    assert m["RR"] and m["RMSE"] == pytest.approx(0.0, abs=1e-9) and m["IR"] == 1.0 and m["FMR"]
    assert m["RRE"] == pytest.approx(0.0, abs=1e-4) and m["RTE"] == pytest.approx(0.0, abs=1e-9)


def test_offset_pose_fails_and_shuffled_correspondences_are_outliers(pair_and_corr):
    pair, pixels, points = pair_and_corr
    off = geo.make_pose(np.eye(3), [0.2, 0, 0]) @ pair.cloud_to_image
    m = evaluate_pair(pixels, points, off, pair)
    assert not m["RR"] and m["RMSE"] == pytest.approx(0.2, abs=1e-6) and m["RTE"] == pytest.approx(0.2, abs=1e-6)
    shuffled = points[np.random.default_rng(0).permutation(len(points))]
    m = evaluate_pair(pixels, shuffled, pair.cloud_to_image, pair)
    assert m["IR"] < 0.05 and not m["FMR"]


def test_pixels_without_depth_are_outliers_and_few_correspondences_fail(pair_and_corr):
    pair, pixels, points = pair_and_corr
    v, u = np.nonzero(pair.depth == 0)
    holes = np.stack([u, v], axis=1)[:10].astype(np.float64)
    m = evaluate_pair(
        np.concatenate([pixels[:10], holes]), np.concatenate([points[:10], points[:10]]), pair.cloud_to_image, pair
    )
    assert m["IR"] == 0.5
    m = evaluate_pair(pixels[:3], points[:3], pair.cloud_to_image, pair)
    assert not m["RR"] and m["RRE"] is None and m["IR"] == 1.0
    assert not evaluate_pair(pixels, points, None, pair)["RR"]
    with pytest.raises(ValueError, match="pixels but"):
        evaluate_pair(pixels[:5], points[:4], pair.cloud_to_image, pair)


def test_patch_inlier_ratio():
    overlap = np.zeros((4, 3))
    overlap[0, 1] = 0.4
    overlap[2, 2] = 0.1
    assert patch_inlier_ratio([[0, 1], [2, 2], [1, 1], [3, 0]], overlap) == 0.5
    assert patch_inlier_ratio(np.zeros((0, 2)), overlap) == 0.0
    with pytest.raises(ValueError, match="outside"):
        patch_inlier_ratio([[4, 0]], overlap)


def _result(scene, ir, rr, rre=1.0, rte=0.05, pir=None):
    return {
        "scene": scene,
        "pair_id": "x",
        "IR": ir,
        "FMR": ir >= MetricConfig().fmr_threshold,
        "RR": rr,
        "RMSE": 0.05 if rr else 0.5,
        "RRE": rre,
        "RTE": rte,
        "PIR": pir,
        "num_correspondences": 10,
    }


def test_aggregate_averages_scenes_then_across(tmp_path):
    results = [
        _result("a", 0.5, True, 2.0, 0.1, 0.4),
        _result("a", 0.0, False, 30.0, 1.0, 0.2),
        _result("b", 0.2, True, 4.0, 0.3, 0.6),
    ] + [_result("b", 0.2, True, 4.0, 0.3, 0.6)] * 2
    rep = aggregate(results)
    assert rep["pairs"] == 5 and rep["per_scene"]["a"]["pairs"] == 2
    a, b = rep["per_scene"]["a"], rep["per_scene"]["b"]
    assert a["IR"] == pytest.approx(25.0) and a["FMR"] == pytest.approx(50.0) and a["RR"] == pytest.approx(50.0)
    assert a["RRE"] == pytest.approx(2.0) and a["RTE"] == pytest.approx(0.1)  # successful pairs only
    assert b["pairs"] == 3 and b["RR"] == pytest.approx(100.0) and b["RRE"] == pytest.approx(4.0)
    assert rep["mean"]["RR"] == pytest.approx(75.0)  # scenes weigh equally
    assert rep["mean"]["PIR"] == pytest.approx((30.0 + 60.0) / 2)
    assert '"per_scene"' in to_json(rep, tmp_path / "r.json") and (tmp_path / "r.json").is_file()
    table = format_table(rep).splitlines()
    assert table[0].split() == ["a", "b", "Mean"]
    assert table[3].split()[:3] == ["RR", "(%)", "50.0"] and table[3].split()[-1] == "75.0"
