"""Write rosbag2 bags: a directory with ``metadata.yaml`` (version 9) and one ``.mcap`` file.

Type hashes (RIHS01) and message definitions come from rosbags' Jazzy type store, so ``ros2 bag``
(Jazzy), Foxglove and rosbags open the bags. ``compression="zstd"`` compresses the MCAP chunks (the
storage-level compression ``ros2 bag record`` uses with MCAP; ``metadata.yaml`` then names no
file/message compression), ``"none"`` writes them plain. Each topic is offered with the QoS given to
``add_topic`` (``ros2 bag play`` republishes with it). rosbags' Writer leaves the MCAP CRCs 0 ("not
computed"); ``fill_crcs`` records them once the file is closed, so a damaged bag is noticed by any reader.
"""

from __future__ import annotations

import shutil
import struct
import zlib
from pathlib import Path
from typing import Literal

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from msg_tools.bag_reader import (
    CHUNK_CRC_AT,
    FOOTER_CRC_AT,
    MCAP_MAGIC,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    chunk_records,
    mcap_file,
    read_records,
    record_head,
)
from msg_tools.errors import BagError
from msg_tools.typestore import TYPESTORE, msgtype_of, serialize

COMPRESSIONS = ("zstd", "none")
# RMW_DURATION_INFINITE as rosbag2 (Jazzy) writes it into metadata.yaml
INFINITE = QosTime(9223372036, 854775807)


def qos(reliable: bool = True, transient_local: bool = False, depth: int = 10) -> Qos:
    """An offered QoS profile: keep-last ``depth``, reliable or best effort, volatile or transient-local."""
    return Qos(
        QosHistory.KEEP_LAST,
        int(depth),
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        INFINITE,
        INFINITE,
        QosLiveliness.AUTOMATIC,
        INFINITE,
        False,
    )


def is_bag_dir(path: Path) -> bool:
    return path.is_dir() and ((path / "metadata.yaml").is_file() or any(path.glob("*.mcap")))


def prepare_output(path, force: bool) -> Path:
    """Refuse an existing output unless ``force``; with ``force`` remove it only if it is a bag."""
    path = Path(path)
    if path.exists():
        if not force:
            raise BagError(f"{path} exists; refusing to overwrite it (pass --force to replace the bag)")
        if not is_bag_dir(path) and not (path.is_dir() and not any(path.iterdir())):
            raise BagError(f"{path} exists and is not a rosbag2 directory; not removing it even with --force")
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


class BagWriter:
    """``with BagWriter(path) as bag: bag.add_topic(...); bag.write(topic, stamp_ns, msg)``.

    ``msg`` may be a rosbags or an rclpy message (or CDR bytes). On an exception inside the ``with``
    block the half-written bag directory is removed.
    """

    def __init__(self, path, compression: str = "zstd", force: bool = False, custom_data: dict | None = None):
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression {compression!r}; expected one of {COMPRESSIONS}")
        self.path = prepare_output(path, force)
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():  # provenance, in metadata.yaml's custom_data
            self._writer.set_custom_data(str(key), str(value))
        self._connections: dict = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc_type is None:
            self._writer.close()
            fill_crcs(mcap_file(self.path))
        else:
            self._writer.abort()
            shutil.rmtree(self.path, ignore_errors=True)
        return False

    def add_topic(self, topic: str, msgtype: str, offered_qos: Qos | None = None) -> None:
        if topic in self._connections:
            raise BagError(f"{self.path}: topic {topic} added twice")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[offered_qos or qos()]
        )
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, msg) -> None:
        if topic not in self._connections:
            raise BagError(f"{self.path}: topic {topic} was not added; added: {sorted(self._connections)}")
        conn = self._connections[topic]
        if isinstance(msg, (bytes, memoryview)):
            data = msg
        else:
            if msgtype_of(msg) != conn.msgtype:
                raise BagError(f"{self.path}: topic {topic} carries {conn.msgtype}, got a {msgtype_of(msg)}")
            data = serialize(msg)
        self._writer.write(conn, int(stamp_ns), data)
        self.counts[topic] += 1


def fill_crcs(path: Path) -> None:
    """Write an .mcap's chunk, data-section and summary CRC32s in place (MCAP spec: a chunk's uncompressed_crc
    over its uncompressed records; DataEnd's data_section_crc over every byte before the DataEnd record; the
    footer's summary_crc from the summary's start through the footer's summary_offset_start). The fields are
    fixed width, so no size or offset changes."""
    with open(path, "r+b") as f:
        crc = zlib.crc32(f.read(len(MCAP_MAGIC)))
        for pos, op, body in read_records(f, str(path)):
            if op == OP_DATA_END:
                _patch(f, pos + 9, crc)
                break
            if op == OP_CHUNK:
                chunk_crc = struct.pack("<I", zlib.crc32(chunk_records(body, str(path))))
                body = body[:CHUNK_CRC_AT] + chunk_crc + body[CHUNK_CRC_AT + 4 :]
                _patch(f, pos + 9 + CHUNK_CRC_AT, chunk_crc)
            crc = zlib.crc32(body, zlib.crc32(record_head(op, body), crc))
        footer = f.seek(-len(MCAP_MAGIC) - FOOTER_CRC_AT - 4, 2)
        op, _, summary_start = struct.unpack("<BQQ", f.read(17))
        if op != OP_FOOTER:
            raise BagError(f"{path}: no MCAP footer where rosbags' Writer puts it (record 0x{op:02x} at byte {footer})")
        summary_start = summary_start or footer
        f.seek(summary_start)
        _patch(f, footer + FOOTER_CRC_AT, zlib.crc32(f.read(footer + FOOTER_CRC_AT - summary_start)))


def _patch(f, at: int, value: int | bytes) -> None:
    """Overwrite 4 bytes at ``at``, keeping the file position."""
    here = f.tell()
    f.seek(at)
    f.write(struct.pack("<I", value) if isinstance(value, int) else value)
    f.seek(here)
