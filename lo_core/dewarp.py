"""Dewarping: move every point into the LiDAR frame at the scan stamp (sweep start).

A point measured at ``t`` (seconds after the stamp) in the frame of that
instant becomes ``X(t) p`` where ``X(t) = inv(T(0)) T(t)`` is the sensor's
motion since the stamp. Two motion models give ``X(t)``: a constant-velocity
twist over the sweep, or poses integrated from the IMU and interpolated at
each point's time.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from lo_core.imu_graph import ImuStates
from lo_core.imu_integration import integrate_imu, integrate_imu_reference
from lo_core.se3 import se3_exp, se3_interpolate, se3_inverse, se3_log, se3_orthonormalized
from lo_core.types import NS_PER_S, ImuMeasurements


#: samples of X(t) across a sweep; between them X is interpolated entry-wise,
#: which is exact to ~1e-9 m for the motion of one sweep
GRID_SAMPLES = 256


@njit(cache=True)
def constant_velocity_grid(twist_per_second, duration, samples):
    """X(t) = exp(t * twist) at ``samples`` evenly spaced times over [0, duration]."""
    grid = np.empty((samples, 4, 4))
    for k in range(samples):
        grid[k] = se3_exp(twist_per_second * (duration * k / (samples - 1)))
    return grid


@njit(cache=True)
def resample_poses(pose_times, poses, duration, samples):
    """Poses sampled at ``pose_times`` resampled on the geodesic at an even grid over [0, duration]."""
    grid = np.empty((samples, 4, 4))
    m = pose_times.shape[0]
    for k in range(samples):
        t = duration * k / (samples - 1)
        j = min(max(np.searchsorted(pose_times, t) - 1, 0), m - 2)
        span = pose_times[j + 1] - pose_times[j]
        alpha = 0.0 if span <= 0.0 else min(1.0, max(0.0, (t - pose_times[j]) / span))
        grid[k] = se3_interpolate(poses[j], poses[j + 1], alpha)
    return grid


@njit(cache=True)
def apply_grid_motion(points, t, duration, grid):
    """Dewarp: ``X(t_i) p_i`` with X interpolated entry-wise on an even time grid over [0, duration]."""
    n = points.shape[0]
    samples = grid.shape[0]
    out = np.empty((n, 3))
    step = duration / (samples - 1)
    for i in range(n):
        u = min(max(t[i] / step, 0.0), samples - 1.000001)
        k = int(u)
        a = u - k
        A = grid[k]
        B = grid[k + 1]
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += ((1.0 - a) * A[r, c] + a * B[r, c]) * points[i, c]
            out[i, r] = acc + (1.0 - a) * A[r, 3] + a * B[r, 3]
    return out


def dewarp_constant_velocity(points: np.ndarray, t: np.ndarray, twist_per_second: np.ndarray, duration: float) -> np.ndarray:
    grid = constant_velocity_grid(np.asarray(twist_per_second, dtype=np.float64), duration, GRID_SAMPLES)
    return apply_grid_motion(points, t, duration, grid)


def dewarp_with_poses(points: np.ndarray, t: np.ndarray, pose_times: np.ndarray, relative_poses: np.ndarray, duration: float) -> np.ndarray:
    """Dewarp with X(t) known at ``pose_times`` (e.g. integrated IMU), on the SE(3) geodesic between them."""
    grid = resample_poses(pose_times, relative_poses, duration, GRID_SAMPLES)
    return apply_grid_motion(points, t, duration, grid)


def twist_of_step(delta: np.ndarray, dt: float) -> np.ndarray:
    """Constant velocity (twist per second) that produces ``delta`` in ``dt`` seconds."""
    return se3_log(delta) / dt


def imu_samples_between(imu: ImuMeasurements, start_ns: int, end_ns: int):
    """IMU samples spanning [start, end]: times in seconds from start, gyro, accel.

    The end points are linearly interpolated, so integration covers exactly the span.
    """
    stamps = imu.stamps_ns
    inner = (stamps > start_ns) & (stamps < end_ns)
    grid_ns = np.concatenate([[start_ns], stamps[inner], [end_ns]])
    rel = (stamps - start_ns) / NS_PER_S
    times = (grid_ns - start_ns) / NS_PER_S
    gyro = np.column_stack([np.interp(times, rel, imu.gyro[:, a]) for a in range(3)])
    accel = np.column_stack([np.interp(times, rel, imu.accel[:, a]) for a in range(3)])
    return times, gyro, accel


def imu_samples_before(imu: ImuMeasurements, start_ns: int, end_ns: int):
    """The reference's samples for [start, end]: the start, then every sample strictly
    inside the span (times in seconds from start, gyro, accel); the span ends at the
    last sample before ``end_ns``, one IMU period or less short of it."""
    stamps = imu.stamps_ns
    inner = np.flatnonzero((stamps > start_ns) & (stamps < end_ns))
    times = np.concatenate([[0.0], (stamps[inner] - start_ns) / NS_PER_S])
    rows = np.concatenate([inner[:1] if len(inner) else [0], inner])  # row 0 stands for the start: never read
    return times, imu.gyro[rows], imu.accel[rows]


def imu_lidar_motion(
    world_T_imu_start: np.ndarray,
    start_ns: int,
    end_ns: int,
    imu: ImuMeasurements,
    states: ImuStates,
    imu_T_lidar: np.ndarray,
    integration: str = "exact",
) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR motion ``X(t)`` from the stamp to ``end_ns`` by bias-corrected IMU integration.

    Integration starts from ``world_T_imu_start`` (its orientation fixes
    gravity's direction) with the graph's velocity and bias at the stamp.
    ``integration`` is ``exact`` (the whole span) or ``reference`` (the paper's
    code: up to the last sample before ``end_ns``, see
    :func:`~lo_core.imu_integration.integrate_imu_reference`).
    Returns (times in seconds from the stamp, (M, 4, 4) relative LiDAR poses).
    """
    # The start comes from the odometry's estimate; off SO(3), inv(start) @ start(t) below would scale
    # the relative motion by start^T start, and an IMU guess built on that estimate triples the error
    # every scan (docs/benchmarks.md, "IMU from the odometry's own poses").
    world_T_imu_start = se3_orthonormalized(np.asarray(world_T_imu_start, dtype=np.float64))
    k = states.at(start_ns)
    if integration == "reference":
        times, gyro, accel = imu_samples_before(imu, start_ns, end_ns)
        integrate = integrate_imu_reference
    elif integration == "exact":
        times, gyro, accel = imu_samples_between(imu, start_ns, end_ns)
        integrate = integrate_imu
    else:
        raise ValueError(f"unknown IMU integration {integration!r}; expected exact or reference")
    poses, _ = integrate(
        world_T_imu_start[:3, :3].copy(), world_T_imu_start[:3, 3].copy(), states.velocities[k].copy(),
        times, gyro, accel, states.gyro_bias[k].copy(), states.accel_bias[k].copy(), states.gravity.copy(),
    )
    lidar = poses @ imu_T_lidar
    return times, se3_inverse(lidar[0]) @ lidar
