"""A damaged bag never goes unnoticed: our writer records the MCAP CRCs (chunks, data section, summary), the
reader checks them (a stored 0 = not computed, so old bags still read), names the damaged byte, and steps
over damaged chunks when told; `ca-i2p replay` stops on a damaged bag (exit 2) or, with --skip-damaged,
scores the intact frames and says what was lost; `ca-i2p bag info` prints what is damaged or truncated."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
from _dds import BAGS
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader

from ca_i2p.cli import main as ca_i2p
from ca_i2p.replay_source import loss_lines, replay_source
from msg_tools.bag_reader import BagReader
from msg_tools.bag_writer import BagWriter
from msg_tools.errors import BagDamagedError, BagTruncatedError
from msg_tools.topics import CLOUD_TOPIC, GT_TOPIC, IMAGE_TOPIC, INFO_TOPIC

SHIPPED = BAGS / "redkitchen_pairs"
TOPICS = (GT_TOPIC, INFO_TOPIC, CLOUD_TOPIC, IMAGE_TOPIC)  # the image last: it closes the frame's chunk (> 1 MiB)


def real_bag(path: Path, frames: int = 2, compression: str = "zstd") -> Path:
    """The first ``frames`` frames of the shipped pairs bag, rewritten by our writer: one chunk a frame."""
    with BagReader(SHIPPED) as src, BagWriter(path, compression) as out:
        for topic in TOPICS:
            info = src.topics[topic]
            out.add_topic(topic, info.msgtype, info.offered_qos[0])
        stamps = sorted({m.log_time_ns for m in src.messages([IMAGE_TOPIC], decode=False)})[:frames]
        by_stamp = {(m.topic, m.log_time_ns): m.msg for m in src.messages(list(TOPICS), decode=False)}
        for t in stamps:
            for topic in TOPICS:
                out.write(topic, t, by_stamp[topic, t])
    return path


def mcap_of(bag: Path) -> Path:
    return bag / f"{bag.name}.mcap"


def chunks(mcap: Path) -> list:
    """The chunk indexes of an .mcap, by the mcap package (not our reader)."""
    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def flip(mcap: Path, at: int) -> None:
    data = bytearray(mcap.read_bytes())
    data[at] ^= 0x10
    mcap.write_bytes(bytes(data))


def flip_in_chunk_data(mcap: Path, k: int) -> int:
    """Flip a byte in the middle of chunk k's (compressed) records; the chunk's file offset."""
    c = chunks(mcap)[k]
    data_start = c.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(c.compression) + 8
    flip(mcap, data_start + c.compressed_size // 2)
    return c.chunk_start_offset


def contents(bag: Path, **kw) -> list:
    with BagReader(bag, **kw) as reader:
        return [(m.topic, m.log_time_ns, bytes(m.msg)) for m in reader.messages(decode=False)]


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> Path:
    return real_bag(tmp_path_factory.mktemp("integrity") / "two")


@pytest.fixture
def bag(written, tmp_path) -> Path:
    """A fresh copy of the written bag, to damage."""
    copy = tmp_path / "two"
    copy.mkdir()
    for p in written.iterdir():
        (copy / p.name).write_bytes(p.read_bytes())
    return copy


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_our_bags_carry_crcs_that_the_mcap_package_validates(tmp_path, compression):
    mcap = mcap_of(real_bag(tmp_path / "b", compression=compression))
    data = mcap.read_bytes()
    index = chunks(mcap)
    assert len(index) == 2  # one chunk a frame
    with open(mcap, "rb") as f:
        records = list(StreamReader(f, validate_crcs=True, emit_chunks=True).records)  # raises on a bad CRC
    stored = [r.uncompressed_crc for r in records if type(r).__name__ == "Chunk"]
    assert len(stored) == 2 and all(stored)
    [data_end] = [r for r in records if type(r).__name__ == "DataEnd"]
    data_end_at = data.rindex(b"\x0f" + struct.pack("<QI", 4, data_end.data_section_crc))
    assert data_end.data_section_crc == zlib.crc32(data[:data_end_at]) != 0  # every byte before DataEnd
    footer_at = len(data) - 8 - 29
    summary_start, _, summary_crc = struct.unpack_from("<QQI", data, footer_at + 9)
    assert summary_crc == zlib.crc32(data[summary_start : footer_at + 25]) != 0
    with BagReader(mcap) as reader:
        [check] = reader.integrity
        assert check.chunks == 2 and check.unchecked == 0 and not reader.damage
        assert check.sections == {"data section": "matches", "summary": "matches"}
    if compression == "none":  # the CRCs are what the mcap package checks: it rejects a flipped record byte
        flip_in_chunk_data(mcap, 1)
        with open(mcap, "rb") as f, pytest.raises(CRCValidationError):
            list(StreamReader(f, validate_crcs=True).records)


def test_bags_without_crcs_still_read(tmp_path, monkeypatch):
    from msg_tools import bag_writer

    monkeypatch.setattr(bag_writer, "fill_crcs", lambda path: None)  # as rosbags' Writer alone: every CRC 0
    old = real_bag(tmp_path / "old", frames=4)
    with BagReader(old) as reader:
        [check] = reader.integrity
        assert check.chunks == 0 and check.unchecked == len(chunks(mcap_of(old))) > 0
        assert check.sections == {"data section": "not recorded", "summary": "not recorded"}
        assert not reader.damage and reader.loss == {}
        assert sum(1 for _ in reader.messages(decode=False)) == reader.message_count > 0


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_flipped_byte_in_a_chunk_names_its_offset_and_skipping_loses_just_that_chunk(tmp_path, compression):
    bag = real_bag(tmp_path / "b", compression=compression)
    full = contents(bag)
    mcap = mcap_of(bag)
    offset = flip_in_chunk_data(mcap, 1)
    with pytest.raises(BagDamagedError, match=re.escape(f"{mcap}: bag damaged at byte {offset}: ")) as err:
        contents(bag)
    assert "4 messages (" in str(err.value) and "--skip-damaged" in str(err.value)
    if compression == "none":  # plain records: only the CRC can tell
        assert "chunk CRC mismatch" in str(err.value)
    with BagReader(bag, skip_damaged=True) as reader:
        got = [(m.topic, m.log_time_ns, bytes(m.msg)) for m in reader.messages(decode=False)]
        loss = reader.loss
    second = max(t for _, t, _ in full)
    assert got == [m for m in full if m[1] != second]  # frame 1's chunk is gone, frame 0 is intact
    assert loss["chunks_skipped"] == 1 and loss["messages_lost"] == 4
    assert loss["messages_lost_by_topic"] == dict.fromkeys(TOPICS, 1)


def test_damage_outside_the_chunks_is_caught_by_the_data_section_crc(bag):
    full = contents(bag)
    mcap = mcap_of(bag)
    first = chunks(mcap)[0]
    flip(mcap, first.chunk_start_offset + first.chunk_length + 9 + 2)  # the message index after chunk 0
    with pytest.raises(
        BagDamagedError,
        match=rf"{re.escape(str(mcap))}: bag damaged between byte 0 and byte \d+: "
        r"the data section's CRC does not match",
    ):
        contents(bag)
    assert contents(bag, skip_damaged=True) == full  # the messages' own chunks are intact
    with BagReader(bag, skip_damaged=True) as reader:
        assert reader.loss["chunks_skipped"] == 0 and reader.loss["messages_lost"] == 0


def test_damage_in_the_summary_is_caught_by_the_summary_crc(bag):
    mcap = mcap_of(bag)
    data = mcap.read_bytes()
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]
    flip(mcap, summary_start + 20)
    with pytest.raises(
        BagDamagedError,
        match=rf"bag damaged between byte {summary_start} and byte \d+: "
        "the summary section's CRC does not match",
    ):
        contents(bag)


def test_bag_info_says_what_is_damaged_or_truncated_and_exits_2(bag, capsys):
    mcap = mcap_of(bag)
    assert ca_i2p(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "Checksums:         two.mcap: 2 chunk CRCs match, 0 not recorded; data section CRC matches" in out
    assert "DAMAGED" not in out
    offset = flip_in_chunk_data(mcap, 1)
    assert ca_i2p(["bag", "info", str(bag)]) == 2  # a script checking a recording sees the damage
    out = capsys.readouterr().out
    assert f"DAMAGED:           {mcap}: bag damaged at byte {offset}: " in out and "Traceback" not in out
    assert "data section CRC MISMATCH" in out and "Count: 2" in out  # the counts the summary records
    mcap.write_bytes(mcap.read_bytes()[: offset + 1000])  # now cut inside the damaged chunk too
    assert ca_i2p(["bag", "info", str(bag)]) == 2
    out = capsys.readouterr().out
    assert "TRUNCATED:         " in out and "after 4 complete messages: the .mcap is truncated" in out
    assert "data section CRC not checked (the file ends early)" in out and "Messages:          4" in out


def test_a_truncated_bag_replays_from_its_complete_messages(bag):
    mcap = mcap_of(bag)
    mcap.write_bytes(mcap.read_bytes()[: chunks(mcap)[1].chunk_start_offset + 1000])
    source = replay_source(bag)
    assert source.path != bag and contents(source.path) == _before_cut(bag)  # frame 0, and the copy is whole
    assert source.loss["truncated"] and source.loss["messages_read"] == 4
    assert "after 4 complete messages" in source.loss["truncation"]
    [line] = loss_lines(source.loss)
    assert line.startswith("  bag      TRUNCATED: read 4 messages; ")


def _before_cut(bag: Path) -> list:
    """The messages a truncated bag yields before BagTruncatedError."""
    got = []
    with pytest.raises(BagTruncatedError), BagReader(bag) as reader:
        got.extend((m.topic, m.log_time_ns, bytes(m.msg)) for m in reader.messages(decode=False))
    return got


def _replay(bag: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "ca_i2p", "replay", str(bag), "--direct", "--plot", str(bag) + ".png"]
    return subprocess.run([*cmd, *extra], capture_output=True, text=True, timeout=300)


def test_replay_stops_on_a_damaged_bag_and_scores_the_intact_frames_with_skip_damaged(bag, tmp_path):
    mcap = mcap_of(bag)
    offset = flip_in_chunk_data(mcap, 1)
    run = _replay(bag)
    assert run.returncode == 2, run.stderr[-2000:]
    assert f"ca-i2p replay: error: {mcap}: bag damaged at byte {offset}: " in run.stderr
    assert "Traceback" not in run.stderr
    out = tmp_path / "summary.json"
    run = _replay(bag, "--skip-damaged", "--json", str(out))
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    assert "frames   played 1" in run.stdout  # frame 1 was in the damaged chunk
    assert "  bag      DAMAGED: skipped 1 chunk(s), lost 4 messages (" in run.stdout
    loss = json.loads(out.read_text())["bag_loss"]
    assert loss["chunks_skipped"] == 1 and loss["messages_lost"] == 4
    assert loss["damage"][0].startswith(f"{mcap}: bag damaged at byte {offset}: ")


def test_a_replay_over_dds_does_not_wait_for_an_image_that_lost_its_partners(tmp_path):
    """A recording cut after an image but before its cloud (what a truncated bag leaves): over DDS the node
    never gets a pair for that image, and the replay must not wait --timeout for its result (it did, exit 1)."""
    from _dds import dds_env, new_domain

    path = tmp_path / "cut"
    with BagReader(SHIPPED) as src, BagWriter(path, "zstd") as out:
        for topic in TOPICS:
            info = src.topics[topic]
            out.add_topic(topic, info.msgtype, info.offered_qos[0])
        stamps = sorted({m.log_time_ns for m in src.messages([IMAGE_TOPIC], decode=False)})[:2]
        by_stamp = {(m.topic, m.log_time_ns): m.msg for m in src.messages(list(TOPICS), decode=False)}
        for t in stamps:
            for topic in TOPICS:
                if not (t == stamps[1] and topic == CLOUD_TOPIC):  # the second image's cloud is lost
                    out.write(topic, t, by_stamp[topic, t])
    cmd = [sys.executable, "-m", "ca_i2p", "replay", str(path), "--fast", "--timeout", "40"]
    cmd += ["--plot", str(tmp_path / "plot.png")]
    run = subprocess.run(cmd, env=dds_env(new_domain()), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-3000:]
    assert "frames   played 2  processed 1" in run.stdout, run.stdout
