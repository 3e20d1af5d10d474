"""Read rosbag2 bags (a directory with metadata.yaml + .mcap, or a bare .mcap file).

``BagReader`` iterates messages by topic and time, decoded to rosbags message objects. A bag whose
``.mcap`` ends mid-record (a recording that was never closed, a copy cut short) is read by a linear
scan of its records instead: every complete message before the cut is yielded, then
``BagTruncatedError`` says where the file ends.
"""

from __future__ import annotations

import contextlib
import io
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zstandard
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import Reader, ReaderError

from msg_tools.errors import BagError, BagTruncatedError, MessageError, MissingTopicError
from msg_tools.typestore import deserialize

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_NAMES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x0B: "statistics",
    0x0C: "metadata",
}


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int
    offered_qos: list = field(default_factory=list)  # rosbags Qos tuples


@dataclass
class BagMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    msg: Any  # rosbags message object, or the CDR bytes with decode=False


def _mcap_file(path: Path) -> Path:
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"{path}: expected one .mcap file in the bag directory, found {len(files)}")
    return files[0]


class _Cut(Exception):
    """Internal: the data ends inside a record; ``op`` and ``partial`` are that record's opcode and bytes."""

    def __init__(self, text: str, op: int | None = None, partial: bytes = b""):
        super().__init__(text)
        self.op, self.partial = op, partial


def _records(stream, where: str) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of the records of a binary stream; _Cut where a record runs past the end."""
    while True:
        pos = stream.tell()
        head = stream.read(9)
        if not head:
            return
        if len(head) < 9:
            raise _Cut(f"{where} ends inside the record header at byte {pos}")
        op, length = struct.unpack("<BQ", head)
        body = stream.read(length)
        if len(body) < length:
            raise _Cut(
                f"{where} ends {length - len(body)} bytes short of the end of the {length}-byte "
                f"{OP_NAMES.get(op, f'0x{op:02x}')} record at byte {pos}",
                op,
                body,
            )
        yield op, body


def _string(body: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4 : pos + 4 + n].decode(), pos + 4 + n


def _decompress(compression: str, data: bytes, size: int, where: str, partial: bool = False) -> bytes:
    """A chunk's records; ``partial``: the chunk is cut short, return what its bytes decode to."""
    if compression == "":
        return data
    if compression == "zstd":
        if partial:
            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    raise BagError(f"{where}: chunk compression {compression!r} is not supported; expected zstd or none")


def _chunk_records(body: bytes, where: str, partial: bool = False) -> bytes:
    usize = struct.unpack_from("<QQQI", body, 0)[2]
    compression, pos = _string(body, 28)
    (csize,) = struct.unpack_from("<Q", body, pos)
    return _decompress(compression, body[pos + 8 : pos + 8 + csize], usize, where, partial)


def scan_mcap(path: Path, channels: dict | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log_time_ns, cdr) of every complete message of an .mcap, in file order.

    Needs no footer or summary. When the file ends inside a record (or without a footer) it raises
    BagTruncatedError after the last complete message. ``channels`` (id -> (topic, msgtype)) is
    filled as channel records appear.
    """
    channels = {} if channels is None else channels
    schemas: dict[int, str] = {}
    count = 0

    def messages(stream, where: str):
        nonlocal count
        try:
            footer = yield from records(stream, where)
        except _Cut as cut:
            # the messages of a chunk cut short are still before the cut: read what it holds
            if cut.op == OP_CHUNK and len(cut.partial) > 40:
                with contextlib.suppress(_Cut, struct.error, UnicodeDecodeError, zstandard.ZstdError):
                    yield from records(io.BytesIO(_chunk_records(cut.partial, where, partial=True)), where)
            raise
        return footer

    def records(stream, where: str):
        nonlocal count
        for op, body in _records(stream, where):
            if op == OP_FOOTER:
                return True
            if op == OP_SCHEMA:
                (sid,) = struct.unpack_from("<H", body, 0)
                schemas[sid] = _string(body, 2)[0]
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", body, 0)
                channels[cid] = (_string(body, 4)[0], schemas.get(sid, ""))
            elif op == OP_MESSAGE:
                cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
                topic, msgtype = channels.get(cid, (f"<channel {cid}>", ""))
                count += 1
                yield topic, msgtype, log_time, body[22:]
            elif op == OP_CHUNK:
                yield from records(io.BytesIO(_chunk_records(body, where)), f"{where}: a chunk of it")
        return False

    with open(path, "rb") as f:
        magic = f.read(8)
        if magic != MCAP_MAGIC:
            raise BagError(f"{path}: not an MCAP file (starts with {magic!r}, expected {MCAP_MAGIC!r})")
        try:
            footer = yield from messages(f, str(path))
        except _Cut as cut:
            raise BagTruncatedError(
                f"{cut}, after {count} complete messages: the .mcap is truncated "
                "(a recording that was not closed, or a copy cut short)"
            ) from None
    if not footer:
        raise BagTruncatedError(
            f"{path}: ends after {count} messages without an MCAP footer: the .mcap "
            "is truncated (a recording that was not closed, or a copy cut short)"
        )


def _ends_with_magic(path: Path) -> bool:
    with open(path, "rb") as f:
        if f.seek(0, 2) < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


def _offered_qos(ext) -> list:
    """The offered QoS profiles of a rosbag2 connection (a rosbag2 reader's connections all carry them)."""
    return list(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else []


class BagReader:
    """``with BagReader(path) as bag: for m in bag.messages(["/camera/color/image_raw"]): ...``

    ``topics`` maps topic -> TopicInfo; ``messages`` yields BagMessage in time order (file order for a
    truncated bag, which is time order for bags written by BagWriter).
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (expected a rosbag2 directory or an .mcap file)")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file() and not any(self.path.glob("*.mcap")):
            raise BagError(
                f"{self.path}: a folder with neither metadata.yaml nor an .mcap file; expected a rosbag2 bag directory"
            )
        self.truncated = False
        self.truncation: str | None = None  # the BagTruncatedError text of a truncated bag
        self._reader: Reader | None = None  # None only for a truncated MCAP file (read by scan_mcap)
        try:
            self._reader = self._open_rosbags(self.path)
        except ReaderError as err:
            mcap = _mcap_file(self.path)
            if _ends_with_magic(mcap):
                if mcap == self.path:
                    raise BagError(f"{self.path}: not a readable rosbag2 MCAP file ({err})") from None
                self._reader = self._open_rosbags(mcap)  # a directory without usable metadata.yaml
            else:
                self.truncated, self._mcap = True, mcap
                self._scan_topics()

    @staticmethod
    def _open_rosbags(path: Path) -> Reader:
        reader = Reader(path)
        reader.open()
        return reader

    def _scan_topics(self) -> None:
        channels: dict[int, tuple[str, str]] = {}
        counts: dict[str, int] = {}
        self._times = []
        try:
            for topic, _, t, _ in scan_mcap(self._mcap, channels):
                counts[topic] = counts.get(topic, 0) + 1
                self._times.append(t)
        except BagTruncatedError as err:
            self.truncation = str(err)
        self._topics = {topic: TopicInfo(topic, msgtype, counts.get(topic, 0)) for topic, msgtype in channels.values()}

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> Literal[False]:
        self.close()
        return False

    def close(self) -> None:
        if self._reader is not None and self._reader.is_open:
            self._reader.close()

    @property
    def _rosbags(self) -> Reader:
        """The rosbags reader of a bag that is not truncated."""
        assert self._reader is not None, "a truncated bag has no rosbags reader"
        return self._reader

    @property
    def topics(self) -> dict[str, TopicInfo]:
        if self.truncated:
            return dict(self._topics)
        return {
            name: TopicInfo(
                name,
                info.msgtype or "",
                info.msgcount,
                _offered_qos(info.connections[0].ext) if info.connections else [],
            )
            for name, info in self._rosbags.topics.items()
        }

    @property
    def message_count(self) -> int:
        return len(self._times) if self.truncated else self._rosbags.message_count

    @property
    def start_ns(self) -> int:
        return (min(self._times) if self._times else 0) if self.truncated else self._rosbags.start_time

    @property
    def end_ns(self) -> int:
        """Time of the last message (inclusive)."""
        return (max(self._times) if self._times else 0) if self.truncated else self._rosbags.end_time - 1

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    @property
    def size_bytes(self) -> int:
        files = [self.path] if self.path.is_file() else [p for p in self.path.iterdir() if p.is_file()]
        return sum(p.stat().st_size for p in files)

    def require(self, topic: str, msgtype: str | None = None) -> TopicInfo:
        """The topic's info, or MissingTopicError / BagError naming the topic, its type and what the bag has."""
        topics = self.topics
        if topic not in topics:
            kind = f" ({msgtype})" if msgtype else ""
            raise MissingTopicError(
                f"{self.path}: no topic {topic}{kind} in the bag; it has "
                f"{', '.join(f'{t} ({i.msgtype})' for t, i in sorted(topics.items())) or 'none'}"
            )
        if msgtype and topics[topic].msgtype != msgtype:
            raise BagError(f"{self.path}: topic {topic} carries {topics[topic].msgtype}, expected {msgtype}")
        return topics[topic]

    def messages(
        self, topics=None, start_ns: int | None = None, stop_ns: int | None = None, decode: bool = True
    ) -> Iterator[BagMessage]:
        """Messages of ``topics`` (all when None) with start_ns <= log time < stop_ns."""
        names = set(self.topics) if topics is None else {self.require(t).name for t in topics}
        start = -1 if start_ns is None else start_ns
        stop = 2**63 if stop_ns is None else stop_ns
        if self.truncated:
            source = ((topic, msgtype, t, raw) for topic, msgtype, t, raw in scan_mcap(self._mcap) if topic in names)
        else:
            conns = [c for c in self._rosbags.connections if c.topic in names]
            source = (
                (c.topic, c.msgtype, t, raw)
                for c, t, raw in (self._rosbags.messages(conns, start_ns, stop_ns) if conns else ())
            )
        for topic, msgtype, t, raw in source:
            if not start <= t < stop:
                continue
            yield BagMessage(topic, msgtype, t, self._decode(raw, msgtype, topic, t) if decode else raw)

    def _decode(self, raw: bytes, msgtype: str, topic: str, t: int):
        try:
            return deserialize(raw, msgtype)
        except MessageError as err:
            raise MessageError(f"{self.path}: message on {topic} at {t} ns: {err}") from None
