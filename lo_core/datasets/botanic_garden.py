"""Botanic Garden: a VLP-16 on an ATV along garden trails.

Facts from the dataset's calibration (robot-pesg/BotanicGarden calib/) as
evalio (contagon/evalio) records it. The body frame is the Xsens MTi-680G.
The Velodyne driver stamps a sweep at its end and times its points from
that stamp (negative offsets; evalio: stamp End, point stamps End). The ground truth is of the
LiDAR frame (the dataset's evaluation notes), so it is moved onto the IMU.
"""

from __future__ import annotations

from functools import partial

from lo_core.datasets.base import (
    DatasetDefinition,
    SensorSetup,
    SequenceFiles,
    pose_from_matrix,
    read_pose_columns,
)
from lo_core.types import ImuNoise, LidarParams

NAME = "botanic_garden"

IMU_T_LIDAR = pose_from_matrix([
    [0.999678872580465, 0.0252865664429322, 0.00150422292234868, 0.0584867781527745],
    [-0.0252723438960774, 0.999649431893338, -0.0078025434141585, 0.00840419966766332],
    [-0.00170103929405540, 0.00776298237926191, 0.99996789371916, 0.168915521980526],
])

SETUP = SensorSetup(
    lidar_topic="/velodyne_points",
    imu_topic="/imu/data",
    lidar=LidarParams(rows=16, columns=1825, min_range=0.1, max_range=100.0, rate_hz=10.0, model="VLP-16"),
    # calib/imu_intrinsics/xsens_imu_param.yaml of the dataset
    imu_noise=ImuNoise(gyro_noise=2.0e-4, accel_noise=5.0e-4, gyro_bias_walk=4.0e-4, accel_bias_walk=2.0e-4,
                       rate_hz=400.0, grade="tactical"),
    imu_model="Xsens MTi-680G",
    imu_T_lidar=IMU_T_LIDAR,
    imu_T_gt=IMU_T_LIDAR,
)


def _sequence(name: str) -> SequenceFiles:
    # files drop the leading "b": b1005_00 -> 1005_00.bag
    stem = name[1:]
    ground_truth = f"{stem}_gt_output.txt" if name == "b1008_03" else f"{stem}_GT_output.txt"
    return SequenceFiles(name, (f"{stem}.bag",), ground_truth)


SEQUENCES = {
    name: _sequence(name)
    for name in ["b1005_00", "b1005_01", "b1005_07", "b1006_01", "b1008_03", "b1018_00", "b1018_13"]
}

DATASET = DatasetDefinition(
    name=NAME,
    title="Botanic Garden",
    url="https://github.com/robot-pesg/BotanicGarden",
    platform="ATV, trail",
    setup=SETUP,
    stamp_at="end",
    sequences=SEQUENCES,
    # "sec x y z qx qy qz qw", space-separated, stamps sometimes in scientific notation
    read_ground_truth=partial(read_pose_columns, columns=("sec", "x", "y", "z", "qx", "qy", "qz", "qw")),
    how_to_obtain="Download the bag and its *_GT_output.txt by hand from the OneDrive links at "
    "https://github.com/robot-pesg/BotanicGarden (evalio has no downloader for it).",
)
