"""A recording's bag files opened with rosbags' ``AnyReader`` (ROS 1 ``.bag``, ROS 2 sqlite3 and mcap,
several files of one recording), its messages read in order, and its topics picked; every failure a
:class:`BagFormatError` naming the file or topic at fault.
"""

from __future__ import annotations

import sqlite3
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from lo_core.types import NS_PER_S

#: the message types read and written
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"


class BagFormatError(ValueError):
    """A bag that cannot be used as a sequence; the message names the file or topic at fault."""


def bag_paths(path: Path | str | list) -> list[Path]:
    """The files :class:`AnyReader` opens for ``path``.

    A ROS 2 bag directory (``metadata.yaml``), a ``.bag``/``.mcap``/``.db3``
    file, a directory of ``.bag`` files (one recording split in pieces, as
    :func:`write_bag` writes for ROS 1), or a list of ``.bag`` files.
    """
    if isinstance(path, (list, tuple)):
        paths = [Path(p) for p in path]
        if not paths:
            raise BagFormatError("no bag given")
        for p in paths:
            if not p.exists():
                raise BagFormatError(f"{p}: no such file or directory")
        if len(paths) == 1:
            return bag_paths(paths[0])
        if not all(p.is_file() and p.suffix == ".bag" for p in paths):
            raise BagFormatError(f"{', '.join(map(str, paths))}: several files must all be ROS 1 .bag files")
        return paths
    path = Path(path)
    if not path.exists():
        raise BagFormatError(f"{path}: no such file or directory")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return [path]
        for suffix in (".bag", ".mcap", ".db3"):
            found = sorted(path.glob(f"*{suffix}"))
            if found:
                return found
        raise BagFormatError(f"{path}: not a ROS bag (no metadata.yaml, .bag, .mcap or .db3 file in it)")
    if path.suffix in (".bag", ".mcap", ".db3"):
        return [path]
    raise BagFormatError(f"{path}: not a ROS bag (expected .bag, .mcap, .db3 or a ROS 2 bag directory)")


def is_bag(path: Path | str) -> bool:
    try:
        bag_paths(path)
    except BagFormatError:
        return False
    return True


def bag_label(paths: list[Path]) -> str:
    return str(paths[0]) if len(paths) == 1 else ", ".join(map(str, paths))


def reader_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    try:  # rosbags reads ROS 2 sqlite3 bags with apsw when it is installed
        from apsw import Error as ApswError
    except ImportError:
        ApswError = sqlite3.Error
    # what a truncated or corrupt file raises from inside the readers
    return (AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError, sqlite3.Error, ApswError,
            struct.error, EOFError, UnicodeDecodeError, KeyError, IndexError, ValueError, OSError, AssertionError,
            OverflowError)


@contextmanager
def open_reader(paths: list[Path]):
    """An open ``AnyReader``; a bag that cannot be opened raises one :class:`BagFormatError` naming the file."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    errors = reader_errors()
    try:
        # ROS 2 sqlite3 bags up to Humble hold no message definitions
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except errors as e:
        raise BagFormatError(f"{_culprit(paths)}: cannot read the bag: {failure_reason(e)}") from None
    try:
        yield reader
    finally:
        try:
            reader.close()
        except errors:
            pass


def read_messages(reader, topic: str, label: str, deserialise: bool = True) -> Iterator[tuple[int, int, object]]:
    """(index, record stamp ns, message) of one topic; a reader failure becomes a :class:`BagFormatError`.

    With ``deserialise=False`` the message is the raw bytes.
    """
    errors = reader_errors()
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:  # an empty filter would mean every topic
        return
    messages = reader.messages(connections=connections)
    k = 0
    while True:
        try:
            connection, record_ns, raw = next(messages)
        except StopIteration:
            return
        except errors as e:
            raise BagFormatError(f"{label}: topic {topic}, message {k}: cannot read the bag (truncated or corrupt?): "
                                 f"{failure_reason(e)}") from None
        if deserialise:
            try:
                raw = reader.deserialize(raw, connection.msgtype)
            except errors as e:
                raise BagFormatError(f"{label}: topic {topic}, message {k}: cannot deserialise "
                                     f"{connection.msgtype}: {failure_reason(e)}") from None
        yield k, record_ns, raw
        k += 1


def _culprit(paths: list[Path]) -> str:
    """The one file of several that fails to open on its own (else all of them)."""
    if len(paths) == 1:
        return str(paths[0])
    from rosbags.highlevel import AnyReader

    for p in paths:
        try:
            with AnyReader([p]):
                pass
        except reader_errors():
            return str(p)
    return bag_label(paths)


def failure_reason(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return text if len(text) < 300 else text[:300] + "..."


def header_stamp_ns(header) -> int:
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def _topic_listing(reader) -> str:
    return ", ".join(f"{name} ({info.msgtype}, {info.msgcount} messages)" for name, info in sorted(reader.topics.items()))


def pick_topic(reader, label: str, msgtype: str, wanted: str | None, option: str, required: bool) -> str | None:
    topics = reader.topics
    if wanted is not None:
        if wanted not in topics:
            raise BagFormatError(f"{label}: no topic {wanted!r}; topics present: {_topic_listing(reader)}")
        if topics[wanted].msgtype != msgtype:
            raise BagFormatError(f"{label}: topic {wanted} is {topics[wanted].msgtype}, not {msgtype}; "
                                 f"topics present: {_topic_listing(reader)}")
        return wanted
    candidates = sorted(name for name, info in topics.items() if info.msgtype == msgtype)
    if len(candidates) == 1:
        return candidates[0]
    if not candidates and not required:
        return None
    what = "no" if not candidates else f"{len(candidates)}"
    raise BagFormatError(f"{label}: {what} {msgtype.split('/')[-1]} topics, name one with {option}; "
                         f"topics present: {_topic_listing(reader) or 'none'}")
