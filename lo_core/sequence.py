"""The one interface every data source implements.

The simulator, ROS bags, folders of scans and the public datasets are all
``Sequence`` objects, so the pipeline, the metrics and the service never know
where data came from.
"""

from __future__ import annotations

import heapq
from abc import ABC, abstractmethod
from collections.abc import Iterator
from functools import cached_property

import numpy as np

from lo_core.types import ImuMeasurements, ImuNoise, LidarParams, Scan, Trajectory


class Sequence(ABC):
    """A recording: scans, IMU, ground truth and the sensor description.

    Ground truth is ``world_T_imu`` (the body frame is the IMU frame, as in
    evalio); ``imu_T_lidar`` moves it to the LiDAR frame.
    """

    #: catalogue name, e.g. ``synthetic/campus_os1_64``
    name: str
    #: dataset the sequence belongs to, e.g. ``synthetic`` or ``hilti_2022``
    dataset: str
    lidar: LidarParams
    imu_noise: ImuNoise
    imu_T_lidar: np.ndarray

    @abstractmethod
    def ground_truth(self) -> Trajectory:
        """``world_T_imu`` at the ground-truth stamps."""

    @abstractmethod
    def imu(self) -> ImuMeasurements:
        """Every IMU sample of the sequence, in stamp order."""

    @abstractmethod
    def scans(self, limit: int | None = None) -> Iterator[Scan]:
        """Scans in stamp order, at most ``limit`` of them."""

    @abstractmethod
    def scan_count(self) -> int:
        """How many scans :meth:`scans` yields without a limit."""

    @abstractmethod
    def digest(self) -> str:
        """A content hash of the data: equal digests mean equal data."""

    def scans_digest(self) -> str:
        """A content hash of the scans alone (what a scan cache is keyed by); sequences whose
        variants share their scans say so by overriding it."""
        return self.digest()

    def stream(self, limit: int | None = None) -> Iterator[Scan | ImuMeasurements]:
        """Scans and single IMU samples merged in stamp order.

        An IMU sample is yielded as a one-row :class:`ImuMeasurements`; at equal
        stamps the IMU sample comes first, since it was measured by then.
        """
        imu = self.imu()
        imu_items = (
            (int(imu.stamps_ns[k]), 0, k, ImuMeasurements(imu.stamps_ns[k : k + 1], imu.gyro[k : k + 1], imu.accel[k : k + 1]))
            for k in range(len(imu))
        )
        scan_items = ((scan.stamp_ns, 1, k, scan) for k, scan in enumerate(self.scans(limit)))
        for *_, item in heapq.merge(imu_items, scan_items):
            yield item

    def source_notes(self) -> dict[str, str]:
        """How the source filled what the data lacked, e.g. ``{"point_time": "from azimuth"}``.

        Recorded in every run's metadata, so a result says what it was computed from.
        """
        return {}

    @property
    def has_ground_truth(self) -> bool:
        """False for a recording without one: :meth:`ground_truth` then raises, naming what to give."""
        return True

    @cached_property
    def lidar_T_imu(self) -> np.ndarray:
        return np.linalg.inv(self.imu_T_lidar)

    def ground_truth_lidar(self) -> Trajectory:
        """Ground truth of the LiDAR frame: ``world_T_imu @ imu_T_lidar``."""
        return self.ground_truth().right_multiplied(self.imu_T_lidar)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {self.lidar.rows}x{self.lidar.columns} @ {self.lidar.rate_hz} Hz>"
