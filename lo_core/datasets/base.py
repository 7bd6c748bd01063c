"""What a public dataset definition holds, where its files live, and its ground-truth files.

A definition is pure data (topics, sensor parameters, calibration, file names
and the native ground-truth format); nothing here touches the disk until a
sequence is located or opened, so listing the catalogue stays fast.

Data roots, searched in order for ``<root>/<dataset>/<sequence>/<file>``:

1. ``$LOBENCH_DATA`` (default ``~/lobench-data``);
2. ``$EVALIO_DATA`` when set: evalio stores each download as
   ``$EVALIO_DATA/<dataset>/<sequence>/`` with the dataset's own file names,
   and the dataset and sequence names here are evalio's, so an evalio
   download is used as it is.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from lo_core.se3 import pose_from_tq, poses_from_tq, quat_from_rotation, se3_inverse
from lo_core.trajectory_files import (
    TrajectoryFileError,
    _check_column_count,
    _check_quaternion,
    _data_lines,
    _parse_floats,
    _parse_stamp_ns,
)
from lo_core.types import NS_PER_S, ImuNoise, LidarParams, Trajectory

DATA_ENV = "LOBENCH_DATA"
EVALIO_ENV = "EVALIO_DATA"
DEFAULT_DATA_ROOT = "~/lobench-data"
STAMP_CONVENTIONS = ("start", "end")


class DatasetFilesMissing(FileNotFoundError):
    """A public-dataset sequence whose files are not on this machine."""

    def __init__(self, name: str, folder: Path, missing: list[str], looked_at: list[Path], how_to_obtain: str,
                 where_to_put: str = ""):
        self.name = name
        self.folder = folder
        self.missing = missing
        self.looked_at = looked_at
        elsewhere = [str(p) for p in looked_at if p != folder]
        also = f" (also looked in {', '.join(elsewhere)})" if elsewhere else ""
        self.how_to_obtain = how_to_obtain
        super().__init__(
            f"{folder}: sequence {name} is missing {', '.join(missing)}{also}. {how_to_obtain} {where_to_put}".rstrip()
        )

    def without_paths(self) -> str:
        """The message for someone who may not see this machine's folders (a service's users)."""
        return (f"sequence {self.name} is missing {', '.join(Path(m).name for m in self.missing)} on this server "
                f"(lobench datasets list there shows where it looks). {self.how_to_obtain}")


class DatasetFormatError(ValueError):
    """A dataset file that exists but does not hold what the definition expects."""


# ------------------------------------------------------------------ calibration


def pose_from_quaternion(x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    return pose_from_tq(np.array([x, y, z], dtype=np.float64), np.array([qx, qy, qz, qw], dtype=np.float64))


def pose_from_matrix(rows: list[list[float]]) -> np.ndarray:
    """A 4x4 calibration matrix, its rotation made exactly orthonormal.

    Published calibrations print rotations to ~15 digits, so they are a hair
    off SO(3); going through the unit quaternion (as evalio does) fixes that.
    """
    matrix = np.asarray(rows, dtype=np.float64)
    if matrix.shape == (3, 4):
        matrix = np.vstack([matrix, [0.0, 0.0, 0.0, 1.0]])
    quaternion = quat_from_rotation(np.ascontiguousarray(matrix[:3, :3]))
    return pose_from_tq(matrix[:3, 3].copy(), quaternion)


# ------------------------------------------------------------------ definitions


@dataclass(frozen=True, eq=False)
class SensorSetup:
    """Topics, sensor parameters and calibration of one sensor rig."""

    lidar_topic: str
    imu_topic: str
    lidar: LidarParams
    imu_noise: ImuNoise
    imu_model: str
    #: LiDAR frame in the IMU frame
    imu_T_lidar: np.ndarray
    #: frame the ground-truth file describes, in the IMU frame (identity: ground truth is of the IMU)
    imu_T_gt: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True, eq=False)
class SequenceFiles:
    """One sequence: the files it needs, relative to ``<root>/<dataset>/<sequence>/``."""

    name: str
    #: bags handed to the reader; ``"."`` is the sequence folder itself (a ROS 2 bag directory)
    bags: tuple[str, ...]
    ground_truth: str
    #: further files that must be present (e.g. a ROS 2 bag's metadata.yaml)
    extra: tuple[str, ...] = ()
    #: a sequence recorded with another rig than the dataset's usual one
    setup: SensorSetup | None = None

    @property
    def required(self) -> tuple[str, ...]:
        bags = tuple(b for b in self.bags if b != ".")
        return bags + self.extra + (self.ground_truth,)


@dataclass(frozen=True, eq=False)
class DatasetDefinition:
    """One of the paper's public datasets."""

    name: str
    title: str
    url: str
    platform: str
    setup: SensorSetup
    #: header stamp of a sweep marks its "start" or its "end"
    stamp_at: str
    #: the sequences the paper ran, in the paper's order
    sequences: dict[str, SequenceFiles]
    #: native ground-truth file -> poses of the ground-truth frame (``world_T_gt``)
    read_ground_truth: Callable[[Path], Trajectory]
    #: how to get the files, shown when they are missing
    how_to_obtain: str
    #: "bag" (opened as a RosbagSequence) or a dataset-specific reader
    source: str = "bag"
    #: what the per-point time field counts from: "stamp" (the header stamp, whichever end of
    #: the sweep it marks) or "start" (the sweep start, though the stamp marks its end)
    point_times_from: str = "stamp"

    def __post_init__(self) -> None:
        if self.stamp_at not in STAMP_CONVENTIONS:
            raise ValueError(f"{self.name}: stamp_at must be one of {STAMP_CONVENTIONS}, got {self.stamp_at!r}")
        if self.point_times_from not in ("stamp", "start"):
            raise ValueError(f"{self.name}: point_times_from must be 'stamp' or 'start', got {self.point_times_from!r}")

    def setup_for(self, sequence: str) -> SensorSetup:
        return self.sequences[sequence].setup or self.setup

    def ground_truth(self, sequence: str, folder: Path) -> Trajectory:
        """``world_T_imu`` from the sequence's native ground-truth file in ``folder``.

        ``world_T_imu = world_T_gt @ gt_T_imu``: a ground truth of another body
        frame (the LiDAR, a rig base) is moved onto the IMU with the rig's calibration.
        """
        path = folder / self.sequences[sequence].ground_truth
        raw = self.read_ground_truth(path)
        gt_T_imu = se3_inverse(self.setup_for(sequence).imu_T_gt)
        moved = raw.right_multiplied(gt_T_imu)
        moved.metadata = {"type": "ground_truth", "sequence": f"{self.name}/{sequence}"}
        return moved


# ------------------------------------------------------------------ data roots


def data_roots() -> list[tuple[str, Path]]:
    """``(variable, root)`` pairs searched for dataset files, lo-bench's own first."""
    roots = [(DATA_ENV, Path(os.environ.get(DATA_ENV) or DEFAULT_DATA_ROOT).expanduser())]
    evalio = os.environ.get(EVALIO_ENV)
    if evalio:
        roots.append((EVALIO_ENV, Path(evalio).expanduser()))
    return roots


@dataclass
class Location:
    """Where a sequence's files are, or the closest thing to them that was found."""

    name: str
    folder: Path
    root_variable: str
    files: dict[str, bool]
    looked_at: list[Path]

    @property
    def present(self) -> bool:
        return all(self.files.values())

    @property
    def missing(self) -> list[str]:
        return [f for f, ok in self.files.items() if not ok]


def locate(dataset: DatasetDefinition, sequence: str) -> Location:
    """The first data root holding every file; else the one holding most (ties: the first)."""
    files = dataset.sequences[sequence].required
    candidates = []
    for variable, root in data_roots():
        folder = root / dataset.name / sequence
        candidates.append(Location(f"{dataset.name}/{sequence}", folder, variable,
                                   {f: (folder / f).exists() for f in files}, []))
    looked_at = [c.folder for c in candidates]
    for c in candidates:
        c.looked_at = looked_at
    complete = [c for c in candidates if c.present]
    if complete:
        return complete[0]
    return max(candidates, key=lambda c: sum(c.files.values()))  # max keeps the first of equals


# ------------------------------------------------------------------ ground-truth files


STAMP_COLUMNS = {"sec", "nsec", "ns"}
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


def read_pose_columns(
    path: Path,
    columns: tuple[str, ...],
    delimiter: str | None = None,
    header_lines: int = 0,
    min_step_ns: int = 0,
) -> Trajectory:
    """Stamped poses from a delimited text file, the way the datasets publish them.

    ``columns`` names every column: a stamp (``sec`` decimal seconds, ``sec`` and
    ``nsec`` integer parts, or ``ns`` integer nanoseconds), the seven pose fields
    ``x y z qx qy qz qw``, and ``skip`` for columns to ignore. ``delimiter`` None
    splits on whitespace. Lines starting with ``#`` are comments; the first
    ``header_lines`` other lines are a header. Poses closer than ``min_step_ns``
    to the previously kept one are dropped (Oxford Spires repeats poses a few
    ms apart); any other stamp must be later than the previous one.
    """
    index = {name: i for i, name in enumerate(columns)}
    missing = [c for c in POSE_COLUMNS if c not in index]
    if missing or not (("sec" in index) or ("ns" in index)):
        raise ValueError(f"columns {columns} lack {missing or 'a stamp'}")
    pose_index = [index[c] for c in POSE_COLUMNS]

    def split(text: str) -> list[str]:
        if delimiter is None:
            return text.split()
        return [f.strip() for f in text.split(delimiter)]

    stamps: list[int] = []
    rows: list[list[float]] = []
    last_line = 0
    for count, (line_number, text) in enumerate(_data_lines(path)):
        if count < header_lines:
            continue
        fields = split(text)
        _check_column_count(path, line_number, fields, len(columns))
        stamp_ns = _stamp_ns(path, line_number, fields, index)
        if stamps and stamp_ns - stamps[-1] < max(min_step_ns, 1):
            if stamp_ns > stamps[-1]:
                continue
            raise TrajectoryFileError(
                path, line_number,
                f"stamp {stamp_ns / NS_PER_S:.9f} s is not after the stamp on line {last_line}; "
                "stamps must increase",
            )
        values = _parse_floats(path, line_number, [fields[i] for i in pose_index])
        _check_quaternion(path, line_number, values[3:7])
        stamps.append(stamp_ns)
        rows.append(values)
        last_line = line_number
    if not rows:
        raise TrajectoryFileError(path, 1, "file holds no poses")
    return Trajectory(np.array(stamps, dtype=np.int64), poses_from_tq(np.array(rows, dtype=np.float64)))


def _stamp_ns(path: Path, line_number: int, fields: list[str], index: dict[str, int]) -> int:
    if "ns" in index:
        return _integer(path, line_number, fields[index["ns"]], "ns")
    if "nsec" in index:
        seconds = _integer(path, line_number, fields[index["sec"]], "sec")
        nanoseconds = _integer(path, line_number, fields[index["nsec"]], "nsec")
        if not 0 <= nanoseconds < NS_PER_S:
            raise TrajectoryFileError(path, line_number, f"nsec {nanoseconds} is not in [0, 1e9)")
        return seconds * NS_PER_S + nanoseconds
    return _parse_stamp_ns(path, line_number, fields[index["sec"]])


def _integer(path: Path, line_number: int, text: str, what: str) -> int:
    try:
        value = Decimal(text)
    except InvalidOperation:
        raise TrajectoryFileError(path, line_number, f"cannot parse {what} {text!r} as an integer") from None
    if not value.is_finite() or value != value.to_integral_value():
        raise TrajectoryFileError(path, line_number, f"{what} {text!r} is not an integer")
    return int(value)
