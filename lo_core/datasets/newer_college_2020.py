"""Newer College 2020 (Stereo-Cam): handheld Ouster OS1-64 around an Oxford college.

Facts from the dataset's calibration as evalio (contagon/evalio) records it.
The Realsense IMU is not time-synchronised with the LiDAR, so the Ouster's
internal IMU (TDK ICM-20948) is the body frame, as in evalio and the paper.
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

NAME = "newer_college_2020"

SETUP = SensorSetup(
    lidar_topic="/os1_cloud_node/points",
    imu_topic="/os1_cloud_node/imu",
    lidar=LidarParams(rows=64, columns=1024, min_range=0.1, max_range=120.0, rate_hz=10.0, model="OS1-64"),
    # evalio's values, which the paper used. The accel pair is 10x below the ICM-20948 data
    # sheet (230 ug/sqrt(Hz) = 2.26e-3 m/s^2/sqrt(Hz), as in newer_college_2021): kept to reproduce.
    imu_noise=ImuNoise(gyro_noise=2.61799e-4, accel_noise=2.30e-4, gyro_bias_walk=2.61799e-5,
                       accel_bias_walk=2.30e-5, rate_hz=100.0, grade="consumer"),
    imu_model="TDK ICM-20948",
    # the Ouster IMU sits in the sensor head rotated 180 deg about z
    imu_T_lidar=pose_from_quaternion(0.006252999883145094, -0.011775000020861626, 0.007644999772310257,
                                     0.0, 0.0, 1.0, 0.0),
    # registered_poses.csv gives the rig's base frame, 45 deg about z from the IMU
    imu_T_gt=pose_from_quaternion(0.035643, 0.089026, -0.021653, 0.0, 0.0, 0.38268, 0.92388),
)


def _bags(stamps: list[str]) -> tuple[str, ...]:
    return tuple(f"rooster_2020-03-10-{stamp}_{i}.bag" for i, stamp in enumerate(stamps))


SEQUENCES = {
    s.name: s
    for s in [
        SequenceFiles(
            "short_experiment",
            _bags(["10-36-30", "10-39-18", "10-42-05", "10-44-52", "10-47-39",
                   "10-50-26", "10-53-13", "10-56-00", "10-58-47", "11-01-34"]),
            "registered_poses.csv",
        ),
        SequenceFiles(
            "long_experiment",
            _bags(["11-36-51", "11-39-38", "11-42-25", "11-45-12", "11-47-59", "11-50-46",
                   "11-53-33", "11-56-20", "11-59-07", "12-01-54", "12-04-41", "12-07-28",
                   "12-10-15", "12-13-02", "12-15-49", "12-18-36"]),
            "registered_poses.csv",
        ),
    ]
}

DATASET = DatasetDefinition(
    name=NAME,
    title="Newer College 2020 (Stereo-Cam)",
    url="https://ori-drs.github.io/newer-college-dataset/stereo-cam/",
    platform="handheld",
    setup=SETUP,
    stamp_at="start",
    sequences=SEQUENCES,
    # "#sec,nsec,x,y,z,qx,qy,qz,qw" then comma-separated rows
    read_ground_truth=partial(read_pose_columns, columns=("sec", "nsec", "x", "y", "z", "qx", "qy", "qz", "qw"),
                              delimiter=","),
    how_to_obtain="Download the ROS bags and registered_poses.csv from "
    "https://ori-drs.github.io/newer-college-dataset/stereo-cam/ (or run `evalio dl newer_college_2020/<sequence>`).",
)
