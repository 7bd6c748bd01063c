"""Any dataset evalio has downloaded, as a lo-bench sequence (the ``evalio`` extra).

Catalogue names are ``evalio/<dataset>/<sequence>``, one for each sequence
evalio reports as downloaded in its data directory (``$EVALIO_DATA``, read at
call time; evalio's own default is ``./evalio_data``). evalio reads the data:
its scans are row-major rows x columns grids with zeros for missing returns,
stamped at the start of the sweep, and its ground truth is already of the IMU,
so they map onto lo-bench's types directly. Converting evalio's point objects
costs about 0.2 s for a 128 x 1024 sweep, so the dataset definitions of
:mod:`lo_core.datasets` are the faster way to read the paper's datasets.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from functools import cached_property, partial
from itertools import islice
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from lo_core.datasets.base import EVALIO_ENV
from lo_core.se3 import poses_from_tq
from lo_core.sequence import Sequence
from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory

PREFIX = "evalio/"
EVALIO_DEFAULT_DIR = Path("evalio_data")


class EvalioNotInstalled(ImportError):
    def __init__(self) -> None:
        super().__init__("the evalio adapter needs evalio; install it with: pip install 'lo-bench[evalio]'")


class EvalioSequenceNotFound(LookupError):
    pass


def _evalio() -> ModuleType:
    try:
        import evalio.datasets as datasets
    except ImportError:
        raise EvalioNotInstalled() from None
    # evalio reads EVALIO_DATA once, when first imported; follow the variable as it is now.
    datasets.set_data_dir(evalio_data_dir())
    return datasets


def evalio_data_dir() -> Path:
    value = os.environ.get(EVALIO_ENV)
    return Path(value).expanduser() if value else EVALIO_DEFAULT_DIR


def evalio_status() -> list[dict[str, Any]]:
    """Every sequence evalio knows, with whether its files are in evalio's data directory."""
    datasets = _evalio()
    rows = []
    for full_name, seq in sorted(datasets.all_sequences().items()):
        rows.append({
            "name": PREFIX + full_name,
            "dataset": seq.dataset_name(),
            "sequence": seq.seq_name,
            "downloaded": bool(seq.is_downloaded()),
            "path": str(seq.folder),
        })
    return rows


def evalio_sequence_names() -> list[str]:
    """Catalogue names of the evalio sequences that are downloaded."""
    return [row["name"] for row in evalio_status() if row["downloaded"]]


def evalio_sequences() -> dict[str, partial]:
    """Catalogue provider. Empty without evalio or without an evalio data directory.

    Importing evalio costs half a second, so it is skipped when there is no
    data directory that could hold a download.
    """
    if not evalio_data_dir().is_dir():
        return {}
    try:
        names = evalio_sequence_names()
    except EvalioNotInstalled:
        return {}
    return {name: partial(open_evalio, name) for name in names}


def open_evalio(name: str) -> EvalioSequence:
    if not name.startswith(PREFIX):
        raise EvalioSequenceNotFound(f"{name!r} is not an evalio sequence name (evalio/<dataset>/<sequence>)")
    datasets = _evalio()
    seq = datasets.all_sequences().get(name[len(PREFIX):])
    if seq is None:
        raise EvalioSequenceNotFound(f"evalio has no sequence {name[len(PREFIX):]!r}")
    if not seq.is_downloaded():
        missing = [str(f) for f in seq.files() if not (Path(f) if isinstance(f, Path) else seq.folder / f).exists()]
        raise FileNotFoundError(
            f"{seq.folder}: evalio sequence {seq.full_name} is not downloaded (missing {', '.join(missing)}); "
            f"run `evalio dl {seq.full_name}` with {EVALIO_ENV}={evalio_data_dir()}"
        )
    return EvalioSequence(seq)


def _tq(se3: Any) -> list[float]:
    q = se3.rot
    return [*np.asarray(se3.trans, dtype=np.float64).tolist(), q.qx, q.qy, q.qz, q.qw]


def _mat(se3: Any) -> np.ndarray:
    # evalio keeps quaternions as printed (norms off 1 by up to ~1e-6) and its to_mat does not
    # normalise; building from the unit quaternion keeps rotations orthonormal.
    return poses_from_tq(np.array([_tq(se3)], dtype=np.float64))[0]


def lidar_measurement_to_scan(measurement: Any) -> Scan:
    """An evalio LidarMeasurement -> Scan: missing returns (all-zero points) dropped, row-major."""
    points = measurement.points
    n = len(points)
    x = np.fromiter((p.x for p in points), np.float64, n)
    y = np.fromiter((p.y for p in points), np.float64, n)
    z = np.fromiter((p.z for p in points), np.float64, n)
    row = np.fromiter((p.row for p in points), np.int32, n)
    col = np.fromiter((p.col for p in points), np.int32, n)
    intensity = np.fromiter((p.intensity for p in points), np.float32, n)
    t = np.array(measurement.to_vec_stamps(), dtype=np.float64)
    keep = (x != 0.0) | (y != 0.0) | (z != 0.0)
    order = np.flatnonzero(keep)
    order = order[np.lexsort((col[order], row[order]))]
    return Scan(
        stamp_ns=int(measurement.stamp.to_nsec()),
        points=np.stack([x[order], y[order], z[order]], axis=1),
        t=t[order],
        row=row[order],
        col=col[order],
        intensity=intensity[order],
    )


class EvalioSequence(Sequence):
    """One evalio dataset sequence, read through evalio's own loaders."""

    def __init__(self, evalio_sequence: Any):
        self._seq = evalio_sequence
        self.name = PREFIX + evalio_sequence.full_name
        self.dataset = evalio_sequence.dataset_name()
        lp = evalio_sequence.lidar_params()
        self.lidar = LidarParams(rows=lp.num_rows, columns=lp.num_columns, min_range=lp.min_range,
                                 max_range=lp.max_range, rate_hz=lp.rate, model=f"{lp.brand} {lp.model}")
        ip = evalio_sequence.imu_params()
        self.imu_noise = ImuNoise(gyro_noise=ip.gyro, accel_noise=ip.accel, gyro_bias_walk=ip.gyro_bias,
                                  accel_bias_walk=ip.accel_bias, rate_hz=ip.rate, grade=f"{ip.brand} {ip.model}")
        self.imu_T_lidar = _mat(evalio_sequence.imu_T_lidar())

    @cached_property
    def _ground_truth(self) -> Trajectory:
        gt = self._seq.ground_truth()
        if gt is None:
            raise FileNotFoundError(f"{self._seq.folder}: evalio has no ground truth for {self._seq.full_name}")
        stamps = np.array([s.to_nsec() for s in gt.stamps], dtype=np.int64)
        poses = poses_from_tq(np.array([_tq(p) for p in gt.poses], dtype=np.float64).reshape(-1, 7))
        return Trajectory(stamps, poses, {"type": "ground_truth", "sequence": self.name})

    def ground_truth(self) -> Trajectory:
        return self._ground_truth

    @cached_property
    def _imu(self) -> ImuMeasurements:
        stamps, gyro, accel = [], [], []
        for m in self._seq.imu():
            stamps.append(m.stamp.to_nsec())
            gyro.append(m.gyro)
            accel.append(m.accel)
        return ImuMeasurements(np.array(stamps, dtype=np.int64), np.array(gyro).reshape(-1, 3),
                               np.array(accel).reshape(-1, 3))

    def imu(self) -> ImuMeasurements:
        return self._imu

    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        for measurement in islice(self._seq.lidar(), limit):
            yield lidar_measurement_to_scan(measurement)

    def scan_count(self) -> int:
        return len(self._seq)

    @cached_property
    def _digest(self) -> str:
        # The files evalio needs, by name and size: hashing whole bags would take minutes.
        import evalio

        h = hashlib.sha256(f"evalio/{evalio.__version__}/{self._seq.full_name}".encode())
        for f in self._seq.files():
            path = Path(f) if isinstance(f, Path) else self._seq.folder / f
            files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
            sizes = [p.stat().st_size for p in files]
            h.update(f"{f}:{sizes};".encode())
        return h.hexdigest()

    def digest(self) -> str:
        return self._digest

    def source_notes(self) -> dict[str, str]:
        import evalio

        return {"reader": f"evalio {evalio.__version__}"}
