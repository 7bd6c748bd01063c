"""Running an odometry pipeline over a sequence: the interface both pipelines share.

A pipeline turns scans into LiDAR poses, one scan at a time; :func:`estimate_trajectory`
feeds it a sequence, times it, and returns the trajectory in the ground
truth's body frame (the IMU frame) plus per-scan diagnostics. lo_core's
pipeline and the kiss-icp baseline both go through here, so their outputs
are comparable by construction.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lo_core.sequence import Sequence
from lo_core.types import Scan, Trajectory


@dataclass
class ScanReport:
    """What happened to one scan."""

    stamp_ns: int
    ok: bool = True
    reason: str = ""
    iterations: int = 0
    cost: float = float("nan")
    condition: float = float("nan")
    correspondences: dict[str, int] = field(default_factory=dict)
    #: seconds per stage (e.g. dewarp, features, correspondences, solve)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0  # processing only, loading excluded


class Pipeline(Protocol):
    name: str
    version: str

    def params(self) -> dict:
        """Everything that determines the pipeline's output, JSON-serialisable."""

    def process(self, scan: Scan) -> tuple[np.ndarray, ScanReport]:
        """The pose ``first_lidar_T_lidar`` of this scan, and its report."""

    def close(self) -> None:
        """Let go of what the pipeline holds (a process of its own, for one); called once, after the last scan."""

    #: seconds added to a scan's stamp to get the instant its pose refers to
    pose_offset_s: float


@dataclass
class OdometryResult:
    trajectory: Trajectory  # world_T_imu, aligned to ground truth at the first pose (if there is one)
    reports: list[ScanReport]
    wall_seconds: float  # including loading

    @property
    def total_seconds(self) -> float:
        """Processing time of all scans, loading excluded."""
        return float(self.scan_seconds.sum())

    @property
    def scan_seconds(self) -> np.ndarray:
        return np.array([r.seconds for r in self.reports])

    @property
    def failed_scans(self) -> int:
        return sum(not r.ok for r in self.reports)

    def timing(self) -> dict[str, float]:
        s = self.scan_seconds * 1000.0
        return {
            "total_seconds": self.total_seconds,
            "scan_median_ms": float(np.median(s)) if len(s) else float("nan"),
            "scan_p95_ms": float(np.percentile(s, 95)) if len(s) else float("nan"),
            "scan_max_ms": float(s.max()) if len(s) else float("nan"),
        }


def _seconds(stamp_ns: int) -> str:
    return f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}"


class ScanOrderError(ValueError):
    """A sequence whose scans are not in strictly increasing time order."""


def estimate_trajectory(
    sequence: Sequence,
    pipeline: Pipeline,
    limit: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> OdometryResult:
    """Run ``pipeline`` over the first ``limit`` scans of ``sequence``."""
    total = sequence.scan_count() if limit is None else min(limit, sequence.scan_count())
    gt_lidar = sequence.ground_truth_lidar() if sequence.has_ground_truth else None
    stamps, poses, reports = [], [], []
    world_T_first = None
    started = time.perf_counter()
    previous_ns = None
    for k, scan in enumerate(sequence.scans(total)):
        if should_stop is not None and should_stop():
            break
        if previous_ns is not None and scan.stamp_ns <= previous_ns:  # before any work is spent on it
            raise ScanOrderError(
                f"{sequence.name}: scan {k + 1} is stamped {_seconds(scan.stamp_ns)} s, not after scan {k} "
                f"({_seconds(previous_ns)} s); a trajectory needs its scans in time order")
        previous_ns = scan.stamp_ns
        t0 = time.perf_counter()
        pose, report = pipeline.process(scan)
        # a pipeline in a process of its own times itself, without the cost of the messages
        report.seconds = report.seconds or time.perf_counter() - t0
        stamp = scan.stamp_ns + int(round(pipeline.pose_offset_s * 1e9))
        if world_T_first is None:
            # Anchor the estimate at the ground truth of the first pose, as evaluation aligns it anyway;
            # without ground truth, the world is the first scan's IMU frame.
            if gt_lidar is None:
                world_T_first_lidar = sequence.imu_T_lidar
            else:
                world_T_first_lidar = gt_lidar.interpolate(np.array([stamp]))[0]
            world_T_first = world_T_first_lidar @ np.linalg.inv(pose)
        stamps.append(stamp)
        poses.append(world_T_first @ pose @ sequence.lidar_T_imu)
        reports.append(report)
        if progress is not None:
            progress(k + 1, total)
    trajectory = Trajectory(np.array(stamps, dtype=np.int64), np.array(poses).reshape(-1, 4, 4))
    return OdometryResult(trajectory, reports, time.perf_counter() - started)
