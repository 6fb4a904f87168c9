"""rosbag2 directories (MCAP or sqlite3) read and written with ``rosbags``: the one bag module.

The venv has no ``ros2 bag`` (rosbag2 is not on PyPI); ``rosbags`` reads and writes the same
format. Messages come back as rosbags dataclasses with the fields of the .msg
(``msg.header.stamp.sec``, ...), so :mod:`softarm_ros.stamps` reads their stamps. No rclpy: the
identification reads and its tests write bags without ROS.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from .contract import QOS_DEPTHS
from .stamps import nanoseconds_to_seconds

WRITER_VERSION: Final = 9  # the rosbag2 metadata version Jazzy writes


class BagError(ValueError):
    """A bag that cannot be read: the message names the file and what rosbags said."""


def _unreadable(path: str | Path, exc: Exception) -> BagError:
    # rosbags' messages may span lines; a caller prints one line per error.
    return BagError(f"{path}: unreadable bag ({type(exc).__name__}: {' '.join(str(exc).split())})")


def _decode_errors() -> tuple[type[Exception], ...]:
    """What a corrupt bag raises from rosbags: its own errors, and the struct, zlib, EOF, key, index,
    value (text decoding included) and OS errors its readers and CDR decoder let through from
    damaged bytes."""
    import struct
    import zlib

    from rosbags.rosbag2 import ReaderError
    from rosbags.serde import SerdeError

    return (ReaderError, SerdeError, struct.error, zlib.error, EOFError, KeyError, IndexError, ValueError, OSError)


def typestore() -> Any:
    """The rosbags type store of the Jazzy message definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def offered_qos() -> list[Any]:
    """The offered QoS a bag records per connection: what every publisher of the graph offers
    (contract.TOPIC_QOS: reliable, volatile, keep-last), so ``ros2 bag play`` replays with it."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return [
        Qos(
            QosHistory.KEEP_LAST,
            QOS_DEPTHS["TOPIC_QOS"],
            QosReliability.RELIABLE,
            QosDurability.VOLATILE,
            zero,
            zero,
            QosLiveliness.AUTOMATIC,
            zero,
            False,
        )
    ]


@dataclass(frozen=True)
class BagInfo:
    """What a bag's metadata says: (topic, type, count) per topic and type, sorted; bag times in ns
    (None for an empty bag)."""

    topics: tuple[tuple[str, str, int], ...]
    messages: int
    start_ns: int | None
    end_ns: int | None
    duration_ns: int

    @property
    def duration_s(self) -> float:
        return nanoseconds_to_seconds(self.duration_ns)

    def types(self) -> dict[str, set[str]]:
        """{topic: the message types recorded under it}."""
        out: dict[str, set[str]] = {}
        for topic, msgtype, _ in self.topics:
            out.setdefault(topic, set()).add(msgtype)
        return out


def bag_info(path: str | Path) -> BagInfo:
    """The metadata of the rosbag2 directory ``path``; BagError for what is not one."""
    try:
        return _bag_info(path)
    except _decode_errors() as exc:
        raise _unreadable(path, exc) from exc


def _bag_info(path: str | Path) -> BagInfo:
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        counts: dict[tuple[str, str], int] = {}
        for c in reader.connections:
            counts[(c.topic, c.msgtype)] = counts.get((c.topic, c.msgtype), 0) + c.msgcount
        empty = reader.message_count == 0
        return BagInfo(
            tuple(sorted((t, ty, n) for (t, ty), n in counts.items())),
            reader.message_count,
            None if empty else reader.start_time,
            None if empty else reader.end_time,
            0 if empty else reader.duration,
        )


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """{topic: [(bag timestamp ns, deserialised message), ...]} of the given topics (None: all),
    each in bag order; a wanted topic the bag has no connection for is left out. BagError for a
    bag that cannot be read or decoded."""
    try:
        return _read_bag(path, topics)
    except _decode_errors() as exc:
        raise _unreadable(path, exc) from exc


def _read_bag(path: str | Path, topics: Iterable[str] | None) -> dict[str, list[tuple[int, Any]]]:
    from rosbags.rosbag2 import Reader

    store = typestore()
    wanted = None if topics is None else set(topics)
    out: dict[str, list[tuple[int, Any]]] = {}
    with Reader(path) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for c in conns:
            out.setdefault(c.topic, [])
        if not conns:  # rosbags reads every connection for an empty list
            return out
        for conn, timestamp, raw in reader.messages(connections=conns):
            out[conn.topic].append((timestamp, store.deserialize_cdr(raw, conn.msgtype)))
    return out


class BagWriter:
    """A new MCAP rosbag2 directory at ``path``: connections per topic, then raw CDR messages
    under bag timestamps (ns). ``close()`` (or leaving the ``with`` block) finishes it."""

    def __init__(self, path: str | Path) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.store = typestore()
        self._writer = Writer(Path(path), version=WRITER_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()

    def add_topic(self, topic: str, msgtype: str) -> Any:
        """A connection for ``topic`` of ``msgtype`` (e.g. 'geometry_msgs/msg/PoseStamped')."""
        return self._writer.add_connection(topic, msgtype, typestore=self.store, offered_qos_profiles=offered_qos())

    def write(self, connection: Any, timestamp_ns: int, raw: bytes) -> None:
        self._writer.write(connection, timestamp_ns, raw)

    def write_message(self, connection: Any, timestamp_ns: int, message: Any) -> None:
        """A rosbags message (``self.store.types[...]``), serialised to CDR."""
        self.write(connection, timestamp_ns, self.store.serialize_cdr(message, connection.msgtype))

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
