"""Read rosbag2 bags (a directory with metadata.yaml + .mcap, or a bare .mcap file).

``BagReader`` iterates messages by topic and time, decoded to rosbags message objects. Each .mcap is
checked when the bag is opened (``check_mcap``: the CRC32s of its chunks, its data section and its
summary, wherever the writer recorded one; a stored 0 means "not computed", as the MCAP spec says, so
bags written without CRCs still read). Reading a damaged bag raises ``BagDamagedError`` naming the file
and the damaged byte; with ``skip_damaged`` the damaged chunks are stepped over and ``bag.loss`` says
how many chunks and messages were lost. A bag whose ``.mcap`` ends mid-record (a recording that was
never closed, a copy cut short) is read by a linear scan of its records instead: every complete
message before the cut is yielded, then ``BagTruncatedError`` says where the file ends.
"""

from __future__ import annotations

import contextlib
import functools
import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zstandard
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import Reader, ReaderError

from msg_tools.errors import BagDamagedError, BagError, BagTruncatedError, MessageError, MissingTopicError
from msg_tools.typestore import deserialize

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_DATA_END = 0x07, 0x0F
OP_NAMES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x09: "attachment",
    0x0A: "attachment index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata index",
    0x0E: "summary offset",
    0x0F: "data end",
}
CHUNK_CRC_AT = 24  # offset of a chunk body's uncompressed_crc (after three uint64: start, end, size)
FOOTER_CRC_AT = 1 + 8 + 16  # offset of the footer's summary_crc in its record (opcode, length, two uint64)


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


def mcap_files(path: Path) -> list[Path]:
    return [path] if path.is_file() else sorted(path.glob("*.mcap"))


def mcap_file(path: Path) -> Path:
    """The one .mcap of a bag (a bag directory or the file itself)."""
    files = mcap_files(path)
    if len(files) != 1:
        raise BagError(f"{path}: expected one .mcap file in the bag directory, found {len(files)}")
    return files[0]


class _Cut(Exception):
    """Internal: the data ends inside a record; ``op`` and ``partial`` are that record's opcode and bytes."""

    def __init__(self, text: str, pos: int, op: int | None = None, partial: bytes = b""):
        super().__init__(text)
        self.pos, self.op, self.partial = pos, op, partial


def read_records(stream, where: str) -> Iterator[tuple[int, int, bytes]]:
    """(position, opcode, body) of the records of a binary stream; _Cut where a record runs past the end."""
    while True:
        pos = stream.tell()
        head = stream.read(9)
        if not head:
            return
        if len(head) < 9:
            raise _Cut(f"{where} ends inside the record header at byte {pos}", pos)
        op, length = struct.unpack("<BQ", head)
        body = stream.read(length)
        if len(body) < length:
            raise _Cut(
                f"{where} ends {length - len(body)} bytes short of the end of the {length}-byte "
                f"{OP_NAMES.get(op, f'0x{op:02x}')} record at byte {pos}",
                pos,
                op,
                body,
            )
        yield pos, op, body


def record_head(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body))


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


def _chunk_fields(body: bytes) -> tuple[int, int, str, bytes]:
    """(uncompressed size, stored uncompressed CRC, compression, compressed records) of a chunk's body."""
    usize, crc = struct.unpack_from("<QI", body, 16)
    compression, pos = _string(body, 28)
    (csize,) = struct.unpack_from("<Q", body, pos)
    return usize, crc, compression, body[pos + 8 : pos + 8 + csize]


def chunk_records(body: bytes, where: str, partial: bool = False) -> bytes:
    usize, _, compression, data = _chunk_fields(body)
    return _decompress(compression, data, usize, where, partial)


def _definition(op: int, body: bytes, schemas: dict[int, str], channels: dict[int, tuple[str, str]]) -> None:
    """Note a schema (id -> message type) or a channel (id -> (topic, message type)) record."""
    if op == OP_SCHEMA:
        (sid,) = struct.unpack_from("<H", body, 0)
        schemas[sid] = _string(body, 2)[0]
    elif op == OP_CHANNEL:
        cid, sid = struct.unpack_from("<HH", body, 0)
        channels[cid] = (_string(body, 4)[0], schemas.get(sid, ""))


def scan_mcap(
    path: Path, channels: dict | None = None, skip: frozenset[int] = frozenset()
) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log_time_ns, cdr) of every complete message of an .mcap, in file order.

    Needs no footer or summary. When the file ends inside a record (or without a footer) it raises
    BagTruncatedError after the last complete message. ``channels`` (id -> (topic, msgtype)) is
    filled as channel records appear. The chunks at the file offsets in ``skip`` are not read.
    """
    channels = {} if channels is None else channels
    schemas: dict[int, str] = {}
    count = 0

    def messages(stream, where: str):
        nonlocal count
        try:
            footer = yield from records(stream, where, top=True)
        except _Cut as cut:
            # the messages of a chunk cut short are still before the cut: read what it holds
            if cut.op == OP_CHUNK and len(cut.partial) > 40:
                with contextlib.suppress(_Cut, struct.error, UnicodeDecodeError, zstandard.ZstdError):
                    yield from records(io.BytesIO(chunk_records(cut.partial, where, partial=True)), where)
            raise
        return footer

    def records(stream, where: str, top: bool = False):
        nonlocal count
        for pos, op, body in read_records(stream, where):
            if op == OP_FOOTER:
                return True
            _definition(op, body, schemas, channels)
            if op == OP_MESSAGE:
                cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
                topic, msgtype = channels.get(cid, (f"<channel {cid}>", ""))
                count += 1
                yield topic, msgtype, log_time, body[22:]
            elif op == OP_CHUNK and not (top and pos in skip):
                yield from records(io.BytesIO(chunk_records(body, where)), f"{where}: a chunk of it")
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


# --- integrity ----------------------------------------------------------------------------------------------
@dataclass
class Damage:
    """A damaged place of an .mcap, from byte ``offset`` (to ``end`` when the damage cannot be narrowed)."""

    file: Path
    offset: int
    what: str
    kind: Literal["chunk", "data", "summary", "structure"]
    end: int | None = None
    lost: dict[str, int] | None = field(default_factory=dict)  # topic -> messages lost; None: unknown

    @property
    def skippable(self) -> bool:
        """A reader can step over it: a chunk, or damage outside the chunks (whose CRCs all match)."""
        return self.kind != "structure"

    def __str__(self) -> str:
        where = f"at byte {self.offset}" if self.end is None else f"between byte {self.offset} and byte {self.end}"
        text = f"{self.file}: bag damaged {where}: {self.what}"
        return text + (f"; it holds {lost_text(self.lost)}" if self.kind == "chunk" else "")


def lost_text(lost: dict[str, int] | None) -> str:
    """'5 messages (/a 2, /b 3)' of a topic -> count map; None: not known."""
    if lost is None:
        return "an unknown number of messages (no message index follows it)"
    topics = ", ".join(f"{t} {n}" for t, n in sorted(lost.items()))
    return f"{sum(lost.values())} messages" + (f" ({topics})" if topics else "")


@dataclass
class Integrity:
    """What ``check_mcap`` found in one .mcap."""

    file: Path
    chunks: int = 0  # chunks whose CRC matched
    unchecked: int = 0  # chunks stored without a CRC (0), or compressed in a way this reader cannot decode
    sections: dict[str, str] = field(default_factory=dict)  # "data section" / "summary" -> its CRC's state
    damage: list[Damage] = field(default_factory=list)
    channels: dict[int, tuple[str, str]] = field(default_factory=dict)  # every channel record: id -> (topic, type)
    compressions: set[str] = field(default_factory=set)

    def text(self) -> str:
        sections = "; ".join(f"{name} CRC {state}" for name, state in self.sections.items())
        return f"{self.file.name}: {self.chunks} chunk CRCs match, {self.unchecked} not recorded; {sections}"


def _crc_state(stored: int, computed: int) -> str:
    if not stored:
        return "not recorded"
    return "matches" if stored == computed else f"MISMATCH ({_crcs(stored, computed)})"


def _crcs(stored: int, computed: int) -> str:
    return f"recorded 0x{stored:08x}, computed 0x{computed:08x}"


def _chunk_verdict(body: bytes) -> tuple[str, str, bytes | None]:
    """("ok" | "unchecked" | "damaged", what is wrong, the chunk's records when they could be read)."""
    try:
        usize, stored, compression, data = _chunk_fields(body)
    except (struct.error, UnicodeDecodeError):
        return "damaged", "its header does not parse", None
    if compression not in ("", "zstd"):
        return "unchecked", "", None
    try:
        records = _decompress(compression, data, usize, "")
    except zstandard.ZstdError as err:
        return "damaged", f"its {compression} data does not decompress ({err})", None
    if len(records) != usize:
        return "damaged", f"its records are {len(records)} bytes, its header says {usize}", None
    if not stored:
        return "unchecked", "", records
    computed = zlib.crc32(records)
    if computed != stored:
        return "damaged", f"chunk CRC mismatch ({_crcs(stored, computed)} from its records)", None
    return "ok", "", records


def check_mcap(path) -> Integrity:
    """The CRCs of an .mcap, checked by one linear read (cached by path, size and modification time)."""
    path = Path(path)
    stat = path.stat()
    return _check(path, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=8)
def _check(path: Path, size: int, mtime_ns: int) -> Integrity:
    found = Integrity(path)
    schemas: dict[int, str] = {}
    lost: dict[int, dict[int, int]] = {}  # damaged chunk offset -> channel id -> messages (its message index)
    with open(path, "rb") as f:
        magic = f.read(8)
        if magic != MCAP_MAGIC:
            raise BagError(f"{path}: not an MCAP file (starts with {magic!r}, expected {MCAP_MAGIC!r})")
        crc = zlib.crc32(magic)  # the data section CRC covers the file from its first byte (as MCAP writers do)
        in_data, damaged_chunk, footer = True, None, None
        try:
            for pos, op, body in read_records(f, str(path)):
                if op == OP_DATA_END:
                    _data_end(found, struct.unpack_from("<I", body)[0], crc, pos)
                    in_data = False
                elif in_data:
                    crc = zlib.crc32(body, zlib.crc32(record_head(op, body), crc))
                _definition(op, body, schemas, found.channels)
                if op == OP_CHUNK:
                    damaged_chunk = _check_chunk(found, pos, body, schemas)
                elif op == OP_MESSAGE_INDEX and damaged_chunk is not None:
                    cid, length = struct.unpack_from("<HI", body)
                    counts = lost.setdefault(damaged_chunk, {})
                    counts[cid] = counts.get(cid, 0) + length // 16  # 16 bytes (time, offset) a message
                elif op == OP_FOOTER:
                    footer = pos, body
                    break  # the closing magic follows
        except _Cut as cut:
            if _ends_with_magic(path):  # a complete file whose record lengths no longer add up
                what = f"{cut}; the records after it cannot be read"
                found.damage.append(Damage(path, cut.pos, what, "structure", lost=None))
            found.sections.setdefault("data section", "not checked (the file ends early)")
        if footer is not None:
            _check_summary(found, f, *footer)
    for d in found.damage:
        if d.kind == "chunk" and d.offset in lost:
            d.lost = {}
            for cid, n in lost[d.offset].items():
                topic = found.channels.get(cid, (f"<channel {cid}>", ""))[0]
                d.lost[topic] = d.lost.get(topic, 0) + n
    return found


def _check_chunk(found: Integrity, pos: int, body: bytes, schemas: dict) -> int | None:
    """Check one chunk; its offset when damaged (its message index records follow it)."""
    verdict, what, records = _chunk_verdict(body)
    with contextlib.suppress(struct.error, UnicodeDecodeError):
        found.compressions.add(_chunk_fields(body)[2] or "none")
    if records is not None:
        with contextlib.suppress(_Cut, struct.error, UnicodeDecodeError):
            for _, op, inner in read_records(io.BytesIO(records), ""):
                _definition(op, inner, schemas, found.channels)
    if verdict == "damaged":
        found.damage.append(Damage(found.file, pos, what, "chunk", lost=None))
        return pos
    found.chunks += verdict == "ok"
    found.unchecked += verdict == "unchecked"
    return None


def _data_end(found: Integrity, stored: int, computed: int, pos: int) -> None:
    found.sections["data section"] = _crc_state(stored, computed)
    if stored and stored != computed and not any(d.kind == "chunk" for d in found.damage):
        what = (
            f"the data section's CRC does not match ({_crcs(stored, computed)}) though every chunk's does: the "
            "damage is outside the chunks' records (a chunk header, a message index); the messages are intact"
        )
        found.damage.append(Damage(found.file, 0, what, "data", end=pos))


def _check_summary(found: Integrity, f, pos: int, body: bytes) -> None:
    """The footer's summary CRC: from the summary's start through the footer's summary_offset_start."""
    summary_start, _, stored = struct.unpack_from("<QQI", body)
    start = summary_start or pos
    f.seek(start)
    computed = zlib.crc32(f.read(pos + FOOTER_CRC_AT - start))
    found.sections["summary"] = _crc_state(stored, computed)
    if stored and stored != computed:
        what = f"the summary section's CRC does not match ({_crcs(stored, computed)})"
        found.damage.append(Damage(found.file, start, what, "summary", end=pos + FOOTER_CRC_AT))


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
    truncated bag, or a damaged one read with ``skip_damaged``: time order for bags written by BagWriter).
    ``integrity`` holds the check of each .mcap; ``damage`` lists what is damaged, ``loss`` what cannot be read.
    """

    def __init__(self, path, skip_damaged: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (expected a rosbag2 directory or an .mcap file)")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file() and not any(self.path.glob("*.mcap")):
            raise BagError(
                f"{self.path}: a folder with neither metadata.yaml nor an .mcap file; expected a rosbag2 bag directory"
            )
        self.skip_damaged = skip_damaged
        self.integrity = [check_mcap(p) for p in mcap_files(self.path)]
        self.damage = [d for check in self.integrity for d in check.damage]
        self.truncated = False
        self.truncation: str | None = None  # the BagTruncatedError text of a truncated bag
        self._reader: Reader | None = None  # None for an MCAP file rosbags cannot open (read by scan_mcap)
        try:
            self._reader = self._open_rosbags(self.path)
        except ReaderError as err:
            mcap = mcap_file(self.path)
            self.truncated = not _ends_with_magic(mcap)
            if not self.truncated and not self.damage:
                if mcap == self.path:
                    raise BagError(f"{self.path}: not a readable rosbag2 MCAP file ({err})") from None
                self._reader = self._open_rosbags(mcap)  # a directory without usable metadata.yaml
            else:
                self._mcap = mcap
                self._scan_topics()

    @staticmethod
    def _open_rosbags(path: Path) -> Reader:
        reader = Reader(path)
        reader.open()
        return reader

    def _scan(self, channels: dict[int, tuple[str, str]] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """scan_mcap of the bag's one .mcap, stepping over its damaged chunks; ``channels`` is filled."""
        check = check_mcap(mcap_file(self.path))
        skip = frozenset(d.offset for d in check.damage if d.kind == "chunk")
        channels = {} if channels is None else channels
        channels.update(check.channels)  # every channel record the check saw: a damaged chunk's are in the summary
        return scan_mcap(check.file, channels, skip)

    def _scan_topics(self) -> None:
        channels: dict[int, tuple[str, str]] = {}
        counts: dict[str, int] = {}
        self._times = []
        try:
            for topic, _, t, _ in self._scan(channels):
                counts[topic] = counts.get(topic, 0) + 1
                self._times.append(t)
        except BagTruncatedError as err:
            self.truncation = str(err)
        self._topics = {topic: TopicInfo(topic, msgtype, counts.get(topic, 0)) for topic, msgtype in channels.values()}

    def verify(self) -> None:
        """BagDamagedError naming the file and the first damaged byte, unless ``skip_damaged`` can step over it."""
        if not self.damage or (self.skip_damaged and all(d.skippable for d in self.damage)):
            return
        first = self.damage[0] if not self.skip_damaged else next(d for d in self.damage if not d.skippable)
        more = [d for d in self.damage if d is not first]
        text = str(first) + (f"; damaged too: {'; '.join(str(d) for d in more)}" if more else "")
        if self.skip_damaged:
            raise BagDamagedError(f"{text}; the records after it cannot be stepped over")
        raise BagDamagedError(
            f"{text}. Read it with skip_damaged (ca-i2p replay --skip-damaged) to step over the damaged chunks"
        )

    @property
    def loss(self) -> dict:
        """What of the bag cannot be read (``{}`` for an intact bag): damaged chunks and their messages (None:
        unknown), or the truncation."""
        out: dict = {}
        if self.damage:
            lost = [d.lost for d in self.damage if d.kind == "chunk"]
            by_topic: dict[str, int] = {}
            for counts in lost:
                for topic, n in (counts or {}).items():
                    by_topic[topic] = by_topic.get(topic, 0) + n
            out |= {
                "damage": [str(d) for d in self.damage],
                "chunks_skipped": len(lost),
                "messages_lost": None if None in lost else sum(by_topic.values()),
                "messages_lost_by_topic": by_topic,
            }
        if self.truncated:
            out |= {"truncated": True, "truncation": self.truncation, "messages_read": self.message_count}
        return out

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
        """The rosbags reader of a bag rosbags can open."""
        assert self._reader is not None, "a bag read by scan_mcap has no rosbags reader"
        return self._reader

    @property
    def topics(self) -> dict[str, TopicInfo]:
        if self._reader is None:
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
        return len(self._times) if self._reader is None else self._rosbags.message_count

    @property
    def start_ns(self) -> int:
        return (min(self._times) if self._times else 0) if self._reader is None else self._rosbags.start_time

    @property
    def end_ns(self) -> int:
        """Time of the last message (inclusive)."""
        return (max(self._times) if self._times else 0) if self._reader is None else self._rosbags.end_time - 1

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
        """Messages of ``topics`` (all when None) with start_ns <= log time < stop_ns; BagDamagedError first
        when the bag is damaged (see ``verify``)."""
        self.verify()
        names = set(self.topics) if topics is None else {self.require(t).name for t in topics}
        start = -1 if start_ns is None else start_ns
        stop = 2**63 if stop_ns is None else stop_ns
        if self._reader is None or self.damage:  # rosbags would read the damaged chunks
            source = ((topic, msgtype, t, raw) for topic, msgtype, t, raw in self._scan() if topic in names)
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
