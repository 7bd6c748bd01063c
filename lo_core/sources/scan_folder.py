"""Folders of scan files (KITTI ``.bin``, ``.pcd``, ``.ply``) as sequence sources.

Layout::

    DIR/                     scan files here, or in DIR/velodyne/, DIR/scans/ or DIR/clouds/
    DIR/times.txt            optional: scan stamps (see :func:`read_times`)
    DIR/poses.txt            optional: ground truth, TUM / KITTI / evalio CSV
                             (also found as poses.csv, ground_truth.csv, groundtruth.txt)

* **Scan files** are read in name order, numbers compared as numbers
  (``2.pcd`` before ``10.pcd``, ``scan_2`` before ``scan_10``); names that
  are all stamps (``1600000000.123456.pcd``) are ordered by value. A folder
  holds one format only.

  - ``.bin``: KITTI Velodyne, float32 ``x y z intensity`` per point.
  - ``.pcd``: ascii, binary and binary_compressed, read by ``pypcd4``.
  - ``.ply``: ascii or binary, read by ``plyfile``; the ``vertex`` element
    (else the first element) holds the points.

  Fields are matched by name, case-insensitively: per-point time from
  :data:`TIME_FIELDS` (unit and origin detected by
  :func:`~lo_core.sources.scan_layout.point_times_seconds`), ring from
  :data:`RING_FIELDS` (else the row of an organised PCD, ``HEIGHT > 1``),
  intensity from :data:`INTENSITY_FIELDS`. What is missing (time, ring,
  column) is derived by :func:`~lo_core.sources.scan_layout.assemble_scan`
  and reported by :meth:`ScanFolderSequence.source_notes`.

* **Stamps**, first that applies: a times file (``--times``, or
  ``times.txt``/``timestamps.txt`` in the folder); the poses file's stamps
  when it has one row per scan (TUM, evalio CSV); the file names when they
  are epoch stamps (:func:`stamps_from_names`). Otherwise
  :class:`ScanFolderError` asks for a times file. Stamps mark the start of
  the sweep unless ``stamp_at="end"``.

* **Poses** are ``world_T_lidar`` (the usual case for folders of scans,
  e.g. KITTI), ``ground_truth()`` returns ``world_T_imu = world_T_lidar @
  lidar_T_imu`` with ``imu_T_lidar`` identity unless given; with
  ``poses_frame="imu"`` the file already holds ``world_T_imu``. KITTI poses
  carry no stamps: they need one row per scan and take the scan stamps.
  Stamped poses may have any rate but must overlap the scans in time.

* **No IMU**: :meth:`ScanFolderSequence.imu` is empty.

Files and stamps are found by :mod:`~lo_core.sources.scan_folder_files`, clouds read by
:mod:`~lo_core.sources.cloud_files`; :func:`~lo_core.sources.scan_folder_writer.write_scan_folder`
writes any sequence in this layout (atomically).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import asdict
from functools import cached_property
from pathlib import Path

import numpy as np

from lo_core.sequence import Sequence
from lo_core.sources.cloud_files import RawCloud, error_line, cloud_points, cloud_ring, read_cloud
from lo_core.sources.scan_folder_files import (
    SCAN_SUBFOLDERS,
    SCAN_SUFFIXES,
    ScanFolderError,
    find_scan_files,
    read_times,
    stamps_from_names,
)
from lo_core.sources.scan_layout import (
    INTENSITY_FIELDS,
    RING_FIELDS,
    ScanLayoutError,
    TIME_FIELDS,
    assemble_scan,
    point_times_seconds,
    count_beams,
    count_columns,
    recover_rings,
    valid_returns,
)
from lo_core.trajectory_files import TrajectoryFileError, detect_format, format_stamp, read_trajectory
from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, NS_PER_S, Scan, Trajectory

POSES_NAMES = ("poses.txt", "poses.csv", "ground_truth.csv", "groundtruth.txt")

TIMES_NAMES = ("times.txt", "timestamps.txt")

DEFAULT_RATE_HZ = 10.0




NO_IMU_NOISE = ImuNoise(gyro_noise=0.0, accel_noise=0.0, gyro_bias_walk=0.0, accel_bias_walk=0.0, grade="none")


def infer_lidar(cloud: RawCloud, stamps_ns: np.ndarray, rows: int | None = None) -> tuple[LidarParams, str]:
    """Sensor parameters from the first scan and the stamps, and a note saying how; ``rows``
    is the beam count to use when the cloud has no ring field."""
    how = []
    if len(stamps_ns) > 1:
        rate = round(NS_PER_S / float(np.median(np.diff(stamps_ns))), 3)
        how.append(f"rate {rate:g} Hz from the scan stamps")
    else:
        rate = DEFAULT_RATE_HZ
        how.append(f"rate {rate:g} Hz assumed (one scan)")
    points = cloud_points(cloud)
    valid = valid_returns(np.ascontiguousarray(points))
    points = points[valid]
    if len(points) == 0:
        raise ScanFolderError(f"{cloud.path}: no valid points to infer the sensor from; give the LiDAR parameters")
    ring, ring_source = cloud_ring(cloud)
    if ring is not None:
        ring = np.asarray(ring)[valid]
        if ring.dtype.kind not in "uif" or ring.min() < 0 or not np.all(ring == np.round(ring)):
            raise ScanFolderError(f"{cloud.path}: {ring_source} holds values that are not ring numbers")
        ring = ring.astype(np.int64)
        # an organised cloud's bottom rows may hold no returns at all
        rows = cloud.height if ring_source == "row of the organised cloud" else int(ring.max()) + 1
        how.append(f"{rows} rows from {ring_source}")
    elif rows is not None:
        how.append(f"{rows} rows given")
        ring = recover_rings(points, rows)
    else:
        rows = count_beams(points)
        if rows == 0:
            raise ScanFolderError(
                f"{cloud.path}: no ring field ({', '.join(RING_FIELDS)}) and no distinct beams in the elevation "
                f"angles; give the number of beams (--lidar-rows N) or the sensor (--sensor NAME)"
            )
        how.append(f"{rows} rows from the beams seen in the elevation angles")
        ring = recover_rings(points, rows)
    if cloud.height > 1 and ring_source == "row of the organised cloud":
        columns = cloud.width
        how.append(f"{columns} columns from the cloud width")
    else:
        columns = count_columns(points, ring)
        how.append(f"{columns} columns from the azimuth step")
    ranges = np.linalg.norm(points, axis=1)
    min_range = float(np.floor(ranges.min() * 10) / 10)
    max_range = float(np.ceil(ranges.max()))
    how.append(f"ranges {min_range:g}..{max_range:g} m from the first scan")
    lidar = LidarParams(rows=rows, columns=columns, min_range=min_range, max_range=max_range, rate_hz=rate,
                        model=f"from {cloud.path.name}")
    return lidar, "inferred from the first scan: " + ", ".join(how)


class ScanFolderSequence(Sequence):
    """A folder of scan files, with optional times and poses files (see the module docstring)."""

    def __init__(
        self,
        path: Path | str,
        *,
        poses: Path | str | None = None,
        times: Path | str | None = None,
        lidar: LidarParams | None = None,
        lidar_rows: int | None = None,
        imu_T_lidar: np.ndarray | None = None,
        name: str | None = None,
        dataset: str = "folder",
        stamp_at: str = "start",
        poses_frame: str = "lidar",
    ):
        if stamp_at not in ("start", "end"):
            raise ValueError(f"stamp_at must be 'start' or 'end', not {stamp_at!r}")
        if poses_frame not in ("lidar", "imu"):
            raise ValueError(f"poses_frame must be 'lidar' or 'imu', not {poses_frame!r}")
        self.path = Path(path)
        if not self.path.is_dir():
            raise ScanFolderError(f"{self.path}: not a directory")
        self.scan_dir, self._files = find_scan_files(self.path)
        if not self._files:
            raise ScanFolderError(
                f"{self.path}: no scan files ({', '.join('*' + s for s in SCAN_SUFFIXES)}) in it "
                f"or in {', '.join(s + '/' for s in SCAN_SUBFOLDERS)}"
            )
        suffixes = sorted({f.suffix.lower() for f in self._files})
        if len(suffixes) > 1:
            raise ScanFolderError(f"{self.scan_dir}: mixes {' and '.join(suffixes)} scan files; keep one format")
        self.format = suffixes[0][1:]
        self.name = name or f"{dataset}/{self.path.resolve().name}"
        self.dataset = dataset
        self.stamp_at = stamp_at
        self.poses_frame = poses_frame
        self._notes: dict[str, str] = {}
        self.times_path = self._find(times, TIMES_NAMES, "times")
        self.poses_path = self._find(poses, POSES_NAMES, "poses")
        poses = self._read_poses_file()
        self.stamps_ns = self._resolve_stamps(poses)
        self._poses = self._align_poses(poses)

        self.imu_noise = NO_IMU_NOISE
        self.imu_T_lidar = np.eye(4) if imu_T_lidar is None else np.asarray(imu_T_lidar, dtype=np.float64).reshape(4, 4)
        self._given = {"lidar": lidar, "imu_T_lidar": imu_T_lidar}
        if lidar is None:
            self.lidar, self._notes["lidar_params"] = infer_lidar(read_cloud(self._files[0]), self.stamps_ns,
                                                                  lidar_rows)
        else:
            self.lidar = lidar
            self._notes["lidar_params"] = "given"
        self._notes["imu"] = "none: a folder of scans has no IMU"
        self._notes["extrinsic"] = "given" if imu_T_lidar is not None else "identity (none given)"

    def _find(self, given: Path | str | None, names: tuple[str, ...], what: str) -> Path | None:
        if given is not None:
            given = Path(given)
            if not given.is_file():
                raise ScanFolderError(f"{given}: {what} file does not exist")
            return given
        for directory in dict.fromkeys((self.path, self.scan_dir)):
            for candidate in names:
                if (directory / candidate).is_file():
                    return directory / candidate
        return None

    # ----------------------------------------------------------- stamps and poses

    def _read_poses_file(self) -> tuple[str, Trajectory] | None:
        if self.poses_path is None:
            return None
        try:
            fmt = detect_format(self.poses_path)
            return fmt, read_trajectory(self.poses_path, fmt)
        except TrajectoryFileError as e:
            raise ScanFolderError(str(e)) from None

    def _resolve_stamps(self, poses: tuple[str, Trajectory] | None) -> np.ndarray:
        if self.times_path is not None:
            self._notes["stamps"] = f"from {self.times_path}"
            return read_times(self.times_path, self._files)
        stamped = poses is not None and poses[0] != "kitti"
        if stamped and len(poses[1]) == len(self._files):
            self._notes["stamps"] = f"from the poses file {self.poses_path} (one pose per scan)"
            return poses[1].stamps_ns.copy()
        named = stamps_from_names(self._files)
        if named is not None:
            self._notes["stamps"] = named[1]
            return named[0]
        if stamped:
            raise ScanFolderError(
                f"{self.poses_path}: {len(poses[1])} poses for {len(self._files)} scan files in {self.scan_dir}, "
                f"so its stamps cannot be the scans' stamps; give a times file (--times)"
            )
        why = "KITTI poses carry no stamps, " if poses is not None else ""
        raise ScanFolderError(
            f"{self.scan_dir}: no scan stamps: {why}no times file ({'/'.join(TIMES_NAMES)}) and the file names "
            f"are not stamps; give a times file (--times)"
        )

    def _align_poses(self, poses: tuple[str, Trajectory] | None) -> Trajectory | None:
        """The poses on the scans' clock, checked against the scans."""
        if poses is None:
            self._notes["ground_truth"] = "none"
            return None
        fmt, trajectory = poses
        count = len(self._files)
        if fmt == "kitti":
            if len(trajectory) != count:
                raise ScanFolderError(
                    f"{self.poses_path}: {len(trajectory)} KITTI poses for {count} scan files in {self.scan_dir}; "
                    f"KITTI poses need one row per scan"
                )
            trajectory = Trajectory(self.stamps_ns.copy(), trajectory.poses)
        else:
            first, last = trajectory.stamps_ns[0], trajectory.stamps_ns[-1]
            inside = int(((self.stamps_ns >= first) & (self.stamps_ns <= last)).sum())
            if inside == 0:
                raise ScanFolderError(
                    f"{self.poses_path}: poses span {format_stamp(int(first))}..{format_stamp(int(last))} s but the "
                    f"{count} scans in {self.scan_dir} span {format_stamp(int(self.stamps_ns[0]))}.."
                    f"{format_stamp(int(self.stamps_ns[-1]))} s (stamps {self._notes['stamps']}): no overlap"
                )
            if inside < count:
                self._notes["ground_truth_span"] = f"{count - inside} of {count} scans lie outside the poses' span"
        frame = "world_T_imu" if self.poses_frame == "imu" else "world_T_lidar"
        self._notes["ground_truth"] = f"{self.poses_path} ({fmt}, {frame})"
        trajectory.metadata = {"type": "ground_truth", "sequence": self.name}
        return trajectory

    @property
    def has_ground_truth(self) -> bool:
        return self._poses is not None

    def ground_truth(self) -> Trajectory:
        if self._poses is None:
            raise ScanFolderError(
                f"{self.path}: no ground truth: give a poses file (--gt FILE) or put one of "
                f"{', '.join(POSES_NAMES)} in the folder"
            )
        if self.poses_frame == "imu":
            return self._poses
        return self._poses.right_multiplied(self.lidar_T_imu)

    # ----------------------------------------------------------- scans

    def scan_count(self) -> int:
        return len(self._files)

    @property
    def files(self) -> list[Path]:
        return list(self._files)

    def read_scan(self, k: int) -> Scan:
        """Scan ``k`` on its own."""
        return self._read_scan(k)[0]

    def _read_scan(self, k: int) -> tuple[Scan, dict[str, str]]:
        cloud = read_cloud(self._files[k])
        return scan_from_cloud(cloud, int(self.stamps_ns[k]), self.lidar, self.stamp_at)

    @cached_property
    def _scan_notes(self) -> dict[str, str]:
        # the files of a folder share one layout, so what the first lacks they all lack
        return self._read_scan(0)[1]

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        for k in range(len(self._files[:limit])):
            yield self.read_scan(k)

    def imu(self) -> ImuMeasurements:
        return ImuMeasurements(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)))

    def source_notes(self) -> dict[str, str]:
        notes = {**self._notes, **self._scan_notes}
        notes.setdefault("stamp", f"scan stamps taken as the {self.stamp_at} of the sweep")
        return notes

    @cached_property
    def _digest(self) -> str:
        h = hashlib.sha256()
        extra = [p for p in (self.times_path, self.poses_path) if p is not None]
        for f in [*self._files, *extra]:
            h.update(f.name.encode() + b"\0")
            with open(f, "rb") as stream:
                while chunk := stream.read(1 << 20):
                    h.update(chunk)
        lidar, extrinsic = self._given["lidar"], self._given["imu_T_lidar"]
        choice = {
            "stamp_at": self.stamp_at,
            "poses_frame": self.poses_frame,
            "lidar": asdict(lidar) if lidar else None,
            "imu_T_lidar": None if extrinsic is None else np.asarray(extrinsic, dtype=np.float64).ravel().tolist(),
        }
        h.update(json.dumps(choice, sort_keys=True).encode())
        return h.hexdigest()

    def digest(self) -> str:
        return self._digest


def scan_from_cloud(cloud: RawCloud, stamp_ns: int, lidar: LidarParams, stamp_at: str = "start") -> tuple[Scan, dict[str, str]]:
    """A :class:`Scan` from one file's fields, and notes on what was read or derived."""
    notes: dict[str, str] = {}
    try:
        t = None
        time_field = cloud.first(TIME_FIELDS)
        if time_field is not None:
            t, notes["point_time"] = point_times_seconds(cloud.fields[time_field], stamp_ns, lidar.sweep_seconds,
                                                         field=time_field)
        ring, ring_source = cloud_ring(cloud)
        col = None
        if ring_source == "row of the organised cloud" and cloud.width == lidar.columns:
            col = np.tile(np.arange(cloud.width, dtype=np.int32), cloud.height)
        intensity_field = cloud.first(INTENSITY_FIELDS)
        intensity = None if intensity_field is None else cloud.fields[intensity_field].astype(np.float32)
        scan, derived = assemble_scan(stamp_ns, cloud_points(cloud), lidar, t=t, ring=ring, col=col,
                                      intensity=intensity, stamp_at=stamp_at)
    except ScanLayoutError as e:
        raise ScanFolderError(f"{cloud.path}: {e}") from None
    if ring is not None:
        notes["ring"] = f"from {ring_source}"
    if col is not None:
        notes["col"] = "from the organised cloud's column"
    for key, value in derived.items():
        notes[key] = f"{notes[key]}, {value}" if key in notes else value
    return scan, notes


def summarise_folder(path: Path | str) -> dict:
    """What ``lobench inspect`` shows about a folder of scans; reads the first scan and file headers only."""
    path = Path(path)
    scan_dir, files = find_scan_files(path)
    if not files:
        raise ScanFolderError(f"{path}: no scan files ({', '.join('*' + s for s in SCAN_SUFFIXES)})")
    counts = np.array([_stored_points(f) for f in files])
    first = read_cloud(files[0])
    summary: dict = {
        "path": str(path),
        "kind": "folder of scans",
        "scan_folder": str(scan_dir),
        "scans": len(files),
        "formats": sorted({f.suffix.lower()[1:] for f in files}),
        "first_scan": files[0].name,
        "last_scan": files[-1].name,
        "fields": dict(first.dtypes),
        "organised": f"{first.width} x {first.height}" if first.height > 1 else "no",
        "points_per_scan": {"min": int(counts.min()), "median": float(np.median(counts)), "max": int(counts.max())},
    }
    valid = valid_returns(np.ascontiguousarray(cloud_points(first)))
    summary["valid_points_first_scan"] = int(valid.sum())
    try:
        seq = ScanFolderSequence(path)
    except ScanFolderError as e:
        summary["sequence_error"] = str(e)
        seq = None
    time_field = first.first(TIME_FIELDS)
    ring, ring_source = cloud_ring(first)
    if seq is not None:
        stamps = seq.stamps_ns
        summary["stamps"] = seq._notes["stamps"]
        summary["stamps_span_s"] = [format_stamp(int(stamps[0])), format_stamp(int(stamps[-1]))]
        summary["duration_s"] = round(float(stamps[-1] - stamps[0]) / NS_PER_S, 6)
        summary["rate_hz"] = (round(NS_PER_S / float(np.median(np.diff(stamps))), 3) if len(stamps) > 1 else None)
        summary["lidar"] = {**asdict(seq.lidar), "how": seq._notes["lidar_params"]}
        summary["poses"] = seq._notes["ground_truth"]
        if time_field is not None:
            try:
                t, how = point_times_seconds(first.fields[time_field][valid], int(stamps[0]), seq.lidar.sweep_seconds,
                                             field=time_field)
                summary["point_time"] = {"how": how, "range_s": [float(t.min()), float(t.max())]}
            except ScanLayoutError as e:
                summary["point_time"] = f"unreadable: {e}"
    else:
        poses = next((path / n for n in POSES_NAMES if (path / n).is_file()), None)
        summary["poses"] = str(poses) if poses else "none"
    if time_field is None:
        summary["point_time"] = "none (derived from azimuth)"
    elif seq is None:
        raw = first.fields[time_field]
        summary["point_time"] = {"field": time_field, "raw_range": [raw.min().item(), raw.max().item()]}
    if ring is not None:
        summary["rings"] = {"from": ring_source, "count": int(len(np.unique(np.asarray(ring)[valid])))}
    else:
        summary["rings"] = {"from": "elevation angles", "count": count_beams(cloud_points(first)[valid])}
    return summary


def _stored_points(path: Path) -> int:
    """Points a file stores, from its size or header alone."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".bin":
            return path.stat().st_size // 16
        if suffix == ".pcd":
            with open(path, "rb") as stream:
                for _ in range(64):
                    line = stream.readline().decode("ascii", "replace").split()
                    if line and line[0].upper() == "POINTS":
                        return int(line[1])
                    if line and line[0].upper() == "DATA":
                        break
            raise ScanFolderError(f"{path}: PCD header has no POINTS line")
        from plyfile import PlyData

        ply = PlyData.read(str(path), mmap="r")
        names = [e.name for e in ply.elements]
        return (ply["vertex"] if "vertex" in names else ply.elements[0]).count
    except ScanFolderError:
        raise
    except Exception as e:
        raise ScanFolderError(f"{path}: cannot read the header: {error_line(e)}") from None
