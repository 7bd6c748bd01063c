"""ROS bags as sequence sources.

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

The bag files are opened by :mod:`~lo_core.sources.bag_files`, clouds decoded by
:mod:`~lo_core.sources.pointcloud2`; :mod:`~lo_core.sources.bag_summary` is ``lobench inspect``'s
view and :mod:`~lo_core.sources.bag_writer` writes a sequence as a bag.
"""

from __future__ import annotations

import hashlib
import json
from collections import deque
from collections.abc import Iterator
from dataclasses import asdict, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from lo_core.se3 import pose_from_tq
from lo_core.sequence import Sequence
from lo_core.sources.bag_files import (
    IMU,
    POINTCLOUD2,
    TF_MESSAGE,
    BagFormatError,
    bag_label,
    bag_paths,
    header_stamp_ns,
    open_reader,
    pick_topic,
    read_messages,
)
from lo_core.sources.pointcloud2 import CloudArrays, columns_from_azimuth, decode_cloud
from lo_core.sources.scan_layout import (
    RING_FIELDS,
    ScanLayoutError,
    assemble_scan,
    point_times_seconds,
    recover_rings,
)
from lo_core.trajectory_files import read_trajectory
from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, NS_PER_S, Scan, Trajectory


#: what a bag without sensor description is assumed to have
DEFAULT_MIN_RANGE = 0.1
DEFAULT_MAX_RANGE = 120.0
DEFAULT_RATE_HZ = 10.0
#: clouds decoded at opening to infer the sensor layout, IMU samples read to find the IMU's frame and rate
PROBE_CLOUDS = 5
PROBE_IMU_SAMPLES = 50
GROUND_TRUTH_NAME = "ground_truth.csv"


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
        self.label = bag_label(self.paths)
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
            self.lidar_topic = pick_topic(reader, self.label, POINTCLOUD2, lidar_topic, "lidar_topic (--lidar-topic)", True)
            self.imu_topic = pick_topic(reader, self.label, IMU, imu_topic, "imu_topic (--imu-topic)", False)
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
            stamp = header_stamp_ns(msg.header)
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
            columns = columns_from_azimuth(probe)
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
                stamps.append(header_stamp_ns(msg.header))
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
