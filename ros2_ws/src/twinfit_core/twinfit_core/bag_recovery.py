"""Rebuild a readable rosbag2 MCAP bag from what a killed recorder left on disk.

A recorder killed (SIGKILL, OOM, power loss) leaves ``<dir>/<dir>.mcap`` without its summary and
footer and no ``metadata.yaml``; rosbags and the mcap reader then read nothing. The recorder
flushes complete chunks often (:meth:`twinfit_core.bags.BagWriter.flush`), so the file holds
every message up to the last flush, then perhaps an unfinished chunk. :func:`recover_bag` reads
the file record by record up to where it stops making sense, writes the messages it read into a
new bag (summary, chunk and message indexes, ``metadata.yaml``) in a temporary directory inside
the bag, checks that both readers read it back, and only then swaps it in: the original files are
renamed to ``<name>.damaged`` (kept, never overwritten), the new ones renamed into place
(``metadata.yaml`` last). Like ``ros2 bag reindex``, but for files without a summary.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twinfit_core.errors import InputError

MCAP_MAGIC = b"\x89MCAP0\r\n"
UNKNOWN_HASH = "RIHS01_" + "0" * 64  # the definition's hash when the type is not in the typestore
DAMAGED_SUFFIX = ".damaged"


@dataclass
class RecoveryReport:
    """What :func:`recover_bag` did: ``status`` is ``recovered`` or ``complete`` (nothing to do)."""

    path: str
    status: str
    messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    sources: list[str] = field(default_factory=list)
    kept_as: list[str] = field(default_factory=list)
    dropped_bytes: int = 0
    stopped_reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _natural_key(p: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def bag_files(path: str | os.PathLike[str]) -> list[Path]:
    """The ``.mcap`` files of bag directory ``path`` in split order; one-line InputError otherwise."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist")
    if not p.is_dir():
        raise InputError(f"{p} is not a directory; give the bag directory (the one that holds the .mcap file)")
    files = sorted((f for f in p.glob("*.mcap") if f.is_file()), key=_natural_key)
    if not files:
        if any(p.glob("*.db3")):
            raise InputError(f"{p} is a SQLite3 bag; only MCAP bags can be recovered (use 'ros2 bag reindex')")
        raise InputError(f"{p} is not a rosbag2 MCAP bag (no .mcap file in it)")
    for f in files:
        with open(f, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            what = "empty" if not head else "not an MCAP file (no MCAP magic at its start)"
            raise InputError(f"{f} is {what}; nothing can be recovered from it")
    return files


def is_complete(path: str | os.PathLike[str]) -> bool:
    """Whether the bag has ``metadata.yaml`` and every MCAP file has its summary (both readers open it)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    p = Path(path)
    if not (p / "metadata.yaml").is_file():
        return False
    try:
        with Reader(p):
            pass
        for f in _listed_files(p):
            with open(f, "rb") as fh:
                if make_reader(fh).get_summary() is None:
                    return False
    except Exception:  # noqa: BLE001 - any reader error means: not complete
        return False
    return True


def _listed_files(path: Path) -> list[Path]:
    """The data files ``metadata.yaml`` of bag ``path`` names."""
    import yaml

    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    return [path / Path(f).name for f in meta["rosbag2_bagfile_information"]["relative_file_paths"]]


def _records(path: Path, report: RecoveryReport) -> Iterator[Any]:
    """The file's records (chunks opened) up to the first damaged or missing byte."""
    from mcap.stream_reader import StreamReader

    size = path.stat().st_size
    with open(path, "rb") as fh:
        reader = StreamReader(fh, record_size_limit=max(size, 1))
        it = reader.records
        good = len(MCAP_MAGIC)  # where the last record read whole ends
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except Exception as exc:  # noqa: BLE001 - truncation or garbage: stop here, keep what was read
                if good >= size:
                    return  # the file ends after a whole record (no summary): nothing is lost
                report.dropped_bytes += max(size - good, 0)
                detail = f": {exc}" if str(exc) else ""
                report.stopped_reason = (f"{path.name}: unreadable after byte {good} of {size} "
                                         f"({type(exc).__name__}{detail})")
                return
            good = fh.tell() if not hasattr(reader, "_stream") else int(getattr(reader._stream, "count", good))
            yield record


def _qos_profiles(channel: Any) -> list[Any]:
    from rosbags.rosbag2.metadata import parse_qos

    text = (channel.metadata or {}).get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        return list(parse_qos(text))
    except Exception:  # noqa: BLE001 - a foreign or damaged QoS string: record none
        return []


def _write_recovered(files: list[Path], out: Path, report: RecoveryReport) -> None:
    """All readable messages of ``files`` into a new bag at ``out`` (must not exist)."""
    from mcap.records import Channel, Message, Schema
    from rosbags.rosbag2 import StoragePlugin, Writer

    from twinfit_core.bags import make_typestore

    typestore = make_typestore()
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections: dict[tuple[str, str, str], Any] = {}
    try:
        for f in files:
            schemas: dict[int, Any] = {}
            channels: dict[int, Any] = {}  # channel id of this file -> writer connection
            for record in _records(f, report):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    if schema is None:
                        continue  # a channel without its schema cannot be decoded: its messages are skipped
                    qos = _qos_profiles(record)
                    key = (record.topic, schema.name, repr(qos))
                    if key not in connections:
                        msgtype = schema.name
                        try:
                            digest = typestore.hash_rihs01(msgtype)
                        except Exception:  # noqa: BLE001 - a type this environment does not know
                            digest = UNKNOWN_HASH
                        connections[key] = writer.add_connection(
                            record.topic, msgtype, msgdef=schema.data.decode("utf-8", errors="replace"),
                            rihs01=digest, serialization_format=record.message_encoding or "cdr",
                            offered_qos_profiles=qos)
                    channels[record.id] = connections[key]
                elif isinstance(record, Message):
                    conn = channels.get(record.channel_id)
                    if conn is None:
                        continue
                    writer.write(conn, int(record.log_time), bytes(record.data))
                    report.messages += 1
                    report.topics[conn.topic] = report.topics.get(conn.topic, 0) + 1
                    t = int(record.log_time)
                    report.start_ns = t if report.messages == 1 else min(report.start_ns, t)
                    report.end_ns = max(report.end_ns, t)
    except BaseException:
        writer.close()
        raise
    writer.close()


def _verify(out: Path, expected: int) -> None:
    """Both rosbags and the mcap reader read ``expected`` messages from the new bag."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    with Reader(out) as reader:
        if reader.message_count != expected:
            raise InputError(f"recovered bag {out} holds {reader.message_count} messages, not {expected}")
    for f in _listed_files(out):
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is None or summary.statistics is None or summary.statistics.message_count != expected:
            raise InputError(f"recovered file {f} has no valid MCAP summary")


def _free_name(path: Path) -> Path:
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.name}-{n}")
    return candidate


def recover_bag(path: str | os.PathLike[str], force: bool = False) -> RecoveryReport:
    """Rebuild bag directory ``path`` from its MCAP file(s) (see the module doc).

    A complete bag is left as it is (``status`` ``complete``) unless ``force``.
    """
    p = Path(path)
    files = bag_files(p)
    report = RecoveryReport(path=str(p), status="complete", sources=[f.name for f in files])
    if not force and is_complete(p):
        return report
    tmp = Path(tempfile.mkdtemp(prefix=f".{p.name}.recover-", dir=p))
    try:
        out = tmp / p.name
        _write_recovered(files, out, report)
        _verify(out, report.messages)
        new_mcap = out / f"{p.name}.mcap"
        new_meta = out / "metadata.yaml"
        # keep the originals under new names, then move the new files in; metadata.yaml last, so
        # the bag only looks complete once its data file is in place
        for old in [*files, p / "metadata.yaml"]:
            if old.exists():
                kept = _free_name(old.with_name(old.name + DAMAGED_SUFFIX))
                os.replace(old, kept)
                report.kept_as.append(kept.name)
        os.replace(new_mcap, p / new_mcap.name)
        os.replace(new_meta, p / "metadata.yaml")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    report.status = "recovered"
    return report
