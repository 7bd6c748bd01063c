"""evalio's compiled pipelines (the ``evalio`` extra) behind lo_core's pipeline interface.

evalio wraps published LiDAR odometry code (``loam``, the paper's own LOAM;
``kiss``, ``genz``, ``mad``, ``ct`` ...) in one C++ interface. This module feeds
such a pipeline a lo-bench sequence in evalio's conventions and reads back its
poses, so its trajectory is evaluated exactly like lo_core's:

* scans are dense row-major ``rows x columns`` grids with zeros for missing
  returns (LOAM finds scan lines by index), stamped at the start of the sweep,
  with each point's time since that stamp: one numpy scatter into a
  PointCloud2-like buffer, converted by evalio's own ``pc2_to_evalio``;
* IMU samples up to a scan's stamp are added before that scan;
* evalio reports ``odom_T_imu``; the interface wants ``first_lidar_T_lidar``.

The pipeline is built from plain values (:func:`evalio_kit`), not the sequence,
so the registry can build it in a process of its own (:mod:`lo_core.isolated`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lo_core.odometry import ScanReport
from lo_core.sequence import Sequence
from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, Scan

PREFIX = "evalio/"


def evalio_missing() -> str | None:
    """Why evalio's pipelines cannot be used here, or None when they can."""
    try:
        import evalio.pipelines  # noqa: F401
    except ImportError as e:
        return f"evalio's pipelines need the evalio extra: pip install 'lo-bench[evalio]' ({e})"
    return None


def _evalio():
    missing = evalio_missing()
    if missing:
        raise ImportError(missing)
    import evalio.pipelines as pipelines
    import evalio.types as types

    return pipelines, types


#: the fields of the buffer handed to evalio, as a ROS PointCloud2 would carry them
GRID_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("intensity", "<f4"), ("t", "<f8"), ("ring", "<u2")])


def evalio_kit(sequence: Sequence) -> tuple[LidarParams, ImuNoise, ImuMeasurements, np.ndarray]:
    """What an evalio pipeline needs of a sequence, as picklable values."""
    return sequence.lidar, sequence.imu_noise, sequence.imu(), np.asarray(sequence.imu_T_lidar, dtype=np.float64)


def dense_grid(scan: Scan, rows: int, columns: int) -> np.ndarray:
    """The scan on its ``rows x columns`` grid, row-major, zeros where no return came back."""
    grid = np.zeros(rows * columns, dtype=GRID_DTYPE)
    grid["ring"] = np.repeat(np.arange(rows, dtype=np.uint16), columns)
    finite = np.isfinite(scan.points).all(axis=1)
    index = scan.row[finite].astype(np.int64) * columns + scan.col[finite].astype(np.int64)
    points = scan.points[finite]
    grid["x"][index], grid["y"][index], grid["z"][index] = points[:, 0], points[:, 1], points[:, 2]
    grid["intensity"][index] = scan.intensity[finite]
    grid["t"][index] = scan.t[finite]
    return grid


class EvalioPipeline:
    """One of evalio's pipelines, e.g. ``EvalioPipeline("loam", {"num_local_map_scans": 1}, *evalio_kit(seq))``."""

    pose_offset_s = 0.0

    def __init__(self, pipeline: str, params: dict[str, Any], lidar: LidarParams, noise: ImuNoise,
                 imu: ImuMeasurements, imu_T_lidar: np.ndarray):
        pipelines, types = _evalio()
        import evalio._cpp.helpers as helpers

        self._types, self._helpers = types, helpers
        cls = pipelines.get_pipeline(pipeline)
        self.name = PREFIX + pipeline
        self.version = str(cls.version())
        unknown = sorted(set(params) - set(cls.default_params()))
        if unknown:
            raise ValueError(f"{self.name}: unknown parameter(s) {', '.join(unknown)}; "
                             f"expected some of {', '.join(sorted(cls.default_params()))}")
        self._params = {**dict(cls.default_params()), **params}
        self._rows, self._columns = lidar.rows, lidar.columns
        self._fields = [helpers.Field(name=name, offset=GRID_DTYPE.fields[name][1],
                                      datatype=getattr(helpers.DataType, _EVALIO_TYPES[GRID_DTYPE[name].str]))
                        for name in GRID_DTYPE.names]
        self._imu = imu
        self._next_imu = 0
        self._imu_T_lidar = imu_T_lidar
        p = cls()
        p.set_imu_params(types.ImuParams(
            gyro=noise.gyro_noise, accel=noise.accel_noise, gyro_bias=noise.gyro_bias_walk,
            accel_bias=noise.accel_bias_walk, gravity=np.array([0.0, 0.0, -9.81]), rate=noise.rate_hz,
        ))
        p.set_lidar_params(types.LidarParams(
            num_rows=lidar.rows, num_columns=lidar.columns, min_range=lidar.min_range,
            max_range=lidar.max_range, rate=lidar.rate_hz,
        ))
        p.set_imu_T_lidar(types.SE3.from_mat(imu_T_lidar))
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

    def measurement(self, scan: Scan):
        """The scan as evalio's ``LidarMeasurement``, columns filled as evalio's row-major loaders fill them."""
        grid = dense_grid(scan, self._rows, self._columns)
        meta = self._helpers.PointCloudMetadata(
            stamp=self._types.Stamp.from_nsec(int(scan.stamp_ns)), height=self._rows, width=self._columns,
            row_step=self._columns * GRID_DTYPE.itemsize, point_step=GRID_DTYPE.itemsize, is_bigendian=False,
            is_dense=True,
        )
        measurement = self._helpers.pc2_to_evalio(meta, self._fields, grid.tobytes())
        self._helpers.fill_col_row_major(measurement)
        return measurement

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        report = ScanReport(stamp_ns=scan.stamp_ns)
        self._feed_imu(scan.stamp_ns)
        self._pipeline.add_lidar(self.measurement(scan))
        estimates = self._pipeline.saved_estimates()
        if not estimates:
            report.ok, report.reason = False, "the pipeline gave no pose for this scan"
            return self._last.copy(), report
        odom_T_imu = np.asarray(estimates[-1][1].to_mat())
        self._last = odom_T_imu @ self._imu_T_lidar
        return self._last.copy(), report


_EVALIO_TYPES = {"<f4": "FLOAT32", "<f8": "FLOAT64", "<u2": "UINT16"}
