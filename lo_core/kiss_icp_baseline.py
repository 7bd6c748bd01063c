"""kiss-icp, the reference baseline, behind lo_core's pipeline interface.

Two conventions differ from lo_core's and are handled here: kiss-icp deskews
each sweep to its **end**, so with deskew on its pose refers to the end of
the sweep (``pose_offset_s``); and its TBB thread count is fixed once per
process by the first instance, so thread ablations need separate processes.
"""

from __future__ import annotations

from importlib.metadata import version

import numpy as np

from lo_core.odometry import ScanReport
from lo_core.types import LidarParams, Scan


class KissIcpPipeline:
    name = "kiss_icp"

    def __init__(self, lidar: LidarParams, deskew: bool = False, threads: int = 1, voxel_size: float | None = None):
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP

        self.version = version("kiss-icp")
        self.deskew = deskew
        self.threads = threads
        config = load_config(None)
        # kiss-icp's own defaults (100 m, voxel = range / 100), within the sensor's limits
        config.data.max_range = min(config.data.max_range, lidar.max_range)
        config.data.min_range = max(config.data.min_range, lidar.min_range)
        config.mapping.voxel_size = voxel_size if voxel_size is not None else config.data.max_range / 100.0
        config.data.deskew = deskew
        config.registration.max_num_threads = threads
        self.voxel_size = config.mapping.voxel_size
        self.max_range = config.data.max_range
        self._kiss = KissICP(config)
        self.pose_offset_s = lidar.sweep_seconds if deskew else 0.0

    def params(self) -> dict:
        return {"deskew": self.deskew, "threads": self.threads, "voxel_size": self.voxel_size, "max_range": self.max_range}

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        report = ScanReport(stamp_ns=scan.stamp_ns)
        finite = np.isfinite(scan.points).all(axis=1)
        if finite.sum() < 100:
            report.ok, report.reason = False, f"only {int(finite.sum())} finite points"
            return self._kiss.last_pose @ self._kiss.last_delta, report
        points = np.ascontiguousarray(scan.points[finite], dtype=np.float64)
        stamps = scan.t[finite].astype(np.float64) if self.deskew else np.array([], dtype=np.float64)
        self._kiss.register_frame(points, stamps)
        return self._kiss.last_pose.copy(), report
