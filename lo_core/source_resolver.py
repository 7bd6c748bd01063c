"""What a user names as SOURCE, resolved: :func:`open_source` turns it (``lobench odometry``,
the service) into a :class:`~lo_core.sequence.Sequence`: a ROS bag, a lo-bench folder, a folder
of scans (the readers in :mod:`lo_core.sources`), or a catalogue name (:mod:`lo_core.catalogue`).
:func:`summarise_source` is what ``lobench inspect`` shows about a path.

It sits above both the readers and the catalogue (whose public datasets read bags), so neither
imports the other through it.
"""

from __future__ import annotations

import re
from dataclasses import asdict
from pathlib import Path

import numpy as np

from lo_core.sequence import Sequence
from lo_core.types import LidarParams


class SourceError(ValueError):
    """A SOURCE that names nothing usable, or options that do not apply to it."""


def source_errors() -> tuple[type[BaseException], ...]:
    """Every error a source raises for bad input (while opening or reading), for callers that report them."""
    from lo_core.catalogue import UnknownSequenceError
    from lo_core.datasets import DatasetFilesMissing, DatasetFormatError
    from lo_core.datasets.evalio_adapter import EvalioNotInstalled, EvalioSequenceNotFound
    from lo_core.odometry import ScanOrderError
    from lo_core.sources.lobench_folder import FolderFormatError
    from lo_core.sources.bag_files import BagFormatError
    from lo_core.sources.scan_folder_files import ScanFolderError
    from lo_core.sources.scan_layout import ScanLayoutError
    from lo_core.trajectory_files import TrajectoryFileError

    return (SourceError, BagFormatError, FolderFormatError, ScanFolderError, ScanLayoutError, TrajectoryFileError,
            UnknownSequenceError, DatasetFilesMissing, DatasetFormatError, EvalioNotInstalled, EvalioSequenceNotFound,
            ScanOrderError)


def parse_transform(text: str) -> np.ndarray:
    """A 4x4 pose from 16 numbers (row-major matrix) or 7 (``x,y,z,qx,qy,qz,qw``), comma or space separated."""
    from lo_core.se3 import pose_from_tq

    parts = [p for p in re.split(r"[,\s]+", text.strip().strip("[]")) if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise SourceError(f"imu_T_lidar {text!r}: not numbers") from None
    if values.size == 7:
        q = values[3:]
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-3:
            raise SourceError(f"imu_T_lidar {text!r}: quaternion qx,qy,qz,qw has norm {norm:.6g}, not 1")
        return pose_from_tq(values[:3].copy(), q / norm)
    if values.size == 16:
        T = values.reshape(4, 4)
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise SourceError(f"imu_T_lidar {text!r}: not a rigid transform (rotation block not a rotation, "
                              f"or last row not 0 0 0 1)")
        return T
    raise SourceError(f"imu_T_lidar {text!r}: expected 16 numbers (4x4 row-major) or 7 (x,y,z,qx,qy,qz,qw), "
                      f"got {values.size}")


def sensor_params(name: str) -> LidarParams:
    """A sensor preset's rows, columns, range limits and rate: the spinning LiDARs of the paper's
    Table I (the simulator's models, from their data sheets)."""
    from lo_core.simulator.sensors import LIDARS

    if name not in LIDARS:
        raise SourceError(f"--sensor {name!r}: not a sensor preset; presets: {', '.join(sorted(LIDARS))}")
    return LIDARS[name].params


def _looks_like_a_path(source: str) -> bool:
    return source.startswith(("/", ".", "~")) or Path(source).suffix.lower() in (
        ".bag", ".mcap", ".db3", ".bin", ".pcd", ".ply", ".yaml")


def open_source(
    source: str | Path,
    *,
    lidar_topic: str | None = None,
    imu_topic: str | None = None,
    ground_truth: Path | str | None = None,
    imu_T_lidar: np.ndarray | str | None = None,
    stamp_at: str | None = None,
    times: Path | str | None = None,
    lidar_rows: int | None = None,
    sensor: str | None = None,
) -> Sequence:
    """The sequence SOURCE names, tried in this order:

    1. a lo-bench folder (``sequence.yaml``, written by ``lobench simulate``);
    2. a ROS bag: ``.bag``/``.mcap``/``.db3`` file, ROS 2 bag directory, or a
       directory of ``.bag`` files (:class:`~lo_core.sources.rosbag.RosbagSequence`;
       ``ground_truth`` is its trajectory file);
    3. a folder of scans (:class:`~lo_core.sources.scan_folder.ScanFolderSequence`;
       ``ground_truth`` is its poses file, ``times`` its times file);
    4. a catalogue name (``synthetic/...``, public datasets).

    For clouds whose rings cannot be recovered, ``lidar_rows`` gives the beam
    count (rings then come from elevation angles) and ``sensor`` a sensor
    preset's full parameters (:func:`sensor_params`).

    Options that do not apply to the kind of source found raise
    :class:`SourceError` rather than being ignored. Bad input raises one of
    :func:`source_errors`, message naming the file or topic at fault.
    """
    if isinstance(imu_T_lidar, str):
        imu_T_lidar = parse_transform(imu_T_lidar)
    if lidar_rows is not None and sensor is not None:
        raise SourceError("give --lidar-rows or --sensor, not both (a sensor preset fixes the rows)")
    lidar = sensor_params(sensor) if sensor is not None else None
    options = {"lidar_topic": lidar_topic, "imu_topic": imu_topic, "ground_truth": ground_truth,
               "imu_T_lidar": imu_T_lidar, "stamp_at": stamp_at, "times": times, "lidar_rows": lidar_rows,
               "sensor": sensor}
    flags = {"lidar_topic": "--lidar-topic", "imu_topic": "--imu-topic", "ground_truth": "--gt",
             "imu_T_lidar": "--imu-T-lidar", "stamp_at": "--stamp-at", "times": "--times",
             "lidar_rows": "--lidar-rows", "sensor": "--sensor"}

    def only(kind: str, allowed: set[str]) -> None:
        extra = [flags[k] for k, v in options.items() if v is not None and k not in allowed]
        if extra:
            raise SourceError(f"{source}: {', '.join(extra)} do(es) not apply to {kind}")

    path = Path(source).expanduser()
    if path.exists():
        from lo_core.sources.bag_files import is_bag
        from lo_core.sources.rosbag import RosbagSequence
        from lo_core.sources.scan_folder import ScanFolderSequence
        from lo_core.sources.scan_folder_files import is_scan_folder

        if path.is_dir() and (path / "sequence.yaml").is_file():
            from lo_core.sources.lobench_folder import FolderSequence

            only("a lo-bench folder", set())
            return FolderSequence(path)
        if is_bag(path):
            only("a ROS bag", {"lidar_topic", "imu_topic", "ground_truth", "imu_T_lidar", "stamp_at", "lidar_rows",
                               "sensor"})
            return RosbagSequence(path, lidar_topic=lidar_topic, imu_topic=imu_topic,
                                  ground_truth=None if ground_truth is None else Path(ground_truth),
                                  imu_T_lidar=imu_T_lidar, stamp_at=stamp_at or "start", lidar=lidar,
                                  lidar_rows=lidar_rows)
        if is_scan_folder(path):
            only("a folder of scans", {"ground_truth", "imu_T_lidar", "stamp_at", "times", "lidar_rows", "sensor"})
            return ScanFolderSequence(path, poses=ground_truth, times=times, lidar=lidar, lidar_rows=lidar_rows,
                                      imu_T_lidar=imu_T_lidar, stamp_at=stamp_at or "start")
        raise SourceError(f"{path}: not a ROS bag, a lo-bench folder or a folder of scans (.bin, .pcd, .ply)")

    from lo_core.catalogue import UnknownSequenceError, open_sequence

    try:
        sequence = open_sequence(str(source))
    except UnknownSequenceError:
        if _looks_like_a_path(str(source)):
            raise SourceError(f"{source}: no such file or directory (and not a catalogue name)") from None
        raise
    only("a catalogue sequence", set())
    return sequence


def summarise_source(path: Path | str) -> dict:
    """What ``lobench inspect`` shows: a bag's topics and fields, a scan folder's files, a lo-bench folder's sequence."""
    path = Path(path).expanduser()
    if not path.exists():
        raise SourceError(f"{path}: no such file or directory")
    from lo_core.sources.bag_files import is_bag
    from lo_core.sources.bag_summary import summarise_bag
    from lo_core.sources.scan_folder import summarise_folder
    from lo_core.sources.scan_folder_files import is_scan_folder

    if path.is_dir() and (path / "sequence.yaml").is_file():
        return _summarise_lobench_folder(path)
    if is_bag(path):
        return summarise_bag(path)
    if is_scan_folder(path):
        return summarise_folder(path)
    raise SourceError(f"{path}: not a ROS bag, a lo-bench folder or a folder of scans (.bin, .pcd, .ply)")


def _summarise_lobench_folder(path: Path) -> dict:
    from lo_core.sources.lobench_folder import FolderSequence
    from lo_core.types import NS_PER_S

    seq = FolderSequence(path)
    imu, gt = seq.imu(), seq.ground_truth()
    span = (int(gt.stamps_ns[-1] - gt.stamps_ns[0]) / NS_PER_S) if len(gt) > 1 else 0.0
    return {
        "kind": "lobench folder", "path": str(path), "name": seq.name, "dataset": seq.dataset,
        "scans": seq.scan_count(), "lidar": asdict(seq.lidar), "imu_samples": len(imu),
        "imu_rate_hz": float((len(imu) - 1) * NS_PER_S / (imu.stamps_ns[-1] - imu.stamps_ns[0])) if len(imu) > 1 else None,
        "ground_truth_poses": len(gt), "duration_s": span,
        "imu_T_lidar": np.asarray(seq.imu_T_lidar).tolist(),
    }
