"""Initialization: the guess of the LiDAR motion from the previous scan to this one.

Every guess is a relative pose ``prev_lidar_T_lidar``. The constant-velocity
and IMU guesses can draw on the pipeline's own estimate (what a real
pipeline does) or on ground truth (the paper's oracle, which removes poor
odometry as a variable).
"""

from __future__ import annotations

import numpy as np

from lo_core.dewarp import imu_lidar_motion
from lo_core.imu_graph import ImuStates
from lo_core.se3 import se3_exp, se3_inverse, se3_log
from lo_core.types import ImuMeasurements


def identity_guess() -> np.ndarray:
    return np.eye(4)


def constant_velocity_guess(previous_step: np.ndarray | None, previous_dt: float, dt: float) -> np.ndarray:
    """Repeat the previous step, scaled to this step's duration."""
    if previous_step is None:
        return np.eye(4)
    if abs(dt - previous_dt) < 1e-9:
        return previous_step.copy()
    return se3_exp(se3_log(previous_step) * (dt / previous_dt))


def imu_guess(
    world_T_imu_previous: np.ndarray,
    previous_ns: int,
    current_ns: int,
    imu: ImuMeasurements,
    states: ImuStates,
    imu_T_lidar: np.ndarray,
    integration: str = "exact",
) -> np.ndarray:
    """Integrate bias-corrected IMU from the previous scan's stamp to this one's.

    With ``integration="reference"`` the guess stops at the last IMU sample before
    this scan, as the paper's code does: short by up to one IMU period of motion.
    """
    _, relative = imu_lidar_motion(world_T_imu_previous, previous_ns, current_ns, imu, states, imu_T_lidar,
                                   integration)
    return relative[-1]


def ground_truth_guess(gt_previous_lidar: np.ndarray, gt_current_lidar: np.ndarray) -> np.ndarray:
    return se3_inverse(gt_previous_lidar) @ gt_current_lidar
