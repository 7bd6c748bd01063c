"""Offline IMU factor graph: velocity and bias at every ground-truth stamp (gtsam).

As in the paper's Section IV, poor velocity and bias estimates are removed as
a variable: a ``CombinedImuFactor`` joins consecutive ground-truth stamps,
every ground-truth pose gets a tight prior, and Levenberg-Marquardt solves for
velocities and biases. IMU initialization and IMU dewarping then integrate
bias-corrected IMU from these states. The result is cached on disk, keyed by
the sequence's content and the graph's parameters.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from lo_core.cache_files import read_arrays, write_arrays
from lo_core.paths import cache_dir
from lo_core.types import NS_PER_S, ImuMeasurements, ImuNoise, Trajectory

GRAVITY = 9.81
GRAPH_VERSION = 1


@dataclass(frozen=True)
class ImuStates:
    """Per ground-truth stamp: world velocity, gyro and accel bias (body frame)."""

    stamps_ns: np.ndarray
    velocities: np.ndarray  # (N, 3)
    gyro_bias: np.ndarray  # (N, 3)
    accel_bias: np.ndarray  # (N, 3)
    gravity: np.ndarray  # (3,) world frame

    def at(self, stamp_ns: int) -> int:
        """Index of the state at a stamp (the latest one at or before it)."""
        return max(0, int(np.searchsorted(self.stamps_ns, stamp_ns, side="right")) - 1)


def estimate_gravity(ground_truth: Trajectory, imu: ImuMeasurements, seconds: float = 30.0) -> np.ndarray:
    """World-frame gravity from ground truth and specific force over a span.

    ``f = R^T (a - g)``, so over a span ``g = mean(a) - mean(R f)`` and
    ``mean(a)`` is the change of ground-truth velocity over the span. The
    reference instead averages the first 100 samples, which is only right if
    the platform starts still; the synthetic sequences start moving.
    """
    from scipy.spatial.transform import Rotation, Slerp

    t_gt = (ground_truth.stamps_ns - ground_truth.stamps_ns[0]) / NS_PER_S
    t_imu = (imu.stamps_ns - ground_truth.stamps_ns[0]) / NS_PER_S
    end = min(seconds, t_gt[-1])
    inside = (t_imu >= 0.0) & (t_imu <= end)
    rotations = Slerp(t_gt, Rotation.from_matrix(ground_truth.poses[:, :3, :3]))(t_imu[inside])
    mean_rf = rotations.apply(imu.accel[inside]).mean(axis=0)
    positions = ground_truth.poses[:, :3, 3]
    velocity = np.gradient(positions, t_gt, axis=0)
    k_end = int(np.searchsorted(t_gt, end))
    k_end = min(k_end, len(t_gt) - 1)
    mean_a = (velocity[k_end] - velocity[0]) / max(t_gt[k_end], 1e-9)
    g = mean_a - mean_rf
    return GRAVITY * g / np.linalg.norm(g)


def zero_order_hold_segments(imu: ImuMeasurements, start_ns: int, end_ns: int):
    """(measurement index, dt seconds) covering [start, end) with the latest sample at each instant."""
    stamps = imu.stamps_ns
    first = max(0, int(np.searchsorted(stamps, start_ns, side="right")) - 1)
    last = int(np.searchsorted(stamps, end_ns, side="left"))
    out = []
    for k in range(first, max(last, first + 1)):
        a = max(int(stamps[k]), start_ns)
        b = min(int(stamps[k + 1]) if k + 1 < len(stamps) else end_ns, end_ns)
        if b > a:
            out.append((k, (b - a) / NS_PER_S))
    return out


def preintegration_params(noise: ImuNoise, gravity: np.ndarray):
    """gtsam's preintegration parameters for an IMU of this noise, under ``gravity`` (world frame)."""
    import gtsam

    params = gtsam.PreintegrationCombinedParams(np.asarray(gravity, dtype=np.float64))
    params.setGyroscopeCovariance(noise.gyro_noise**2 * np.eye(3))
    params.setAccelerometerCovariance(noise.accel_noise**2 * np.eye(3))
    params.setIntegrationCovariance(1e-8 * np.eye(3))
    params.setBiasOmegaCovariance(noise.gyro_bias_walk**2 * np.eye(3))
    params.setBiasAccCovariance(noise.accel_bias_walk**2 * np.eye(3))
    return params


def solve_imu_graph(
    ground_truth: Trajectory,
    imu: ImuMeasurements,
    noise: ImuNoise,
    gravity: np.ndarray | None = None,
    pose_sigma: float = 1e-6,
    bias_sigma: float = 1.0,
    velocity_sigma: float = 100.0,
) -> ImuStates:
    """Velocities and biases at every ground-truth stamp (world_T_imu poses)."""
    import gtsam
    from gtsam.symbol_shorthand import B, V, X

    g_world = estimate_gravity(ground_truth, imu) if gravity is None else np.asarray(gravity, float)
    params = preintegration_params(noise, g_world)

    stamps = ground_truth.stamps_ns
    poses = ground_truth.poses
    n = len(stamps)
    seconds = (stamps - stamps[0]) / NS_PER_S
    velocity_guess = np.gradient(poses[:, :3, 3], seconds, axis=0) if n > 1 else np.zeros((1, 3))

    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    pose_noise = gtsam.noiseModel.Isotropic.Sigma(6, pose_sigma)
    graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma)))
    graph.add(gtsam.PriorFactorConstantBias(B(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Isotropic.Sigma(6, bias_sigma)))
    for i in range(n):
        pose = gtsam.Pose3(poses[i])
        graph.add(gtsam.PriorFactorPose3(X(i), pose, pose_noise))
        values.insert(X(i), pose)
        values.insert(V(i), velocity_guess[i])
        values.insert(B(i), gtsam.imuBias.ConstantBias())
    for i in range(n - 1):
        pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
        for k, dt in zero_order_hold_segments(imu, int(stamps[i]), int(stamps[i + 1])):
            pim.integrateMeasurement(imu.accel[k], imu.gyro[k], dt)
        graph.add(gtsam.CombinedImuFactor(X(i), V(i), X(i + 1), V(i + 1), B(i), B(i + 1), pim))

    result = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams()).optimize()
    velocities = np.array([result.atVector(V(i)) for i in range(n)])
    biases = [result.atConstantBias(B(i)) for i in range(n)]
    return ImuStates(
        stamps_ns=stamps.copy(),
        velocities=velocities,
        gyro_bias=np.array([b.gyroscope() for b in biases]),
        accel_bias=np.array([b.accelerometer() for b in biases]),
        gravity=g_world,
    )


def imu_states_for(sequence, directory: Path | None = None) -> ImuStates:
    """:func:`solve_imu_graph` for a sequence, computed once and cached on disk."""
    key = hashlib.sha256(json.dumps([GRAPH_VERSION, sequence.digest()]).encode()).hexdigest()[:32]
    directory = Path(directory) if directory is not None else cache_dir()
    path = directory / f"imu_graph-{key}.npz"
    stored = read_arrays(path, tuple(field.name for field in fields(ImuStates)))
    if stored is not None:
        return ImuStates(**stored)
    states = solve_imu_graph(sequence.ground_truth(), sequence.imu(), sequence.imu_noise)  # absent or damaged
    write_arrays(path, **states.__dict__)
    return states
