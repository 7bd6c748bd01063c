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

:func:`write_scan_folder` writes any sequence in this layout (atomically).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from decimal import Decimal, InvalidOperation
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml

from lo_core.atomic import staged_directory
from lo_core.sequence import Sequence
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
from lo_core.trajectory_files import TrajectoryFileError, format_stamp, detect_format, read_trajectory, write_trajectory
from lo_core.types import NS_PER_S, ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory

SCAN_SUFFIXES = (".bin", ".pcd", ".ply")
SCAN_SUBFOLDERS = ("velodyne", "scans", "clouds")
POSES_NAMES = ("poses.txt", "poses.csv", "ground_truth.csv", "groundtruth.txt")
TIMES_NAMES = ("times.txt", "timestamps.txt")

#: field names, in order of preference, matched case-insensitively (as in bags)

#: epoch stamps in file names and times files: the unit is told by magnitude,
#: each range covering the years 1973..5138 in its unit
STAMP_UNITS = (("s", 1e8, 1e11, NS_PER_S), ("ms", 1e11, 1e14, 1_000_000), ("us", 1e14, 1e17, 1_000), ("ns", 1e17, 1e20, 1))

DEFAULT_RATE_HZ = 10.0
#: gaps in sorted elevation this many times wider than the next narrower one separate beams
BEAM_GAP_RATIO = 4.0
#: gaps narrower than this (in elevation sine, ~0.0006 degrees) are rounding, not structure
BEAM_GAP_FLOOR = 1e-5
#: beams are counted from points at least this far (horizontally): near points smear the elevations
BEAM_COUNT_MIN_RANGE = 1.0

NO_IMU_NOISE = ImuNoise(gyro_noise=0.0, accel_noise=0.0, gyro_bias_walk=0.0, accel_bias_walk=0.0, grade="none")


class ScanFolderError(ValueError):
    """A folder of scans that cannot be read; the message names the file at fault."""


# ------------------------------------------------------------------ finding files


def natural_key(name: str) -> tuple:
    """Sort key comparing runs of digits as numbers: ``scan_2`` < ``scan_10``."""
    # re.split with a group alternates text, digits, text...: equal positions hold equal types
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts)), name


def sort_scan_files(files: list[Path]) -> list[Path]:
    """Numeric names (stamps or indices) by value, anything else in natural order."""
    values = [_number(f.stem) for f in files]
    if files and all(v is not None for v in values):
        return [f for _, f in sorted(zip(values, files), key=lambda vf: (vf[0], vf[1].name))]
    return sorted(files, key=lambda f: natural_key(f.name))


def _number(text: str) -> Decimal | None:
    if not re.fullmatch(r"\d+(\.\d+)?", text):
        return None
    return Decimal(text)


def _scan_files_in(directory: Path) -> list[Path]:
    return [f for f in directory.iterdir() if f.suffix.lower() in SCAN_SUFFIXES and f.is_file()]


def _is_lobench_folder(path: Path) -> bool:
    meta = path / "sequence.yaml"
    if not meta.is_file():
        return False
    try:
        data = yaml.safe_load(meta.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and str(data.get("format", "")).startswith("lobench-folder")


def find_scan_files(path: Path) -> tuple[Path, list[Path]]:
    """(folder holding the scans, sorted scan files); the folder itself first, then its scan subfolders."""
    for directory in (path, *(path / name for name in SCAN_SUBFOLDERS)):
        if directory.is_dir():
            files = _scan_files_in(directory)
            if files:
                return directory, sort_scan_files(files)
    return path, []


def is_scan_folder(path: Path | str) -> bool:
    """A directory with scan files, directly or in a scan subfolder, that is not a lo-bench folder."""
    path = Path(path)
    if not path.is_dir() or _is_lobench_folder(path):
        return False
    return bool(find_scan_files(path)[1])


# ------------------------------------------------------------------ reading clouds


@dataclass
class RawCloud:
    """A scan file's fields as stored (lower-case names, 1-D arrays in file order)."""

    path: Path
    fields: dict[str, np.ndarray]
    dtypes: dict[str, str]  # field -> dtype as stored, for ``inspect``
    height: int = 1  # > 1: an organised cloud, rows of ``width`` points
    width: int = 0

    def __len__(self) -> int:
        return len(next(iter(self.fields.values()))) if self.fields else 0

    def first(self, candidates: tuple[str, ...]) -> str | None:
        return find_field(self.fields, candidates)


def read_cloud(path: Path | str) -> RawCloud:
    """Read one scan file; any failure is a :class:`ScanFolderError` naming it."""
    path = Path(path)
    suffix = path.suffix.lower()
    reader = {".bin": _read_bin, ".pcd": _read_pcd, ".ply": _read_ply}.get(suffix)
    if reader is None:
        raise ScanFolderError(f"{path}: not a scan file (expected one of {', '.join(SCAN_SUFFIXES)})")
    try:
        if path.stat().st_size == 0:  # an interrupted copy or recording, most often
            raise ScanFolderError(f"{path}: the file is empty (0 bytes)")
        cloud = reader(path)
    except ScanFolderError:
        raise
    except OSError as e:
        raise ScanFolderError(f"{path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # the libraries raise anything from ValueError to struct.error on corrupt files
        kind = suffix[1:].upper()
        raise ScanFolderError(f"{path}: not a readable {kind} file: {_one_line(e)}") from None
    missing = [c for c in "xyz" if c not in cloud.fields]
    if missing:
        raise ScanFolderError(
            f"{path}: no {'/'.join(missing)} field; fields present: {', '.join(cloud.fields) or 'none'}"
        )
    return cloud


def _one_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


def _read_bin(path: Path) -> RawCloud:
    size = path.stat().st_size
    if size % 16:
        raise ScanFolderError(
            f"{path}: {size} bytes is not a whole number of KITTI points (4 float32 x, y, z, intensity = 16 bytes)"
        )
    data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    fields = {name: data[:, i] for i, name in enumerate(("x", "y", "z", "intensity"))}
    return RawCloud(path, fields, {name: "float32" for name in fields}, 1, len(data))


def _pcd_header(path: Path):
    """The PCD header (pypcd4's MetaData) and the byte offset of the data, checked against the file size."""
    from pydantic import ValidationError
    from pypcd4 import Encoding, MetaData

    lines = []
    with open(path, "rb") as stream:
        while len(lines) < 10:  # a PCD header has ten entries, DATA last
            raw = stream.readline()
            if not raw:
                break
            line = raw.decode("utf-8", "replace").strip()
            if line and not line.startswith("#"):
                lines.append(line)
                if line.upper().startswith("DATA"):
                    break
        offset = stream.tell()
    try:
        meta = MetaData.parse_header(lines)
    except ValidationError as e:
        problems = "; ".join(f"{'.'.join(map(str, err['loc'])).upper()}: {err['msg']}" for err in e.errors()[:3])
        raise ScanFolderError(f"{path}: not a PCD header ({problems})") from None
    if meta.data == Encoding.BINARY:
        need = meta.points * meta.build_dtype().itemsize
        have = path.stat().st_size - offset
        if have < need:
            raise ScanFolderError(
                f"{path}: binary data holds {have} bytes, POINTS {meta.points} need {need} (truncated?)"
            )
    return meta


def _read_pcd(path: Path) -> RawCloud:
    from pypcd4 import PointCloud

    _pcd_header(path)
    cloud = PointCloud.from_path(path)
    meta = cloud.metadata
    data = np.atleast_1d(cloud.pc_data)  # ascii with one point comes back 0-d
    if len(data) != meta.points:
        raise ScanFolderError(f"{path}: header says POINTS {meta.points} but the file holds {len(data)} (truncated?)")
    if meta.width * meta.height != meta.points:
        raise ScanFolderError(f"{path}: WIDTH {meta.width} x HEIGHT {meta.height} is not POINTS {meta.points}")
    fields, dtypes = {}, {}
    for name, count in zip(meta.fields, meta.count):
        if count != 1 or name.startswith("#"):
            continue  # padding ("_") and array fields carry nothing a scan uses
        fields.setdefault(name.lower(), data[name])
        dtypes.setdefault(name.lower(), str(data.dtype[name]))
    return RawCloud(path, fields, dtypes, meta.height, meta.width)


def _read_ply(path: Path) -> RawCloud:
    from plyfile import PlyData

    # memory-mapped binary reads whole arrays; without mmap plyfile parses row by row (300x slower)
    ply = PlyData.read(str(path))
    if not ply.elements:
        raise ScanFolderError(f"{path}: PLY file has no elements")
    names = [e.name for e in ply.elements]
    element = ply["vertex"] if "vertex" in names else ply.elements[0]
    data = element.data
    fields, dtypes = {}, {}
    for name in data.dtype.names:
        if data.dtype[name].kind == "O":
            continue  # list properties (faces)
        fields.setdefault(name.lower(), np.array(data[name]))  # a copy: the map must not outlive the call
        dtypes.setdefault(name.lower(), str(data.dtype[name].newbyteorder("=")))
    return RawCloud(path, fields, dtypes, 1, len(data))


def cloud_points(cloud: RawCloud) -> np.ndarray:
    return np.column_stack([cloud.fields[c].astype(np.float64) for c in "xyz"])


def cloud_ring(cloud: RawCloud) -> tuple[np.ndarray | None, str | None]:
    """(ring labels, where from): the ring field, else the row of an organised cloud."""
    name = cloud.first(RING_FIELDS)
    if name is not None:
        return cloud.fields[name], f"field {name!r}"
    if cloud.height > 1:
        return np.repeat(np.arange(cloud.height, dtype=np.int32), cloud.width), "row of the organised cloud"
    return None, None


# ------------------------------------------------------------------ stamps


def _stamp_unit(value: Decimal) -> tuple[str, int] | None:
    for unit, lo, hi, unit_ns in STAMP_UNITS:
        if lo <= value < hi:
            return unit, unit_ns
    return None


def stamps_from_names(files: list[Path]) -> tuple[np.ndarray, str] | None:
    """Stamps (int64 ns) when every file name is an epoch stamp in one unit, increasing.

    A name like ``1600000000.123456789`` is seconds; a whole number is s, ms,
    us or ns by its magnitude (:data:`STAMP_UNITS`). Index names such as
    KITTI's ``000042`` are too small to be stamps and give None.
    """
    values = [_number(f.stem) for f in files]
    if not files or any(v is None for v in values):
        return None
    units = {_stamp_unit(v) for v in values}
    if len(units) != 1 or None in units:
        return None
    unit, unit_ns = units.pop()
    if unit != "s" and any(v != v.to_integral_value() for v in values):
        return None
    stamps = np.array([int(v * unit_ns) for v in values], dtype=np.int64)
    if len(stamps) > 1 and (np.diff(stamps) <= 0).any():
        return None
    return stamps, f"from the file names ({unit} since the epoch)"


def _parse_time(path: Path, line_number: int, text: str) -> int:
    """One stamp: seconds (any decimal/exponent form), or a whole number of ms/us/ns by magnitude."""
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise ScanFolderError(f"{path}:{line_number}: cannot parse time {text!r} as a number") from None
    if not value.is_finite():
        raise ScanFolderError(f"{path}:{line_number}: non-finite time {text!r}")
    unit_ns = NS_PER_S
    if re.fullmatch(r"\d+", text):
        found = _stamp_unit(value)
        unit_ns = found[1] if found else NS_PER_S
    return int((value * unit_ns).to_integral_value())


def _parse_datetime(path: Path, line_number: int, day: str, clock: str) -> int:
    """``2011-09-26 13:02:25.964389445`` (KITTI raw), UTC, to the nanosecond."""
    whole, _, fraction = clock.partition(".")
    try:
        moment = datetime.strptime(f"{day} {whole}", "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
        nanoseconds = int((fraction or "0").ljust(9, "0")[:9])
    except ValueError:
        raise ScanFolderError(f"{path}:{line_number}: cannot parse {day} {clock!r} as a date and time") from None
    return int(moment.timestamp()) * NS_PER_S + nanoseconds


def read_times(path: Path, files: list[Path]) -> np.ndarray:
    """Scan stamps (int64 ns, one per file of ``files``) from a times file.

    Accepted, one scan a line (blank and ``#`` lines skipped):

    * ``STAMP``: one per scan, in scan order (KITTI odometry ``times.txt``).
      Seconds, e.g. ``0.103``, ``1.036e-01``, ``1600000000.123456789``; a
      whole number of 11+ digits is ms, us or ns since the epoch by magnitude.
    * ``INDEX STAMP``: INDEX is the number in the scan's file name
      (``000012.bin`` is 12) or, when those do not all appear, the scan's
      0-based position in name order. Every scan needs exactly one line.
    * ``YYYY-MM-DD HH:MM:SS.fffffffff``: KITTI raw ``timestamps.txt``, UTC.
    """
    rows: list[tuple[int, str | None, int]] = []  # (line, index text, stamp)
    with open(path) as stream:
        for line_number, line in enumerate(stream, start=1):
            text = line.strip()
            if not text or text.startswith("#"):
                continue
            parts = text.replace(",", " ").split()
            if len(parts) == 1:
                rows.append((line_number, None, _parse_time(path, line_number, parts[0])))
            elif len(parts) == 2 and re.fullmatch(r"\d{4}-\d\d-\d\d", parts[0]):
                rows.append((line_number, None, _parse_datetime(path, line_number, *parts)))
            elif len(parts) == 2:
                if not re.fullmatch(r"\d+", parts[0]):
                    raise ScanFolderError(f"{path}:{line_number}: index {parts[0]!r} is not a whole number")
                rows.append((line_number, parts[0], _parse_time(path, line_number, parts[1])))
            else:
                raise ScanFolderError(
                    f"{path}:{line_number}: expected STAMP, INDEX STAMP or a date and time, found {len(parts)} columns"
                )
    if not rows:
        raise ScanFolderError(f"{path}: holds no times")
    if len({r[1] is None for r in rows}) > 1:
        raise ScanFolderError(f"{path}: mixes lines with and without an index")
    if rows[0][1] is None:
        if len(rows) != len(files):
            raise ScanFolderError(f"{path}: {len(rows)} times for {len(files)} scan files in {files[0].parent}")
        stamps = np.array([r[2] for r in rows], dtype=np.int64)
        lines = [r[0] for r in rows]
    else:
        stamps, lines = _indexed_times(path, rows, files)
    steps = np.diff(stamps)
    if (steps <= 0).any():
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ScanFolderError(f"{path}:{lines[k]}: time of scan {files[k].name} is not after that of {files[k - 1].name}")
    return stamps


def _indexed_times(path: Path, rows, files: list[Path]) -> tuple[np.ndarray, list[int]]:
    by_index: dict[int, tuple[int, int]] = {}
    for line_number, index, stamp in rows:
        if int(index) in by_index:
            raise ScanFolderError(f"{path}:{line_number}: index {index} repeats line {by_index[int(index)][0]}")
        by_index[int(index)] = (line_number, stamp)
    names = [_number(f.stem) for f in files]
    if all(n is not None and n == n.to_integral_value() and int(n) in by_index for n in names):
        keys = [int(n) for n in names]
    elif all(k in by_index for k in range(len(files))):
        keys = list(range(len(files)))
    else:
        missing = next(f.name for k, f in enumerate(files) if k not in by_index)
        raise ScanFolderError(
            f"{path}: no line for scan {missing}; indices must be the numbers in the file names "
            f"or the 0-based scan positions ({len(by_index)} lines for {len(files)} scans)"
        )
    return np.array([by_index[k][1] for k in keys], dtype=np.int64), [by_index[k][0] for k in keys]


# ------------------------------------------------------------------ sensor inference


def count_beams(points: np.ndarray) -> int:
    """How many beams (rings) a sweep's elevations show: 1 + the number of wide gaps.

    Elevation sines of points beyond ``BEAM_COUNT_MIN_RANGE`` are sorted; the
    gaps between beams are far wider than any gap inside a beam, so the beam
    count is where the sorted gap widths drop the most (by at least
    ``BEAM_GAP_RATIO``; gaps under ``BEAM_GAP_FLOOR`` count as that floor, so
    float rounding inside a beam makes no drop). 0 when there is no such
    drop (no rings: e.g. Livox). Beams without returns in this sweep are not
    counted.
    """
    points = np.asarray(points, dtype=np.float64)
    horizontal = np.hypot(points[:, 0], points[:, 1])
    far = horizontal >= BEAM_COUNT_MIN_RANGE
    if far.sum() < 2:
        far = horizontal > 0
    sine = np.sort(points[far, 2] / np.linalg.norm(points[far], axis=1))
    gaps = np.sort(np.diff(sine))[::-1]
    gaps = gaps[: 1024 + 1]  # no sensor has more beams
    if len(gaps) < 2 or gaps[0] <= 0:
        return 1 if len(sine) else 0
    drops = gaps[:-1] / np.maximum(gaps[1:], BEAM_GAP_FLOOR)
    k = int(np.argmax(drops))
    return k + 2 if drops[k] >= BEAM_GAP_RATIO else 0


def count_columns(points: np.ndarray, row: np.ndarray) -> int:
    """Columns of the sweep from the azimuth step between neighbouring points of a ring
    (robust to missing returns, unlike the number of points per ring)."""
    azimuth = np.arctan2(points[:, 1], points[:, 0])
    steps = []
    for r in np.unique(row):
        a = np.sort(azimuth[row == r])
        d = np.diff(a)
        steps.append(d[d > 1e-9])
    steps = np.concatenate(steps) if steps else np.zeros(0)
    if len(steps) == 0:
        return max(1, int(np.bincount(row).max()) if len(row) else 1)
    return max(1, int(round(2 * np.pi / float(np.median(steps)))))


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


# ------------------------------------------------------------------ the sequence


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


# ------------------------------------------------------------------ summary (lobench inspect)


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
        raise ScanFolderError(f"{path}: cannot read the header: {_one_line(e)}") from None


# ------------------------------------------------------------------ writing


def write_scan_folder(
    seq: Sequence,
    out: Path | str,
    *,
    format: str = "bin",
    limit: int | None = None,
    replace: bool = False,
    pcd_encoding: str = "binary",
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Export ``seq`` as a folder of scans: ``scans/NNNNNN.<format>``, ``times.txt``, ``poses.txt``.

    * ``bin``: KITTI float32 x, y, z, intensity (no time, no ring).
    * ``pcd`` (``pcd_encoding`` ascii, binary or binary_compressed) and ``ply``
      (binary little-endian): x, y, z, intensity float32, ``t`` float64
      seconds since the scan stamp, ``ring`` uint16 (0 = highest beam).
    * ``times.txt``: the scan stamps (start of sweep), epoch seconds.
    * ``poses.txt``: TUM, the ground truth of the LiDAR frame (``world_T_lidar``)
      at the scan stamps, so read back with the sequence's ``imu_T_lidar`` it
      gives the same ``world_T_imu``; left out if ``seq`` has no ground truth.

    Written to a temporary sibling and renamed into place; an existing
    non-empty ``out`` is refused unless ``replace``.
    """
    if format not in ("bin", "pcd", "ply"):
        raise ValueError(f"format must be bin, pcd or ply, not {format!r}")
    if pcd_encoding not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"pcd_encoding must be ascii, binary or binary_compressed, not {pcd_encoding!r}")
    out = Path(out)
    count = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    with staged_directory(out, replace) as tmp:
        (tmp / "scans").mkdir()
        stamps = []
        for k, scan in enumerate(seq.scans(count)):
            _write_scan(scan, tmp / "scans" / f"{k:06d}.{format}", format, pcd_encoding)
            stamps.append(scan.stamp_ns)
            if progress:
                progress(k + 1, count)
        (tmp / "times.txt").write_text("".join(format_stamp(s) + "\n" for s in stamps))
        if stamps and seq.has_ground_truth:
            stamps_ns = np.array(stamps, dtype=np.int64)
            poses = seq.ground_truth_lidar().interpolate(stamps_ns)
            write_trajectory(Trajectory(stamps_ns, poses), tmp / "poses.txt", format="tum")
    return out


def _write_scan(scan: Scan, path: Path, format: str, pcd_encoding: str) -> None:
    points = scan.points.astype(np.float32)
    if format == "bin":
        np.column_stack([points, scan.intensity.astype(np.float32)]).astype(np.float32).tofile(path)
        return
    columns = [points[:, 0], points[:, 1], points[:, 2], scan.intensity.astype(np.float32),
               scan.t.astype(np.float64), scan.row.astype(np.uint16)]
    names = ("x", "y", "z", "intensity", "t", "ring")
    types = (np.float32, np.float32, np.float32, np.float32, np.float64, np.uint16)
    if format == "pcd":
        from pypcd4 import Encoding, PointCloud

        PointCloud.from_points(columns, names, types).save(path, encoding=Encoding(pcd_encoding))
        return
    from plyfile import PlyData, PlyElement

    vertices = np.empty(len(scan), dtype=list(zip(names, types)))
    for name, values in zip(names, columns):
        vertices[name] = values
    PlyData([PlyElement.describe(vertices, "vertex")]).write(str(path))
