"""The data model every source, stage and metric shares.

Stamps are integer nanoseconds (``int64``) everywhere; per-point times inside a
scan are float seconds relative to the scan stamp, which marks the *start* of
the sweep.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

NS_PER_S = 1_000_000_000


def seconds_to_ns(seconds: float) -> int:
    return int(round(seconds * NS_PER_S))


@dataclass(frozen=True)
class LidarParams:
    """What a consumer of scans needs to know about the sensor."""

    rows: int
    columns: int
    min_range: float
    max_range: float
    rate_hz: float
    model: str = "unknown"

    @property
    def sweep_seconds(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise densities and bias random walks (SI units)."""

    gyro_noise: float  # rad/s/sqrt(Hz)
    accel_noise: float  # m/s^2/sqrt(Hz)
    gyro_bias_walk: float  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float  # m/s^3/sqrt(Hz)
    rate_hz: float = 200.0
    grade: str = "unknown"


@dataclass
class Scan:
    """One sweep, points in the LiDAR frame, sorted row-major (row, then column).

    Only valid returns are stored; ``row``/``col`` place each point in the
    sensor's rows x columns image, so scan lines are contiguous slices.
    """

    stamp_ns: int
    points: np.ndarray  # (N, 3) float64, metres, LiDAR frame
    t: np.ndarray  # (N,) float64, seconds since stamp_ns
    row: np.ndarray  # (N,) int32, scan line (0 = highest beam)
    col: np.ndarray  # (N,) int32, column within the sweep
    intensity: np.ndarray  # (N,) float32

    def __post_init__(self) -> None:
        n = self.points.shape[0]
        if self.points.ndim != 2 or self.points.shape[1] != 3:
            raise ValueError(f"scan points must be (N, 3), got {self.points.shape}")
        for name in ("t", "row", "col", "intensity"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"scan field {name!r} must have shape ({n},)")

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns / NS_PER_S


@dataclass
class ImuMeasurements:
    """A block of IMU samples in the IMU frame: angular rate and specific force."""

    stamps_ns: np.ndarray  # (M,) int64
    gyro: np.ndarray  # (M, 3) rad/s
    accel: np.ndarray  # (M, 3) m/s^2, includes gravity reaction

    def __len__(self) -> int:
        return self.stamps_ns.shape[0]


@dataclass
class Trajectory:
    """Stamped poses ``world_T_body`` with free-form metadata."""

    stamps_ns: np.ndarray  # (N,) int64, strictly increasing
    poses: np.ndarray  # (N, 4, 4) float64
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64)
        self.poses = np.asarray(self.poses, dtype=np.float64).reshape(-1, 4, 4)
        if self.stamps_ns.shape[0] != self.poses.shape[0]:
            raise ValueError(
                f"trajectory has {self.stamps_ns.shape[0]} stamps but {self.poses.shape[0]} poses"
            )

    def __len__(self) -> int:
        return self.stamps_ns.shape[0]

    @property
    def stamps_s(self) -> np.ndarray:
        return self.stamps_ns / NS_PER_S

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def path_length(self) -> np.ndarray:
        """Cumulative distance travelled at every pose, starting at 0."""
        steps = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def right_multiplied(self, T: np.ndarray) -> Trajectory:
        """Same trajectory for another body frame: ``world_T_body @ T``."""
        return Trajectory(self.stamps_ns.copy(), self.poses @ T, dict(self.metadata))

    def interpolate(self, stamps_ns: np.ndarray) -> np.ndarray:
        """Poses at ``stamps_ns`` on the SE(3) geodesic between neighbours; clamped at the ends."""
        from lo_core.se3 import se3_interpolate

        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        out = np.empty((len(stamps_ns), 4, 4))
        upper = np.clip(np.searchsorted(self.stamps_ns, stamps_ns, side="left"), 0, len(self) - 1)
        for i, (stamp, hi) in enumerate(zip(stamps_ns, upper)):
            if self.stamps_ns[hi] == stamp or hi == 0:
                out[i] = self.poses[hi]
                continue
            lo = hi - 1
            alpha = (stamp - self.stamps_ns[lo]) / (self.stamps_ns[hi] - self.stamps_ns[lo])
            out[i] = se3_interpolate(self.poses[lo], self.poses[hi], min(float(alpha), 1.0))
        return out

    def slice(self, start: int, stop: int | None = None) -> Trajectory:
        return Trajectory(self.stamps_ns[start:stop], self.poses[start:stop], dict(self.metadata))
