"""Bad input to the CLIs exits 2 with a message that names the file and what was expected, never a
traceback. Real files: the shipped bench pairs."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

from ca_i2p_core.cli.bench import BENCH_PAIRS
from ca_i2p_core.data import read_metadata

IMAGE = BENCH_PAIRS / "data" / "redkitchen" / "seq-01" / "frame-000600.color.jpg"
K_FILE = BENCH_PAIRS / "data" / "redkitchen" / "camera-intrinsics.txt"
CLOUD = BENCH_PAIRS / "data" / "redkitchen" / "seq-01" / "cloud-000625-025f.npy"


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ca_i2p", *args], capture_output=True, text=True, timeout=300)


def _refused(run: subprocess.CompletedProcess, *words: str) -> None:
    assert run.returncode == 2, run.stdout[-1000:] + run.stderr[-2000:]
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    for word in words:
        assert word in run.stderr, run.stderr[-2000:]


def _metadata(tmp_path, **change) -> str:
    record = dict(read_metadata(BENCH_PAIRS / "metadata" / "redkitchen.pkl")[0]) | change
    path = tmp_path / "one.pkl"
    path.write_bytes(pickle.dumps([record]))
    return str(path)


def test_bag_info_on_a_folder_that_is_not_a_bag(tmp_path):
    _refused(_cli("bag", "info", str(tmp_path)), str(tmp_path), "neither metadata.yaml nor an .mcap file")


def test_eval_on_empty_metadata(tmp_path):
    path = tmp_path / "empty.pkl"
    path.write_bytes(pickle.dumps([]))
    _refused(
        _cli("eval", "--data-root", str(BENCH_PAIRS / "data"), "--metadata", str(path), "--no-progress"),
        str(path),
        "holds no pairs",
    )


def test_eval_with_a_wrong_data_root(tmp_path):
    _refused(
        _cli(
            "eval",
            "--data-root",
            str(tmp_path / "nope"),
            "--metadata",
            str(BENCH_PAIRS / "metadata" / "redkitchen.pkl"),
            "--no-progress",
        ),
        "nope",
        "not a folder",
    )


@pytest.mark.parametrize(
    "change, words",
    [
        ({"cloud_file": "redkitchen/seq-01/cloud-missing.npy"}, ["cloud-missing.npy"]),
        ({"overlap": "abc"}, ["overlap"]),
    ],
)
def test_eval_on_a_bad_record(tmp_path, change, words):
    _refused(
        _cli(
            "eval",
            "--data-root",
            str(BENCH_PAIRS / "data"),
            "--metadata",
            _metadata(tmp_path, **change),
            "--no-progress",
        ),
        *words,
    )


def test_register_with_a_ply_of_zero_vertices(tmp_path):
    ply = tmp_path / "zero.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    _refused(
        _cli("register", "--image", str(IMAGE), "--intrinsics", str(K_FILE), "--cloud", str(ply)),
        str(ply),
        "0 vertices",
    )


def test_register_json_to_an_unwritable_path(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    out = blocker / "result.json"  # its parent is a file: cannot be created
    run = _cli(
        "register", "--image", str(IMAGE), "--intrinsics", str(K_FILE), "--cloud", str(CLOUD), "--json", str(out)
    )
    _refused(run, str(out), "cannot write")


@pytest.mark.parametrize(
    "args, option, expected",
    [
        (["replay", "bag", "--rate", "0"], "--rate", "'0': expected a finite number > 0"),
        (["replay", "bag", "--rate", "nan"], "--rate", "'nan': expected a finite number > 0"),
        (["replay", "bag", "--rate", "inf"], "--rate", "'inf': expected a finite number > 0"),
        (["replay", "bag", "--initial-sigma-m", "-1"], "--initial-sigma-m", "expected a finite number >= 0"),
        (["replay", "bag", "--timeout", "0"], "--timeout", "expected a finite number > 0"),
        (["bench", "--runs", "abc"], "--runs", "'abc': expected an integer > 0"),
        (["eval", "--max-pairs", "-3"], "--max-pairs", "expected an integer >= 0"),
        (["bag", "convert", "--out", "x", "--frame-rate", "-1"], "--frame-rate", "expected a finite number > 0"),
        (["map", "build", "--out", "x", "--keyframe-rotation", "nan"], "--keyframe-rotation", "finite number > 0"),
        (["train", "--lr", "0"], "--lr", "expected a finite number > 0"),
    ],
)
def test_numeric_options_out_of_range_are_refused_by_the_parser(args, option, expected):
    _refused(_cli(*args), f"argument {option}: ", expected)
