"""rosbag2 bags (MCAP storage) written and read with rosbags, no ROS needed.

A bag is a directory with ``metadata.yaml`` and ``<dir>.mcap`` holding ``ros2msg`` schemas and CDR
messages, as ``ros2 bag record -s mcap`` writes it; ``ros2 bag play``, Foxglove, rosbags and the
``mcap`` reader with the ``mcap_ros2`` decoder read it. Message types are ROS names
(``trajectory_msgs/msg/JointTrajectory``); the twinfit interfaces are registered from their
``.msg`` files (installed share directory or the source tree).

Usage::

    with BagWriter(path) as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.write_cdr("/joint_states", t_ns, cdr_bytes)        # as received from rclpy (raw=True)
    for m in read_raw(path):
        print(m.topic, m.msgtype, m.t_ns, len(m.data))
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twinfit_core.errors import InputError, TwinfitError

INTERFACES_PACKAGE = "twinfit_interfaces"


@dataclass(frozen=True)
class BagMessage:
    """One serialized message of a bag: ``data`` is CDR, ``t_ns`` the receive time (ns since epoch)."""

    topic: str
    msgtype: str
    t_ns: int
    data: bytes


def interface_msg_dirs() -> list[Path]:
    """Directories holding the ``.msg`` files of twinfit_interfaces: installed ones first, then source."""
    dirs: list[Path] = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            d = Path(prefix) / "share" / INTERFACES_PACKAGE / "msg"
            if d.is_dir():
                dirs.append(d)
    for parent in Path(__file__).resolve().parents:
        d = parent / INTERFACES_PACKAGE / "msg"
        if d.is_dir():
            dirs.append(d)
            break
        d = parent / "ros2_ws" / "src" / INTERFACES_PACKAGE / "msg"
        if d.is_dir():
            dirs.append(d)
            break
    return dirs


def make_typestore(msg_dirs: Sequence[Path] | None = None) -> Any:
    """The ROS 2 Jazzy typestore of rosbags plus the twinfit_interfaces messages."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    dirs = list(msg_dirs) if msg_dirs is not None else interface_msg_dirs()[:1]
    types: dict[str, Any] = {}
    for d in dirs:
        for f in sorted(Path(d).glob("*.msg")):
            name = f"{INTERFACES_PACKAGE}/msg/{f.stem}"
            if name not in types:
                types.update(get_types_from_msg(f.read_text(), name))
    if types:
        store.register(types)
    return store


def _qos(latched: bool) -> Any:
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    infinite = QosTime(sec=2147483647, nsec=4294967295)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=1 if latched else 100,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


class BagWriter:
    """Writes one rosbag2 MCAP bag; the directory ``path`` must not exist yet.

    :meth:`close` (or leaving the ``with`` block) writes the MCAP summary and ``metadata.yaml``;
    until then the bag is incomplete. Topics can be added at any time before close. The writer
    keeps messages in memory until a chunk is full; :meth:`flush` writes what it holds as a
    complete chunk, so after a crash :func:`twinfit_core.bag_recovery.recover_bag` rebuilds the
    bag from every flushed message.
    """

    def __init__(self, path: str | os.PathLike[str], typestore: Any | None = None) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise InputError(f"bag {self.path} already exists; choose a new directory")
        if not self.path.parent.is_dir():
            raise InputError(f"bag parent directory {self.path.parent} does not exist")
        self.typestore = typestore if typestore is not None else make_typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        """Declare ``topic`` with ROS type name ``msgtype``; ``latched`` records transient-local QoS."""
        if topic in self._connections:
            if self._types[topic] != msgtype:
                raise InputError(f"bag topic {topic} already has type {self._types[topic]}, not {msgtype}")
            return
        if msgtype not in self.typestore.fielddefs:
            raise InputError(f"bag topic {topic}: unknown message type {msgtype!r}")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=[_qos(latched)]
        )
        self._types[topic] = msgtype
        self.counts[topic] = 0

    def write_cdr(self, topic: str, t_ns: int, data: bytes) -> None:
        """Append one CDR-serialized message (as rclpy's ``raw=True`` subscriptions deliver it)."""
        if self.closed:
            raise TwinfitError(f"bag {self.path} is closed")
        conn = self._connections.get(topic)
        if conn is None:
            raise InputError(f"bag topic {topic} was not added")
        self._writer.write(conn, int(t_ns), bytes(data))
        self.counts[topic] += 1

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Append one rosbags message object of the topic's type."""
        self.write_cdr(topic, t_ns, bytes(self.typestore.serialize_cdr(msg, self._types[topic])))

    def flush(self, sync: bool = True) -> None:
        """Write the buffered messages as a complete MCAP chunk with its message indexes and hand
        the file to the OS (``sync``: and to the disk, fsync), so a crash loses only later messages."""
        if self.closed:
            return
        storage = self._writer.storage
        chunk = getattr(storage, "chunk", None)
        if chunk is None or not hasattr(storage, "close_chunk"):
            raise TwinfitError("this rosbags version's MCAP writer cannot flush chunks")
        if chunk.msgs:  # a chunk of schemas and channels alone waits for its first message
            storage.close_chunk()
        storage.bio.flush()
        if sync:
            os.fsync(storage.bio.fileno())

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of ``metadata.yaml`` (e.g. the request that produced the run)."""
        if not isinstance(value, str):
            raise InputError(f"bag custom_data {key!r} must be a string")
        self._writer.set_custom_data(key, value)

    def close(self) -> None:
        """Finish the MCAP file and write ``metadata.yaml`` (idempotent)."""
        if not self.closed:
            self.closed = True
            self._writer.close()


def find_mcap(path: str | os.PathLike[str]) -> Path:
    """The ``.mcap`` file of bag directory ``path`` (or ``path`` itself if it is an .mcap file)."""
    p = Path(path)
    if p.is_file() and p.suffix == ".mcap":
        return p
    files = sorted(p.glob("*.mcap")) if p.is_dir() else []
    if not files:
        raise InputError(f"{p} is not a rosbag2 MCAP bag (no .mcap file)")
    return files[0]


def _read(path: str | os.PathLike[str], topics: Iterable[str] | None) -> Iterator[tuple[Any, Any, int, bytes]]:
    """``(reader, connection, t_ns, data)`` in time order, with rosbags' AnyReader."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise InputError(f"bag {p} does not exist")
    wanted = set(topics) if topics is not None else None
    with AnyReader([p], default_typestore=make_typestore()) as reader:
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, t_ns, data in reader.messages(connections=conns):
            yield reader, conn, int(t_ns), data


def read_raw(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """The bag's messages in time order, serialized, read with rosbags' AnyReader."""
    for _reader, conn, t_ns, data in _read(path, topics):
        yield BagMessage(conn.topic, conn.msgtype, t_ns, bytes(data))


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """``(topic, t_ns, message)`` deserialized with rosbags (types from the bag's own schemas)."""
    for reader, conn, t_ns, data in _read(path, topics):
        yield conn.topic, t_ns, reader.deserialize(data, conn.msgtype)


def read_with_mcap(path: str | os.PathLike[str]) -> Iterator[tuple[str, str, int, Any]]:
    """``(topic, schema name, log time ns, decoded message)`` with the mcap reader + mcap_ros2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(find_mcap(path), "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            yield channel.topic, schema.name if schema else "", int(message.log_time), decoded


def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Topics (type, count), start/end time and duration of a bag, from its metadata."""
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not p.exists():
        raise InputError(f"bag {p} does not exist")
    if p.is_dir() and not (p / "metadata.yaml").is_file() and any(p.glob("*.mcap")):
        raise InputError(f"bag {p} has no metadata.yaml (its recorder did not close it): "
                         f"run 'twinfit bag recover {p}'")
    try:
        with Reader(p) as reader:
            topics = {
                c.topic: {"type": c.msgtype, "count": c.msgcount, "latched": _is_latched(c)}
                for c in reader.connections
            }
            start, end = reader.start_time, reader.end_time
            count = reader.message_count
            custom = dict(getattr(reader.storage.metadata, "custom", None) or {})
    except Exception as exc:  # rosbags raises its own reader errors for broken bags
        raise InputError(f"cannot read bag {p}: {exc}") from None
    return {
        "path": str(p),
        "mcap": str(find_mcap(p)),
        "topics": topics,
        "messages": count,
        "start_ns": start if count else 0,
        "end_ns": end if count else 0,
        "duration_s": (end - start) * 1e-9 if count else 0.0,
        "custom_data": custom,
    }


def _is_latched(connection: Any) -> bool:
    from rosbags.interfaces import QosDurability

    profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
    return any(getattr(q, "durability", None) == QosDurability.TRANSIENT_LOCAL for q in profiles)


def timestamped_dir(parent: str | os.PathLike[str], prefix: str) -> Path:
    """``parent/<prefix>-YYYYmmdd-HHMMSS`` (suffixed ``-2``, ``-3`` ... if taken); not created."""
    base = Path(parent) / f"{prefix}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    candidate, n = base, 1
    while candidate.exists():
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate
