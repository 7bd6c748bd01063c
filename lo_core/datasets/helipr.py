"""HeLiPR: a car on urban roads; the roof Ouster OS2-128 and the Xsens MTi-300.

Facts from the dataset's calibration as evalio (contagon/evalio) records it.
HeLiPR ships no ROS bags but per-sensor files, laid out (as evalio stores a
download) in the sequence folder as::

    Ouster/<stamp_ns>.bin   one sweep, stamped (file name) at its start; packed little-endian
                            points x y z intensity (float32), t (uint32 ns since the stamp),
                            reflectivity, ring, ambient (uint16); missing returns are left out
    xsens_imu.csv           one sample a line, comma-separated: stamp_ns first, linear
                            acceleration in columns 11-13, angular rate in columns 14-16
    Ouster_gt.txt           "stamp_ns x y z qx qy qz qw" of the Ouster (LiDAR) frame
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from functools import cached_property, partial
from pathlib import Path

import numpy as np

from lo_core.datasets.base import (
    DatasetDefinition,
    DatasetFormatError,
    SensorSetup,
    SequenceFiles,
    pose_from_matrix,
    read_pose_columns,
)
from lo_core.sequence import Sequence
from lo_core.types import NS_PER_S, ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory

NAME = "helipr"

OUSTER_POINT = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
    ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2"),
])
IMU_STAMP_COLUMN = 0
IMU_ACCEL_COLUMNS = (11, 12, 13)
IMU_GYRO_COLUMNS = (14, 15, 16)

IMU_T_LIDAR = pose_from_matrix([
    [0.999715495593027, 0.0223448061210468, -0.00834490926264448, -0.41696532],
    [-0.0224514077723064, 0.999664614804883, -0.0129070599303583, -0.00301141],
    [0.00805370475188661, 0.0130907427756056, 0.999881878170293, 0.2996],
])

SETUP = SensorSetup(
    # no bags: "topics" name the files the sweeps and the IMU samples are in
    lidar_topic="Ouster/*.bin",
    imu_topic="xsens_imu.csv",
    # 1025 columns: what evalio counts in HeLiPR's rows (the OS2 runs 1024 columns a sweep)
    lidar=LidarParams(rows=128, columns=1025, min_range=1.0, max_range=200.0, rate_hz=10.0, model="OS2-128"),
    # MTi-300 leaflet: 0.01 deg/s/sqrt(Hz) gyro, 15 ug/sqrt(Hz) accel; evalio uses the same for the bias walks
    imu_noise=ImuNoise(gyro_noise=1.74532925199e-4, accel_noise=1.4715e-4, gyro_bias_walk=1.74532925199e-4,
                       accel_bias_walk=1.4715e-4, rate_hz=100.0, grade="tactical"),
    imu_model="Xsens MTi-300",
    imu_T_lidar=IMU_T_LIDAR,
    # the RTK/INS ground truth is given for the Ouster frame
    imu_T_gt=IMU_T_LIDAR,
)

GROUND_TRUTH_FILE = "Ouster_gt.txt"
IMU_FILE = "xsens_imu.csv"
SCAN_FOLDER = "Ouster"

# kaist_04, dcc_04 and riverside_04 lack IMU data (evalio and the paper skip them).
SEQUENCES = {
    name: SequenceFiles(name, (), GROUND_TRUTH_FILE, extra=(SCAN_FOLDER, IMU_FILE))
    for name in ["kaist_05", "kaist_06", "dcc_05", "dcc_06", "riverside_05", "riverside_06"]
}

DATASET = DatasetDefinition(
    name=NAME,
    title="HeLiPR",
    url="https://sites.google.com/view/heliprdataset/",
    platform="car, urban road",
    setup=SETUP,
    stamp_at="start",
    sequences=SEQUENCES,
    read_ground_truth=partial(read_pose_columns, columns=("ns", "x", "y", "z", "qx", "qy", "qz", "qw")),
    how_to_obtain="Download the sequence's Ouster.tar.gz (extract it to Ouster/), xsens_imu.csv and "
    "Ouster_gt.txt from https://sites.google.com/view/heliprdataset/ (or run `evalio dl helipr/<sequence>`).",
    source="helipr",
)


def read_ouster_bin(path: Path, stamp_ns: int) -> Scan:
    """One HeLiPR Ouster sweep; ``col`` is each point's place along its ring.

    HeLiPR leaves missing returns out, so the place along the ring is what
    survives of the column index (evalio reads it the same way).
    """
    raw = path.read_bytes()
    if len(raw) % OUSTER_POINT.itemsize:
        raise DatasetFormatError(
            f"{path}: {len(raw)} bytes is not a whole number of {OUSTER_POINT.itemsize}-byte Ouster points "
            "(truncated file?)"
        )
    points = np.frombuffer(raw, dtype=OUSTER_POINT)
    xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float64)
    valid = np.isfinite(xyz).all(axis=1) & (np.abs(xyz).sum(axis=1) > 0.0)
    order = np.argsort(points["ring"], kind="stable")
    order = order[valid[order]]
    rows = points["ring"][order].astype(np.int32)
    if rows.size and rows.max() >= SETUP.lidar.rows:
        raise DatasetFormatError(f"{path}: ring {int(rows.max())} is beyond the sensor's {SETUP.lidar.rows} rows")
    starts = np.searchsorted(rows, rows, side="left")
    cols = (np.arange(rows.size) - starts).astype(np.int32)
    return Scan(
        stamp_ns=stamp_ns,
        points=xyz[order],
        t=points["t"][order].astype(np.float64) / NS_PER_S,
        row=rows,
        col=cols,
        intensity=points["intensity"][order].astype(np.float32),
    )


def read_xsens_imu(path: Path) -> ImuMeasurements:
    try:
        stamps = np.loadtxt(path, delimiter=",", usecols=IMU_STAMP_COLUMN, dtype=np.int64, ndmin=1)
        values = np.loadtxt(path, delimiter=",", usecols=IMU_ACCEL_COLUMNS + IMU_GYRO_COLUMNS, ndmin=2)
    except (ValueError, IndexError) as error:
        raise DatasetFormatError(f"{path}: not an Xsens IMU CSV with 17 columns: {error}") from None
    if stamps.size == 0:
        raise DatasetFormatError(f"{path}: holds no IMU samples")
    if (np.diff(stamps) <= 0).any():
        line = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 2
        raise DatasetFormatError(f"{path}: line {line}: stamp is not after the previous one")
    return ImuMeasurements(stamps, gyro=values[:, 3:6].copy(), accel=values[:, 0:3].copy())


class HeliprSequence(Sequence):
    """A HeLiPR sequence folder read directly (no bag)."""

    def __init__(self, folder: Path, name: str, ground_truth: Trajectory):
        self.folder = Path(folder)
        self.name = name
        self.dataset = NAME
        self.lidar = SETUP.lidar
        self.imu_noise = SETUP.imu_noise
        self.imu_T_lidar = SETUP.imu_T_lidar
        self._ground_truth = ground_truth

    @cached_property
    def scan_files(self) -> list[tuple[int, Path]]:
        files = []
        for path in (self.folder / SCAN_FOLDER).glob("*.bin"):
            if not path.stem.isdigit():
                raise DatasetFormatError(f"{path}: file name is not a stamp in nanoseconds")
            files.append((int(path.stem), path))
        if not files:
            raise DatasetFormatError(f"{self.folder / SCAN_FOLDER}: holds no .bin scans")
        return sorted(files)

    def ground_truth(self) -> Trajectory:
        return self._ground_truth

    @cached_property
    def _imu(self) -> ImuMeasurements:
        return read_xsens_imu(self.folder / IMU_FILE)

    def imu(self) -> ImuMeasurements:
        return self._imu

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        for stamp_ns, path in self.scan_files[:limit]:
            yield read_ouster_bin(path, stamp_ns)

    def scan_count(self) -> int:
        return len(self.scan_files)

    @cached_property
    def _digest(self) -> str:
        # Hashing every sweep (tens of GB) would take minutes: names and sizes of the
        # sweeps stand for them, the IMU and ground-truth files are hashed whole.
        h = hashlib.sha256(b"helipr/1")
        for stamp_ns, path in self.scan_files:
            h.update(f"{stamp_ns}:{path.stat().st_size};".encode())
        for name in (IMU_FILE, GROUND_TRUTH_FILE):
            h.update((self.folder / name).read_bytes())
        return h.hexdigest()

    def digest(self) -> str:
        return self._digest

    def source_notes(self) -> dict[str, str]:
        return {"col": "place along the ring (HeLiPR leaves missing returns out)"}
