"""kiss-icp, the reference baseline, behind lo_core's pipeline interface.

Two conventions differ from lo_core's and are handled here: kiss-icp deskews
each sweep to its **end**, so with deskew on its pose refers to the end of
the sweep (``pose_offset_s``); and its TBB thread count is fixed once per
process by the first instance, so thread ablations need separate processes.
"""

from __future__ import annotations

from importlib.metadata import version

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from lo_core.odometry import ScanReport
from lo_core.types import LidarParams, Scan


class KissIcpConfig(BaseModel):
    """kiss-icp's own parameters and defaults; ``None`` where kiss-icp derives the value from the sensor."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    deskew: bool = Field(False, description="kiss-icp's own constant-velocity deskewing (poses then refer "
                         "to the end of the sweep)")
    max_range: float | None = Field(None, gt=0, description="metres; default kiss-icp's 100, within the sensor's")
    min_range: float | None = Field(None, ge=0, description="metres; default kiss-icp's 0, within the sensor's")
    voxel_size: float | None = Field(None, gt=0, description="metres; default max_range / 100, as kiss-icp does")
    max_points_per_voxel: int = Field(20, ge=1)
    initial_threshold: float = Field(2.0, gt=0, description="metres, the adaptive threshold's start")
    min_motion_th: float = Field(0.1, ge=0, description="metres of motion before the threshold adapts")
    fixed_threshold: float | None = Field(None, gt=0, description="metres; set to switch the adaptive threshold off")
    max_num_iterations: int = Field(500, ge=1)
    convergence_criterion: float = Field(1e-4, gt=0)


class KissIcpPipeline:
    name = "kiss_icp"

    def __init__(self, lidar: LidarParams, config: KissIcpConfig | None = None, threads: int = 1):
        from kiss_icp.config import load_config
        from kiss_icp.kiss_icp import KissICP

        config = config or KissIcpConfig()
        self.version = version("kiss-icp")
        self.config = config
        kiss = load_config(None)
        # kiss-icp's own defaults (100 m, voxel = range / 100), within the sensor's limits
        kiss.data.max_range = min(config.max_range or kiss.data.max_range, lidar.max_range)
        kiss.data.min_range = max(config.min_range if config.min_range is not None else kiss.data.min_range,
                                  lidar.min_range)
        kiss.data.deskew = config.deskew
        kiss.mapping.voxel_size = config.voxel_size or kiss.data.max_range / 100.0
        kiss.mapping.max_points_per_voxel = config.max_points_per_voxel
        kiss.adaptive_threshold.initial_threshold = config.initial_threshold
        kiss.adaptive_threshold.min_motion_th = config.min_motion_th
        kiss.adaptive_threshold.fixed_threshold = config.fixed_threshold
        kiss.registration.max_num_iterations = config.max_num_iterations
        kiss.registration.convergence_criterion = config.convergence_criterion
        kiss.registration.max_num_threads = threads
        self._resolved = {**config.model_dump(), "max_range": kiss.data.max_range, "min_range": kiss.data.min_range,
                          "voxel_size": kiss.mapping.voxel_size, "threads": threads}
        self._kiss = KissICP(kiss)
        self.pose_offset_s = lidar.sweep_seconds if config.deskew else 0.0

    def params(self) -> dict:
        """The parameters as run: the sensor-derived ones resolved, and the thread count."""
        return dict(self._resolved)

    def close(self) -> None:
        pass

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        report = ScanReport(stamp_ns=scan.stamp_ns)
        finite = np.isfinite(scan.points).all(axis=1)
        if finite.sum() < 100:
            report.ok, report.reason = False, f"only {int(finite.sum())} finite points"
            return self._kiss.last_pose @ self._kiss.last_delta, report
        points = np.ascontiguousarray(scan.points[finite], dtype=np.float64)
        stamps = scan.t[finite].astype(np.float64) if self.config.deskew else np.array([], dtype=np.float64)
        self._kiss.register_frame(points, stamps)
        return self._kiss.last_pose.copy(), report
