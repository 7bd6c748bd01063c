"""ROS bags as sequence sources, and the simulator's bag export.

Reads ROS 1 ``.bag`` files and ROS 2 bags (sqlite3 and mcap storage) through
``rosbags.highlevel.AnyReader``; several files of one recording may be given.

* ``sensor_msgs/PointCloud2`` is decoded with a numpy structured dtype built
  from the message's own field table (offsets, datatypes, ``point_step``,
  ``row_step``, endianness), organised (``height > 1``) or not.
* Per-point time is taken from the first field named like one of
  :data:`TIME_FIELDS`, its unit and origin detected by
  :func:`lo_core.sources.scan_layout.point_times_seconds`; the ring from
  :data:`RING_FIELDS` (else the row of an organised cloud); intensity from
  :data:`INTENSITY_FIELDS`. What is missing is derived by
  :func:`~lo_core.sources.scan_layout.assemble_scan`, and
  :meth:`RosbagSequence.source_notes` says what was derived.
* Rings are renumbered so that row 0 is the highest beam (Velodyne numbers
  its rings from the lowest).
* ``imu_T_lidar`` comes from ``/tf_static`` (the chain between the IMU's and
  the cloud's ``frame_id``), else from the caller, else identity.

:func:`write_bag` writes any sequence as a bag in the Ouster driver's layout,
so the whole path is exercised with simulated data (:data:`OUSTER_FIELDS`).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import struct
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from lo_core.se3 import pose_from_tq, quat_from_rotation
from lo_core.sequence import Sequence
from lo_core.atomic import staged_directory
from lo_core.sources.scan_layout import (
    INTENSITY_FIELDS,
    RING_FIELDS,
    TIME_FIELDS,
    ScanLayoutError,
    assemble_scan,
    find_field,
    point_times_seconds,
    recover_rings,
    valid_returns,
)
from lo_core.trajectory_files import read_trajectory, write_trajectory
from lo_core.types import NS_PER_S, ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC_TOPIC = "/tf_static"

#: per-point time field names, in order of preference (Ouster, Velodyne, Hesai, Livox, ...)

#: what a bag without sensor description is assumed to have
DEFAULT_MIN_RANGE = 0.1
DEFAULT_MAX_RANGE = 120.0
DEFAULT_RATE_HZ = 10.0
#: clouds decoded at opening to infer the sensor layout, IMU samples read to find the IMU's frame and rate
PROBE_CLOUDS = 5
PROBE_IMU_SAMPLES = 50

STORAGES = ("sqlite3", "mcap", "ros1")
#: topics and frames written by :func:`write_bag`, as the Ouster ROS driver names them
OUSTER_CLOUD_TOPIC = "/os_cloud_node/points"
OUSTER_IMU_TOPIC = "/os_cloud_node/imu"
OUSTER_SENSOR_FRAME, OUSTER_LIDAR_FRAME, OUSTER_IMU_FRAME = "os_sensor", "os_lidar", "os_imu"
ROS1_BAG_NAME = "recording.bag"
GROUND_TRUTH_NAME = "ground_truth.csv"

#: PointField datatype -> numpy type: sensor_msgs/PointField's 1..8, and PCL's INT64/UINT64 (9, 10, since
#: PCL 1.12), which clouds converted with pcl_conversions carry for 64-bit fields such as epoch-ns times
_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8", 9: "i8", 10: "u8"}
_FIELD_TYPE_NAMES = {1: "int8", 2: "uint8", 3: "int16", 4: "uint16", 5: "int32", 6: "uint32", 7: "float32", 8: "float64",
                     9: "int64", 10: "uint64"}

#: The Ouster driver's point (ouster_ros ``Point``): PCL's padded xyz, 48 bytes a point.
OUSTER_FIELDS = (
    ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 16, 7), ("t", 20, 6),
    ("reflectivity", 24, 4), ("ring", 26, 4), ("ambient", 28, 4), ("range", 32, 6),
)
OUSTER_POINT_STEP = 48


class BagFormatError(ValueError):
    """A bag that cannot be used as a sequence; the message names the file or topic at fault."""


# ------------------------------------------------------------------ paths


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


def _label(paths: list[Path]) -> str:
    return str(paths[0]) if len(paths) == 1 else ", ".join(map(str, paths))


def _reader_errors() -> tuple[type[BaseException], ...]:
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

    errors = _reader_errors()
    try:
        # ROS 2 sqlite3 bags up to Humble hold no message definitions
        reader = AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except errors as e:
        raise BagFormatError(f"{_culprit(paths)}: cannot read the bag: {_reason(e)}") from None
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
    errors = _reader_errors()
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
                                 f"{_reason(e)}") from None
        if deserialise:
            try:
                raw = reader.deserialize(raw, connection.msgtype)
            except errors as e:
                raise BagFormatError(f"{label}: topic {topic}, message {k}: cannot deserialise "
                                     f"{connection.msgtype}: {_reason(e)}") from None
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
        except _reader_errors():
            return str(p)
    return _label(paths)


def _reason(e: BaseException) -> str:
    text = str(e) or type(e).__name__
    return text if len(text) < 300 else text[:300] + "..."


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)


def _topic_listing(reader) -> str:
    return ", ".join(f"{name} ({info.msgtype}, {info.msgcount} messages)" for name, info in sorted(reader.topics.items()))


def _pick_topic(reader, label: str, msgtype: str, wanted: str | None, option: str, required: bool) -> str | None:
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


# ------------------------------------------------------------------ PointCloud2 decoding


@dataclass
class CloudArrays:
    """The fields of one PointCloud2 that a scan is made of, valid returns only."""

    stamp_ns: int
    frame_id: str
    height: int
    width: int
    points: np.ndarray  # (N, 3) float64
    time_raw: np.ndarray | None
    time_field: str | None
    ring: np.ndarray | None  # ring field, or row of an organised cloud
    ring_field: str | None
    ring_source: str | None  # "field 'ring'", "row of the organised cloud"
    col: np.ndarray | None  # column of an organised cloud
    intensity: np.ndarray | None
    intensity_field: str | None


def cloud_dtype(fields, point_step: int, bigendian: bool, where: str) -> np.dtype:
    """A structured dtype reading one point of a PointCloud2 with these fields."""
    order = ">" if bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if not f.name or f.name in names:
            continue  # unnamed padding, or a repeated name: the first one wins
        if f.datatype not in _FIELD_TYPES:
            raise BagFormatError(f"{where}: field {f.name!r} has unknown PointField datatype {f.datatype}")
        base = np.dtype(order + _FIELD_TYPES[f.datatype])
        count = max(int(f.count), 1)
        if f.offset + base.itemsize * count > point_step:
            raise BagFormatError(f"{where}: field {f.name!r} (offset {f.offset}) does not fit in point_step {point_step}")
        names.append(f.name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})


def decode_cloud(msg, where: str) -> CloudArrays:
    """Decode a deserialised PointCloud2 into arrays, dropping missing returns (zero or non-finite xyz)."""
    height, width, step = int(msg.height), int(msg.width), int(msg.point_step)
    names = [f.name for f in msg.fields]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise BagFormatError(f"{where}: PointCloud2 has no {'/'.join(missing)} field; fields present: "
                             f"{', '.join(names) or 'none'}")
    dtype = cloud_dtype(msg.fields, step, bool(msg.is_bigendian), where)
    n = height * width
    data = np.asarray(msg.data, dtype=np.uint8)
    row_step = int(msg.row_step) or width * step
    if row_step < width * step or data.size < (height - 1) * row_step + width * step:
        raise BagFormatError(f"{where}: PointCloud2 data holds {data.size} bytes, {height} x {width} points of "
                             f"{step} bytes with row_step {row_step} need more")
    if row_step != width * step and height > 1:
        # rows padded to row_step: keep each row's points only
        data = np.ascontiguousarray(data[: height * row_step].reshape(height, row_step)[:, : width * step])
    cloud = np.frombuffer(data, dtype=dtype, count=n)

    points = np.empty((n, 3))
    points[:, 0], points[:, 1], points[:, 2] = cloud["x"], cloud["y"], cloud["z"]
    # missing returns go before the time field is read: their times (often 0) would mislead unit detection
    # integer takes: boolean indexing of an (N, 3) array is ~10x slower
    keep = np.flatnonzero(valid_returns(points))
    points = points.take(keep, axis=0)

    time_field = find_field(names, TIME_FIELDS)
    ring_field = find_field(names, RING_FIELDS)
    intensity_field = find_field(names, INTENSITY_FIELDS)
    ring = col = ring_source = None
    if ring_field is not None:
        ring, ring_source = _ring_labels(_scalar_field(cloud, ring_field, keep, where)), f"field {ring_field!r}"
    if height > 1:
        row = keep // width
        if ring is None:
            ring, ring_source = row.astype(np.int32), "row of the organised cloud"
        col = (keep - row * width).astype(np.int32)
    return CloudArrays(
        stamp_ns=_stamp_ns(msg.header),
        frame_id=str(msg.header.frame_id).lstrip("/"),
        height=height,
        width=width,
        points=points,
        time_raw=None if time_field is None else _scalar_field(cloud, time_field, keep, where),
        time_field=time_field,
        ring=ring,
        ring_field=ring_field,
        ring_source=ring_source,
        col=col,
        intensity=None if intensity_field is None else _scalar_field(cloud, intensity_field, keep, where).astype(np.float32),
        intensity_field=intensity_field,
    )


def _scalar_field(cloud: np.ndarray, name: str, keep: np.ndarray, where: str) -> np.ndarray:
    values = cloud[name].take(keep, axis=0)
    if values.ndim != 1:
        raise BagFormatError(f"{where}: field {name!r} has {values.shape[1]} values a point, expected 1")
    return values.astype(values.dtype.newbyteorder("="))


def _ring_labels(values: np.ndarray) -> np.ndarray:
    """Ring labels as integers: some drivers store them as floats."""
    if values.dtype.kind == "f" and np.all(np.isfinite(values)) and np.all(values == np.round(values)):
        return values.astype(np.int32)
    return values


def _columns_from_azimuth(clouds: list[CloudArrays]) -> int:
    """Columns of a sweep from the most common azimuth step between neighbours of a ring.

    Counting points per ring would undercount: every dropped return is a
    missing column. The median step is one column as long as most returns
    are present.
    """
    steps = []
    for c in clouds:
        if len(c.points) < 2:
            continue
        azimuth = np.arctan2(c.points[:, 1], c.points[:, 0])
        order = np.lexsort((azimuth, c.ring))
        same_ring = np.diff(c.ring[order]) == 0
        step = np.diff(azimuth[order])[same_ring]
        steps.append(step[step > 1e-6])  # a second return shares its column
    steps = np.concatenate(steps) if steps else np.zeros(0)
    if not len(steps):
        return max(int(np.bincount(c.ring).max()) for c in clouds if c.ring is not None and len(c.ring))
    return int(round(2.0 * np.pi / float(np.median(steps))))


# ------------------------------------------------------------------ transforms


def _transform_matrix(transform) -> np.ndarray:
    t, q = transform.translation, transform.rotation
    return pose_from_tq(np.array([t.x, t.y, t.z], dtype=np.float64), np.array([q.x, q.y, q.z, q.w], dtype=np.float64))


def static_transform(edges: dict[tuple[str, str], np.ndarray], source: str, target: str) -> np.ndarray | None:
    """``source_T_target`` through a chain of ``parent_T_child`` edges, walked either way; None if not linked."""
    if source == target:
        return np.eye(4)
    links: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), T in edges.items():
        links.setdefault(parent, []).append((child, T))
        links.setdefault(child, []).append((parent, np.linalg.inv(T)))
    reached = {source: np.eye(4)}
    queue = deque([source])
    while queue:
        frame = queue.popleft()
        for nxt, T in links.get(frame, []):
            if nxt not in reached:
                reached[nxt] = reached[frame] @ T
                if nxt == target:
                    return reached[nxt]
                queue.append(nxt)
    return None


# ------------------------------------------------------------------ the sequence


class RosbagSequence(Sequence):
    """A ROS bag (ROS 1 or ROS 2) read as a sequence.

    ``ground_truth`` (``world_T_imu``) is a trajectory file (evalio CSV, TUM or
    KITTI) or a :class:`Trajectory`; without it a ``ground_truth.csv`` beside
    the bag is used (as :func:`write_bag` writes), else :meth:`ground_truth`
    raises. ``stamp_at`` says whether cloud stamps mark the start or the end
    of the sweep. ``lidar``/``imu_noise`` default to values inferred from the
    data (see :meth:`source_notes`).
    """

    def __init__(
        self,
        paths: Path | list[Path],
        *,
        name: str | None = None,
        dataset: str = "bag",
        lidar_topic: str | None = None,
        imu_topic: str | None = None,
        ground_truth: Path | Trajectory | None = None,
        imu_T_lidar: np.ndarray | None = None,
        lidar: LidarParams | None = None,
        lidar_rows: int | None = None,
        imu_noise: ImuNoise | None = None,
        stamp_at: str = "start",
    ):
        if stamp_at not in ("start", "end"):
            raise ValueError(f"stamp_at must be 'start' or 'end', not {stamp_at!r}")
        self.paths = bag_paths(paths)
        self.label = _label(self.paths)
        if isinstance(paths, (list, tuple)):
            given = Path(paths[0]) if len(paths) == 1 else self.paths[0].parent
        else:
            given = Path(paths)
        self.name = name or (given.name if given.is_dir() else given.stem)
        self.dataset = dataset
        self.stamp_at = stamp_at
        self._given = {"lidar": lidar, "imu_noise": imu_noise, "imu_T_lidar": imu_T_lidar}
        self._notes: dict[str, str] = {}

        with open_reader(self.paths) as reader:
            self.lidar_topic = _pick_topic(reader, self.label, POINTCLOUD2, lidar_topic, "lidar_topic (--lidar-topic)", True)
            self.imu_topic = _pick_topic(reader, self.label, IMU, imu_topic, "imu_topic (--imu-topic)", False)
            self._scan_count = reader.topics[self.lidar_topic].msgcount
            if self._scan_count == 0:
                raise BagFormatError(f"{self.label}: topic {self.lidar_topic} has no messages")
            probe = self._probe(reader)
            imu_probe = self._probe_imu(reader)
            tf_edges = self._read_tf_static(reader)

        self._notes["topics"] = f"lidar {self.lidar_topic}" + (f", imu {self.imu_topic}" if self.imu_topic else ", no IMU topic")
        self.lidar = self._lidar_params(probe, lidar, lidar_rows)
        self.imu_noise = self._imu_noise(imu_noise, imu_probe)
        self.imu_T_lidar = self._extrinsic(tf_edges, probe[0].frame_id, imu_T_lidar)
        self._ground_truth, self._gt_source = self._load_ground_truth(ground_truth)
        # assemble the probe clouds once: it validates them and records what had to be derived
        for k, cloud in enumerate(probe):
            self._assemble(cloud, k)

    # ----------------------------------------------------------- opening

    def _messages(self, reader, topic: str) -> Iterator[tuple[int, object]]:
        """(index, deserialised message) of a topic, stamps checked to go forward."""
        previous = None
        for k, _, msg in read_messages(reader, topic, self.label):
            stamp = _stamp_ns(msg.header)
            if previous is not None and stamp <= previous:
                raise BagFormatError(
                    f"{self.label}: topic {topic}, message {k}: stamp {stamp} ns is not after the previous "
                    f"message's {previous} ns (stamps go backwards)")
            previous = stamp
            yield k, msg

    def _where(self, k: int) -> str:
        return f"{self.label}: topic {self.lidar_topic}, message {k}"

    def _probe(self, reader) -> list[CloudArrays]:
        probe = []
        for k, msg in self._messages(reader, self.lidar_topic):
            probe.append(decode_cloud(msg, self._where(k)))
            if len(probe) == PROBE_CLOUDS:
                break
        return probe

    def _lidar_params(self, probe: list[CloudArrays], given: LidarParams | None, rows: int | None) -> LidarParams:
        if given is not None:
            self._notes["lidar_params"] = "given"
            return given
        inferred = []
        stamps = np.array([c.stamp_ns for c in probe])
        if len(stamps) > 1:
            rate = round(NS_PER_S / float(np.median(np.diff(stamps))), 3)
            inferred.append(f"rate {rate:g} Hz from cloud stamps")
        else:
            rate = DEFAULT_RATE_HZ
            inferred.append(f"rate {rate:g} Hz assumed (one cloud)")
        ring_seen = [c.ring for c in probe if c.ring is not None and len(c.ring)]
        if any(r.dtype.kind not in "ui" or r.min() < 0 for r in ring_seen):
            raise BagFormatError(f"{self.label}: topic {self.lidar_topic}: {probe[0].ring_source} holds values that "
                                 f"are not ring numbers (negative or fractional)")
        organised = probe[0].height > 1
        if ring_seen:
            rows = int(max(r.max() for r in ring_seen)) + 1
            rows = max(rows, probe[0].height) if organised else rows
            inferred.append(f"{rows} rows from {probe[0].ring_source}")
        elif rows is not None:
            inferred.append(f"{rows} rows given")
            # rings from the elevation angles, as every scan will get them, so columns can be counted
            probe = [replace(c, ring=recover_rings(c.points, rows).astype(np.int64)) for c in probe]
        else:
            raise BagFormatError(
                f"{self.label}: topic {self.lidar_topic} is an unorganised cloud without a ring field "
                f"({', '.join(RING_FIELDS)}); give the number of beams (--lidar-rows N) or the sensor "
                f"(--sensor NAME)")
        if organised:
            columns = probe[0].width
            inferred.append(f"{columns} columns from the cloud width")
        else:
            columns = _columns_from_azimuth(probe)
            inferred.append(f"{columns} columns from the azimuth step between neighbours in a ring")
        inferred.append(f"ranges {DEFAULT_MIN_RANGE:g}..{DEFAULT_MAX_RANGE:g} m assumed")
        self._notes["lidar_params"] = "inferred: " + ", ".join(inferred)
        return LidarParams(rows=rows, columns=columns, min_range=DEFAULT_MIN_RANGE, max_range=DEFAULT_MAX_RANGE,
                           rate_hz=rate, model=f"from {self.lidar_topic}")

    def _imu_samples(self, reader, limit: int | None = None) -> ImuMeasurements:
        stamps, gyro, accel = [], [], []
        if self.imu_topic is not None:
            for k, msg in self._messages(reader, self.imu_topic):
                if self._imu_frame is None:
                    self._imu_frame = str(msg.header.frame_id).lstrip("/")
                stamps.append(_stamp_ns(msg.header))
                w, a = msg.angular_velocity, msg.linear_acceleration
                gyro.append((w.x, w.y, w.z))
                accel.append((a.x, a.y, a.z))
                if limit is not None and k + 1 >= limit:
                    break
        return ImuMeasurements(np.array(stamps, dtype=np.int64), np.array(gyro, dtype=np.float64).reshape(-1, 3),
                               np.array(accel, dtype=np.float64).reshape(-1, 3))

    def _probe_imu(self, reader) -> ImuMeasurements:
        """The first IMU samples: their frame and rate. The rest is read when asked for (LiDAR-only runs never do)."""
        self._imu_frame = None
        if self.imu_topic is None:
            self._notes["imu"] = "none in the bag"
        return self._imu_samples(reader, PROBE_IMU_SAMPLES)

    @cached_property
    def _imu(self) -> ImuMeasurements:
        with open_reader(self.paths) as reader:
            return self._imu_samples(reader)

    def _read_tf_static(self, reader) -> dict[tuple[str, str], np.ndarray]:
        edges = {}
        topics = {c.topic for c in reader.connections if c.topic.lstrip("/") == "tf_static" and c.msgtype == TF_MESSAGE}
        for topic in sorted(topics):
            for _, _, msg in read_messages(reader, topic, self.label):
                for tf in msg.transforms:
                    parent, child = str(tf.header.frame_id).lstrip("/"), str(tf.child_frame_id).lstrip("/")
                    edges[(parent, child)] = _transform_matrix(tf.transform)
        return edges

    def _imu_noise(self, given: ImuNoise | None, probe: ImuMeasurements) -> ImuNoise:
        if given is not None:
            self._notes["imu_noise"] = "given"
            return given
        from lo_core.simulator.sensors import IMU_GRADES

        default = IMU_GRADES["consumer"]
        rate = default.rate_hz
        if len(probe) > 1:
            rate = round(NS_PER_S / float(np.median(np.diff(probe.stamps_ns))), 3)
        self._notes["imu_noise"] = f"assumed consumer-grade MEMS densities, rate {rate:g} Hz from IMU stamps"
        return replace(default, rate_hz=rate)

    def _extrinsic(self, edges, lidar_frame: str, given: np.ndarray | None) -> np.ndarray:
        imu_frame = self._imu_frame
        found = None
        if imu_frame is not None and edges:
            found = static_transform(edges, imu_frame, lidar_frame)
        if found is not None:
            note = f"from /tf_static ({imu_frame} -> {lidar_frame})"
            if given is not None:
                note += "; the given imu_T_lidar was not used"
            self._notes["extrinsic"] = note
            return found
        if given is not None:
            given = np.asarray(given, dtype=np.float64).reshape(4, 4)
            self._notes["extrinsic"] = "given"
            return given
        why = "no IMU topic" if imu_frame is None else (
            f"no /tf_static chain from {imu_frame} to {lidar_frame}" if edges else "no /tf_static in the bag")
        self._notes["extrinsic"] = f"identity ({why}, none given)"
        return np.eye(4)

    def _load_ground_truth(self, ground_truth) -> tuple[Trajectory | None, str]:
        if isinstance(ground_truth, Trajectory):
            self._notes["ground_truth"] = "given"
            return ground_truth, "given"
        if ground_truth is None:
            first = self.paths[0]
            beside = (first if first.is_dir() else first.parent) / GROUND_TRUTH_NAME
            if not beside.is_file():
                self._notes["ground_truth"] = "none"
                return None, ""
            ground_truth = beside
            self._notes["ground_truth"] = f"{beside} (found beside the bag)"
        else:
            self._notes["ground_truth"] = str(ground_truth)
        path = Path(ground_truth)
        if not path.is_file():
            raise BagFormatError(f"{path}: ground-truth file does not exist")
        return read_trajectory(path), str(path)

    # ----------------------------------------------------------- scans

    def _assemble(self, cloud: CloudArrays, k: int) -> Scan:
        where = self._where(k)
        try:
            t = None
            if cloud.time_raw is not None:
                t, description = point_times_seconds(cloud.time_raw, cloud.stamp_ns, self.lidar.sweep_seconds,
                                                     field=cloud.time_field)
                self._notes.setdefault("point_time", description)
            scan, notes = assemble_scan(cloud.stamp_ns, cloud.points, self.lidar, t=t, ring=cloud.ring,
                                        col=cloud.col, intensity=cloud.intensity, stamp_at=self.stamp_at)
        except ScanLayoutError as e:
            about_ring = str(e).startswith("ring") and cloud.ring_source
            raise BagFormatError(f"{where}: {e}" + (f" (ring from {cloud.ring_source})" if about_ring else "")) from None
        for key, value in notes.items():
            self._notes.setdefault(key, str(value))
        if cloud.ring is not None:
            self._notes.setdefault("ring", f"from {cloud.ring_source}")
        if cloud.col is not None:
            self._notes.setdefault("col", "from the organised cloud's column")
        return scan

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        count = self._scan_count if limit is None else min(limit, self._scan_count)
        if count <= 0:
            return
        read = 0
        with open_reader(self.paths) as reader:
            for k, msg in self._messages(reader, self.lidar_topic):
                yield self._assemble(decode_cloud(msg, self._where(k)), k)
                read = k + 1
                if read >= count:
                    break
        if read < count:  # a damaged chunk the reader skipped: a scan lost, not a shorter recording
            raise BagFormatError(f"{self.label}: topic {self.lidar_topic}: its index lists {self._scan_count} "
                                 f"messages, {read} could be read (truncated or corrupt?)")

    def scan_count(self) -> int:
        return self._scan_count

    def imu(self) -> ImuMeasurements:
        return self._imu

    def ground_truth(self) -> Trajectory:
        if self._ground_truth is None:
            raise BagFormatError(f"{self.label}: no ground truth: give a trajectory file (--gt FILE) or put "
                                 f"{GROUND_TRUTH_NAME} beside the bag")
        return self._ground_truth

    @property
    def has_ground_truth(self) -> bool:
        return self._ground_truth is not None

    def source_notes(self) -> dict[str, str]:
        notes = dict(self._notes)
        notes.setdefault("stamp", f"cloud header stamp taken as the {self.stamp_at} of the sweep")
        return notes

    @cached_property
    def _digest(self) -> str:
        h = hashlib.sha256()
        for f in self._data_files():
            h.update(f.name.encode() + b"\0")
            with open(f, "rb") as stream:
                while chunk := stream.read(1 << 20):
                    h.update(chunk)
        choice = {"lidar_topic": self.lidar_topic, "imu_topic": self.imu_topic, "stamp_at": self.stamp_at,
                  "lidar": asdict(self._given["lidar"]) if self._given["lidar"] else None,
                  "imu_noise": asdict(self._given["imu_noise"]) if self._given["imu_noise"] else None,
                  "imu_T_lidar": None if self._given["imu_T_lidar"] is None
                  else np.asarray(self._given["imu_T_lidar"], dtype=np.float64).ravel().tolist()}
        h.update(json.dumps(choice, sort_keys=True).encode())
        if self._ground_truth is not None:
            if self._gt_source not in ("", "given"):
                h.update(Path(self._gt_source).read_bytes())
            else:
                h.update(self._ground_truth.stamps_ns.tobytes() + self._ground_truth.poses.tobytes())
        return h.hexdigest()

    def _data_files(self) -> list[Path]:
        files = []
        for p in self.paths:
            if p.is_dir():
                files += sorted(f for f in p.iterdir() if f.is_file() and f.name != GROUND_TRUTH_NAME)
            else:
                files.append(p)
        return files

    def digest(self) -> str:
        return self._digest


# ------------------------------------------------------------------ summary (lobench inspect)


def summarise_bag(paths, rate_messages: int = 100, clouds: int = 3) -> dict:
    """Topics, types, message counts, rates and, per PointCloud2 topic, its fields, per-point time and rings.

    Rates come from the record stamps of each topic's first ``rate_messages``
    messages; cloud details from its first ``clouds`` messages, so a summary
    stays quick on long recordings. Every message is read once (not decoded), to
    check it against the index: ``damaged`` lists each topic with fewer readable
    messages than its index lists, and where reading broke off.
    """
    paths = bag_paths(paths)
    label = _label(paths)
    out: dict = {"kind": "ros1 bag" if paths[0].suffix == ".bag" else "ros2 bag", "paths": [str(p) for p in paths]}
    with open_reader(paths) as reader:
        if out["kind"] == "ros2 bag":
            out["storage"] = sorted({_storage_of(r) for r in reader.readers})
        out["messages"] = reader.message_count
        out["duration_s"] = reader.duration / NS_PER_S if reader.message_count else 0.0
        out["start_ns"] = reader.start_time if reader.message_count else None
        topics = []
        for name, info in sorted(reader.topics.items()):
            stamps = []
            for _, stamp, _ in read_messages(reader, name, label, deserialise=False):
                stamps.append(stamp)
                if len(stamps) >= rate_messages:
                    break
            rate = (len(stamps) - 1) * NS_PER_S / (stamps[-1] - stamps[0]) if len(stamps) > 1 and stamps[-1] > stamps[0] else None
            entry = {"topic": name, "type": info.msgtype, "messages": info.msgcount, "rate_hz": rate}
            if info.msgtype == POINTCLOUD2 and info.msgcount:
                entry["cloud"] = _summarise_cloud(reader, label, name, clouds, rate)
            topics.append(entry)
        readable, broke_off = _readable_counts(reader, label)
        out["damaged"] = [] if broke_off is None else [broke_off]
        for entry in topics:
            entry["readable"] = readable.get(entry["topic"], 0)
            if entry["readable"] != entry["messages"]:
                out["damaged"].append(f"topic {entry['topic']}: its index lists {entry['messages']} messages, "
                                      f"{entry['readable']} could be read (truncated or corrupt?)")
        out["topics"] = topics
    return out


def _readable_counts(reader, label: str) -> tuple[dict[str, int], str | None]:
    """Messages per topic that can be read (raw, not decoded), and where reading broke off, if it did."""
    counts: dict[str, int] = {}
    messages = reader.messages()
    k = 0
    while True:
        try:
            connection, _, _ = next(messages)
        except StopIteration:
            return counts, None
        except _reader_errors() as e:
            return counts, f"{label}: reading stopped after {k} messages: {_reason(e)}"
        counts[connection.topic] = counts.get(connection.topic, 0) + 1
        k += 1


def _storage_of(reader) -> str:
    # a ROS 2 directory reader holds one storage reader per file
    storages = getattr(reader.storage, "storages", None) or [reader.storage]
    kind = type(storages[0]).__name__.lower()
    return "mcap" if "mcap" in kind else "sqlite3" if "sqlite" in kind else kind


def _summarise_cloud(reader, label, topic, clouds, rate) -> dict:
    decoded, fields, first = [], None, None
    for k, _, msg in read_messages(reader, topic, label):
        if first is None:
            first = msg
            fields = [{"name": f.name, "offset": int(f.offset), "datatype": _FIELD_TYPE_NAMES.get(f.datatype, str(f.datatype)),
                       "count": int(f.count)} for f in msg.fields]
        try:
            decoded.append(decode_cloud(msg, f"{label}: topic {topic}, message {k}"))
        except BagFormatError as e:
            return {"fields": fields, "height": int(msg.height), "width": int(msg.width), "error": str(e)}
        if len(decoded) >= clouds:
            break
    c0 = decoded[0]
    summary = {
        "frame_id": c0.frame_id, "fields": fields, "height": c0.height, "width": c0.width,
        "organised": c0.height > 1, "point_step": int(first.point_step), "is_bigendian": bool(first.is_bigendian),
        "points_per_message": [len(c.points) for c in decoded],
        "time_field": c0.time_field, "ring_field": c0.ring_field, "intensity_field": c0.intensity_field,
    }
    if c0.time_field is not None:
        sweep = 1.0 / rate if rate else 1.0 / DEFAULT_RATE_HZ
        try:
            ranges, description = [], ""
            for c in decoded:
                t, description = point_times_seconds(c.time_raw, c.stamp_ns, sweep, field=c.time_field)
                ranges.append((float(t.min()), float(t.max())) if len(t) else (0.0, 0.0))
            summary["time"] = description
            summary["time_range_s"] = [min(r[0] for r in ranges), max(r[1] for r in ranges)]
        except ScanLayoutError as e:
            summary["time"] = f"unreadable: {e}"
    if c0.ring is not None:
        rings = np.unique(np.concatenate([c.ring for c in decoded]))
        summary["rings"] = int(len(rings))
        summary["ring_range"] = [int(rings.min()), int(rings.max())] if len(rings) else None
    return summary


# ------------------------------------------------------------------ writing


def bag_typestore(storage: str):
    """The type store write_bag serialises with: ROS 2 Humble, or ROS 1 Noetic plus tf2_msgs."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if storage != "ros1":
        return get_typestore(Stores.ROS2_HUMBLE)
    store = get_typestore(Stores.ROS1_NOETIC)
    if TF_MESSAGE not in store.types:  # Noetic's store lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
    return store


class _BagWriter:
    """One writer interface over rosbags' ROS 1 and ROS 2 writers."""

    def __init__(self, path: Path, storage: str):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

        self.storage = storage
        self.store = bag_typestore(storage)
        self.types = self.store.types
        if storage == "ros1":
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.seq = 0

    def __enter__(self):
        self.writer.open()
        return self

    def __exit__(self, *exc):
        self.writer.__exit__(*exc)
        return False

    def connection(self, topic: str, msgtype: str, latched: bool = False):
        if self.storage == "ros1":
            return self.writer.add_connection(topic, msgtype, typestore=self.store, latching=1 if latched else None)
        qos = ()
        if latched:
            from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

            never = QosTime(0, 0)
            qos = (Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, never, never,
                       QosLiveliness.AUTOMATIC, never, False),)
        return self.writer.add_connection(topic, msgtype, typestore=self.store, offered_qos_profiles=qos)

    def header(self, stamp_ns: int, frame_id: str):
        Time, Header = self.types["builtin_interfaces/msg/Time"], self.types["std_msgs/msg/Header"]
        stamp = Time(sec=int(stamp_ns // NS_PER_S), nanosec=int(stamp_ns % NS_PER_S))
        if self.storage == "ros1":
            self.seq += 1
            return Header(seq=self.seq, stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    def write(self, connection, record_ns: int, msg) -> None:
        if self.storage == "ros1":
            data = self.store.serialize_ros1(msg, connection.msgtype)
        else:
            data = self.store.serialize_cdr(msg, connection.msgtype)
        self.writer.write(connection, int(record_ns), data)


def pointcloud2_message(bag: _BagWriter, stamp_ns: int, frame_id: str, cloud: np.ndarray, height: int, width: int):
    """A PointCloud2 holding the structured array ``cloud`` (little-endian, one field per dtype field)."""
    T = bag.types
    PointField = T["sensor_msgs/msg/PointField"]
    codes = {v: k for k, v in _FIELD_TYPES.items()}
    fields = []
    for name in cloud.dtype.names:
        base, offset = cloud.dtype.fields[name][:2]
        count = 1
        if base.subdtype is not None:
            base, shape = base.subdtype
            count = int(np.prod(shape))
        fields.append(PointField(name=name, offset=offset, datatype=codes[base.newbyteorder("<").str[1:]], count=count))
    return T[POINTCLOUD2](
        header=bag.header(stamp_ns, frame_id), height=height, width=width, fields=fields,
        is_bigendian=False, point_step=cloud.dtype.itemsize, row_step=cloud.dtype.itemsize * width,
        data=np.frombuffer(np.ascontiguousarray(cloud).tobytes(), dtype=np.uint8), is_dense=False,
    )


def ouster_cloud(scan: Scan, rows: int, columns: int) -> np.ndarray:
    """``scan`` as the Ouster driver lays it out: rows x columns, zeros where a return is missing."""
    dtype = np.dtype({
        "names": [f[0] for f in OUSTER_FIELDS],
        "formats": ["<" + _FIELD_TYPES[f[2]] for f in OUSTER_FIELDS],
        "offsets": [f[1] for f in OUSTER_FIELDS],
        "itemsize": OUSTER_POINT_STEP,
    })
    if len(scan) and (scan.row.max() >= rows or scan.col.max() >= columns or scan.row.min() < 0 or scan.col.min() < 0):
        raise ValueError(f"scan at {scan.stamp_ns} ns has points outside the {rows} x {columns} image")
    t_ns = np.round(scan.t * NS_PER_S)
    if len(scan) and (t_ns.min() < 0 or t_ns.max() > np.iinfo(np.uint32).max):
        raise ValueError(f"scan at {scan.stamp_ns} ns has point times outside 0..4.29 s of its stamp")
    cloud = np.zeros(rows * columns, dtype=dtype)
    cloud["ring"] = np.repeat(np.arange(rows, dtype=np.uint16), columns)
    pixel = scan.row.astype(np.int64) * columns + scan.col
    points = scan.points.astype(np.float32)
    cloud["x"][pixel], cloud["y"][pixel], cloud["z"][pixel] = points[:, 0], points[:, 1], points[:, 2]
    cloud["intensity"][pixel] = scan.intensity
    cloud["t"][pixel] = t_ns.astype(np.uint32)
    cloud["reflectivity"][pixel] = np.clip(np.round(scan.intensity), 0, 65535).astype(np.uint16)
    cloud["range"][pixel] = np.round(np.linalg.norm(scan.points, axis=1) * 1000.0).astype(np.uint32)
    return cloud


def imu_message(bag: _BagWriter, stamp_ns: int, gyro: np.ndarray, accel: np.ndarray, noise: ImuNoise):
    T = bag.types
    Vector3, Quaternion = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    unknown_orientation = np.zeros(9)
    unknown_orientation[0] = -1.0  # REP 145: no orientation estimate
    gyro_var = np.eye(3).ravel() * noise.gyro_noise**2 * noise.rate_hz
    accel_var = np.eye(3).ravel() * noise.accel_noise**2 * noise.rate_hz
    return T[IMU](
        header=bag.header(stamp_ns, OUSTER_IMU_FRAME),
        orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=unknown_orientation,
        angular_velocity=Vector3(x=float(gyro[0]), y=float(gyro[1]), z=float(gyro[2])),
        angular_velocity_covariance=gyro_var,
        linear_acceleration=Vector3(x=float(accel[0]), y=float(accel[1]), z=float(accel[2])),
        linear_acceleration_covariance=accel_var,
    )


def tf_static_message(bag: _BagWriter, stamp_ns: int, transforms: list[tuple[str, str, np.ndarray]]):
    """A TFMessage of ``(parent, child, parent_T_child)`` transforms."""
    T = bag.types
    out = []
    for parent, child, pose in transforms:
        q = quat_from_rotation(np.ascontiguousarray(pose[:3, :3], dtype=np.float64))
        t = pose[:3, 3]
        out.append(T["geometry_msgs/msg/TransformStamped"](
            header=bag.header(stamp_ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            ),
        ))
    return T[TF_MESSAGE](transforms=out)


def write_bag(
    seq: Sequence,
    out: Path,
    *,
    limit: int | None = None,
    storage: str = "sqlite3",
    progress: Callable[[int, int], None] | None = None,
    replace: bool = False,
) -> Path:
    """Export ``seq`` (its first ``limit`` scans and the IMU/ground truth they span) as a bag.

    ``OUT`` is a ROS 2 bag directory (``storage`` sqlite3 or mcap), or for
    ``ros1`` a directory holding ``recording.bag``; either way with
    ``ground_truth.csv`` (evalio CSV, ``world_T_imu``) in it. Topics:
    :data:`OUSTER_CLOUD_TOPIC` (PointCloud2, :data:`OUSTER_FIELDS`, organised
    rows x columns, header stamp = start of the sweep, recorded at its end),
    :data:`OUSTER_IMU_TOPIC` (Imu) and ``/tf_static`` (``os_sensor -> os_imu``
    identity, ``os_sensor -> os_lidar`` = ``imu_T_lidar``). Written to a
    temporary sibling and renamed into place: a failure leaves nothing.
    """
    if storage not in STORAGES:
        raise ValueError(f"storage must be one of {', '.join(STORAGES)}, not {storage!r}")
    out = Path(out)
    count = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    # a ROS 2 bag directory must not exist before rosbags' writer creates it
    with staged_directory(out, replace, create=storage == "ros1") as staged:
        bag_path = staged / ROS1_BAG_NAME if storage == "ros1" else staged
        _write_messages(seq, bag_path, storage, count, progress, staged)
    return out


def _write_messages(seq: Sequence, bag_path: Path, storage: str, count: int, progress, staged: Path) -> None:
    lidar = seq.lidar
    sweep_ns = int(round(NS_PER_S / lidar.rate_hz))
    imu = seq.imu()
    with _BagWriter(bag_path, storage) as bag:
        tf_conn = bag.connection(TF_STATIC_TOPIC, TF_MESSAGE, latched=True)
        cloud_conn = bag.connection(OUSTER_CLOUD_TOPIC, POINTCLOUD2)
        imu_conn = bag.connection(OUSTER_IMU_TOPIC, IMU) if len(imu) else None
        imu_next = 0

        def imu_until(stamp_ns: int) -> None:
            nonlocal imu_next
            while imu_conn is not None and imu_next < len(imu) and imu.stamps_ns[imu_next] <= stamp_ns:
                s = int(imu.stamps_ns[imu_next])
                bag.write(imu_conn, s, imu_message(bag, s, imu.gyro[imu_next], imu.accel[imu_next], seq.imu_noise))
                imu_next += 1

        end_ns = None
        for k, scan in enumerate(seq.scans(count)):
            if k == 0:
                start_ns = min(scan.stamp_ns, int(imu.stamps_ns[0]) if len(imu) else scan.stamp_ns)
                bag.write(tf_conn, start_ns, tf_static_message(bag, start_ns, [
                    (OUSTER_SENSOR_FRAME, OUSTER_IMU_FRAME, np.eye(4)),
                    (OUSTER_SENSOR_FRAME, OUSTER_LIDAR_FRAME, np.asarray(seq.imu_T_lidar, dtype=np.float64)),
                ]))
            # recorded when the driver publishes it, at the end of the sweep, after the IMU samples up to then;
            # the last sweep's end is also where the IMU stops, as in the lo-bench folder export
            end_ns = scan.stamp_ns + sweep_ns
            imu_until(end_ns)
            bag.write(cloud_conn, end_ns, pointcloud2_message(
                bag, scan.stamp_ns, OUSTER_LIDAR_FRAME, ouster_cloud(scan, lidar.rows, lidar.columns),
                lidar.rows, lidar.columns))
            if progress:
                progress(k + 1, count)
        if end_ns is None:
            raise ValueError(f"{seq.name}: no scans to write")

    gt = seq.ground_truth()
    gt = gt.slice(0, int(np.searchsorted(gt.stamps_ns, end_ns, side="left")))
    gt.metadata = {"type": "ground_truth", "sequence": seq.name}
    write_trajectory(gt, staged / GROUND_TRUTH_NAME, format="evalio")
