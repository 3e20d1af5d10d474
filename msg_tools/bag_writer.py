"""Write rosbag2 bags: a directory with ``metadata.yaml`` (version 9) and one ``.mcap`` file.

Type hashes (RIHS01) and message definitions come from rosbags' Jazzy type store, so ``ros2 bag``
(Jazzy), Foxglove and rosbags open the bags. ``compression="zstd"`` compresses the MCAP chunks (the
storage-level compression ``ros2 bag record`` uses with MCAP; ``metadata.yaml`` then names no
file/message compression), ``"none"`` writes them plain. Each topic is offered with the QoS given to
``add_topic`` (``ros2 bag play`` republishes with it).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Literal

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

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
