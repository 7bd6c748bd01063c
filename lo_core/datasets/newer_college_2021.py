"""Newer College 2021 (Multi-Cam): handheld Ouster OS0-128, some sequences aggressive.

Facts from the dataset's calibration as evalio (contagon/evalio) records it.
The Ouster's internal IMU (TDK ICM-20948) is the body frame: its extrinsic to
the LiDAR is factory-known, unlike the Alphasense's.
"""

from __future__ import annotations

from functools import partial

from lo_core.datasets.base import (
    DatasetDefinition,
    SensorSetup,
    SequenceFiles,
    pose_from_quaternion,
    read_pose_columns,
)
from lo_core.types import ImuNoise, LidarParams

NAME = "newer_college_2021"

SETUP = SensorSetup(
    lidar_topic="/os_cloud_node/points",
    imu_topic="/os_cloud_node/imu",
    # Table I of the paper: an OS0-128 (evalio's model string says OS1-128; rows, columns and range are the OS0's)
    lidar=LidarParams(rows=128, columns=1024, min_range=0.1, max_range=50.0, rate_hz=10.0, model="OS0-128"),
    # ICM-20948 data sheet (DS-000189 v1.6) densities, as evalio uses them
    imu_noise=ImuNoise(gyro_noise=2.61799387799e-4, accel_noise=2.2563e-3, gyro_bias_walk=2.61799387799e-5,
                       accel_bias_walk=2.2563e-4, rate_hz=100.0, grade="consumer"),
    imu_model="TDK ICM-20948",
    imu_T_lidar=pose_from_quaternion(0.013801, -0.012207, -0.01514, 0.0032925, -0.004627, -0.0024302, 0.99998),
    # the ground truth is of the rig's base frame, 9 cm below the LiDAR
    imu_T_gt=pose_from_quaternion(0.013642, -0.011607, -0.10583, 0.0032925, -0.004627, -0.0024302, 0.99998),
)


def _ground_truth_file(sequence: str) -> str:
    if sequence.startswith("maths_"):
        return f"gt_state_{sequence.split('_')[1]}.csv"
    return f"gt-nc-{sequence.replace('_', '-')}.csv"


_BAGS = {
    "quad_easy": ["2021-07-01-10-37-38-quad-easy.bag"],
    "quad_medium": ["2021-07-01-11-31-35_0-quad-medium.bag"],
    "quad_hard": ["2021-07-01-11-35-14_0-quad-hard.bag"],
    "stairs": ["2021-07-01-10-40-50_0-stairs.bag"],
    "cloister": ["2021-12-02-10-15-59_0-cloister.bag", "2021-12-02-10-19-05_1-cloister.bag"],
    "maths_easy": ["2021-04-07-13-49-03_0-math-easy.bag", "2021-04-07-13-52-31_1-math-easy.bag"],
    "maths_medium": ["2021-04-07-13-55-18-math-medium.bag"],
    "maths_hard": ["2021-04-07-13-58-54_0-math-hard.bag", "2021-04-07-14-02-18_1-math-hard.bag"],
}

# The paper's list (rpl-cmu/lidar-evaluations) leaves out "park".
SEQUENCES = {name: SequenceFiles(name, tuple(bags), _ground_truth_file(name)) for name, bags in _BAGS.items()}

DATASET = DatasetDefinition(
    name=NAME,
    title="Newer College 2021 (Multi-Cam)",
    url="https://ori-drs.github.io/newer-college-dataset/multi-cam/",
    platform="handheld, some aggressive",
    setup=SETUP,
    stamp_at="start",
    sequences=SEQUENCES,
    # "#sec,nsec,x,y,z,qx,qy,qz,qw" then comma-separated rows
    read_ground_truth=partial(read_pose_columns, columns=("sec", "nsec", "x", "y", "z", "qx", "qy", "qz", "qw"),
                              delimiter=","),
    how_to_obtain="Download the ROS bags and the ground-truth CSV from "
    "https://ori-drs.github.io/newer-college-dataset/multi-cam/ (or run `evalio dl newer_college_2021/<sequence>`).",
)
