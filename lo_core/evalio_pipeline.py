"""evalio's compiled pipelines (the ``evalio`` extra) behind lo_core's pipeline interface.

evalio wraps published LiDAR odometry code (``loam``, the paper's own LOAM;
``kiss``, ``genz``, ``mad``, ``ct`` ...) in one C++ interface. This module feeds
such a pipeline a lo-bench sequence in evalio's conventions and reads back its
poses, so its trajectory is evaluated exactly like lo_core's:

* scans are dense row-major ``rows x columns`` grids with zeros for missing
  returns (LOAM finds scan lines by index), stamped at the start of the sweep,
  built in one numpy scatter and handed over with ``from_vec_positions``;
* IMU samples up to a scan's stamp are added before that scan;
* evalio reports ``odom_T_imu``; the interface wants ``first_lidar_T_lidar``.

Point times are not passed (``from_vec_positions`` carries positions only), so
pipelines that deskew internally see a sweep without times; LOAM never deskews.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lo_core.odometry import ScanReport
from lo_core.sequence import Sequence
from lo_core.types import Scan

PREFIX = "evalio/"


def _evalio():
    try:
        import evalio.pipelines as pipelines
        import evalio.types as types
    except ImportError:
        raise ImportError("evalio's pipelines need the evalio extra: pip install 'lo-bench[evalio]'") from None
    return pipelines, types


def evalio_default_params(name: str) -> dict[str, Any]:
    pipelines, _ = _evalio()
    return dict(pipelines.get_pipeline(name).default_params())


def dense_grid(scan: Scan, rows: int, columns: int) -> np.ndarray:
    """The scan's points on its ``rows x columns`` grid, row-major, zeros where no return came back."""
    grid = np.zeros((rows * columns, 3))
    finite = np.isfinite(scan.points).all(axis=1)
    index = scan.row[finite].astype(np.int64) * columns + scan.col[finite].astype(np.int64)
    grid[index] = scan.points[finite]
    return grid


class EvalioPipeline:
    """One of evalio's pipelines, e.g. ``EvalioPipeline("loam", sequence, {"num_local_map_scans": 1})``."""

    pose_offset_s = 0.0

    def __init__(self, pipeline: str, sequence: Sequence, params: dict[str, Any] | None = None):
        pipelines, types = _evalio()
        self._types = types
        cls = pipelines.get_pipeline(pipeline)
        self.name = PREFIX + pipeline
        self.version = str(cls.version())
        self._params = {**dict(cls.default_params()), **(params or {})}
        unknown = sorted(set(params or {}) - set(cls.default_params()))
        if unknown:
            raise ValueError(f"{self.name}: unknown parameter(s) {', '.join(unknown)}; "
                             f"expected some of {', '.join(sorted(cls.default_params()))}")
        lidar, noise = sequence.lidar, sequence.imu_noise
        self._rows, self._columns = lidar.rows, lidar.columns
        self._imu = sequence.imu()
        self._next_imu = 0
        self._imu_T_lidar = np.asarray(sequence.imu_T_lidar, dtype=np.float64)
        p = cls()
        p.set_imu_params(types.ImuParams(
            gyro=noise.gyro_noise, accel=noise.accel_noise, gyro_bias=noise.gyro_bias_walk,
            accel_bias=noise.accel_bias_walk, gravity=np.array([0.0, 0.0, -9.81]), rate=noise.rate_hz,
        ))
        p.set_lidar_params(types.LidarParams(
            num_rows=lidar.rows, num_columns=lidar.columns, min_range=lidar.min_range,
            max_range=lidar.max_range, rate=lidar.rate_hz,
        ))
        p.set_imu_T_lidar(types.SE3.from_mat(self._imu_T_lidar))
        p.set_params(self._params)
        p.initialize()
        self._pipeline = p
        self._last = np.eye(4)

    def params(self) -> dict:
        return dict(self._params)

    def _feed_imu(self, until_ns: int) -> None:
        stamps = self._imu.stamps_ns
        end = int(np.searchsorted(stamps, until_ns, side="right"))
        types = self._types
        for k in range(self._next_imu, end):
            self._pipeline.add_imu(types.ImuMeasurement(
                types.Stamp.from_nsec(int(stamps[k])), self._imu.gyro[k].astype(np.float64),
                self._imu.accel[k].astype(np.float64),
            ))
        self._next_imu = max(self._next_imu, end)

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        report = ScanReport(stamp_ns=scan.stamp_ns)
        self._feed_imu(scan.stamp_ns)
        grid = dense_grid(scan, self._rows, self._columns)
        stamp = self._types.Stamp.from_nsec(int(scan.stamp_ns))
        self._pipeline.add_lidar(self._types.LidarMeasurement.from_vec_positions(stamp, np.asfortranarray(grid)))
        estimates = self._pipeline.saved_estimates()
        if not estimates:
            report.ok, report.reason = False, "the pipeline gave no pose for this scan"
            return self._last.copy(), report
        odom_T_imu = np.asarray(estimates[-1][1].to_mat())
        self._last = odom_T_imu @ self._imu_T_lidar
        return self._last.copy(), report
