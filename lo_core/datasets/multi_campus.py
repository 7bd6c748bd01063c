"""Multi-Campus (MCD): NTU on an ATV with an OS1-128, KTH and TUHH handheld with an OS1-64.

Facts from the dataset's calibration files (https://mcdviral.github.io/Download.html#calibration)
as evalio (contagon/evalio) records them. The body frame is the VectorNav IMU
(a VN-100 on the ATV, a VN-200 on the handheld rig); ``pose_inW.csv`` is
already ``W_T_B`` of that IMU. Each sequence has two ROS 1 bags, one for the
IMU and one for the LiDAR. The clouds are stamped at the end of the sweep,
but the Ouster's per-point ``t`` still counts from its start (evalio reads
them so: stamp End, point stamps Start).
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

NAME = "multi_campus"

# VN-100 and VN-200 share one IMU. Bias walks from the VectorNav data sheet; the
# white-noise densities are evalio's (FoMo-calibrated accel, eyeballed gyro).
VECTORNAV = ImuNoise(gyro_noise=6.17e-3, accel_noise=1.0e-3, gyro_bias_walk=6.1087e-5,
                     accel_bias_walk=1.42711518858e-5, rate_hz=400.0, grade="tactical")

ATV = SensorSetup(
    lidar_topic="/os_cloud_node/points",
    imu_topic="/vn100/imu",
    lidar=LidarParams(rows=128, columns=1024, min_range=0.1, max_range=120.0, rate_hz=10.0, model="OS1-128"),
    imu_noise=VECTORNAV,
    imu_model="VectorNav VN-100",
    imu_T_lidar=pose_from_matrix([
        [0.9999346552051229, 0.003477624535771754, -0.010889970036688295, -0.060649229060416594],
        [0.003587143302461965, -0.9999430279821171, 0.010053516443599904, -0.012837544242408117],
        [-0.010854387257665576, -0.01009192338171122, -0.999890161647627, -0.020492606896077407],
    ]),
)

HANDHELD = SensorSetup(
    lidar_topic="/os_cloud_node/points",
    imu_topic="/vn200/imu",
    lidar=LidarParams(rows=64, columns=1024, min_range=0.1, max_range=120.0, rate_hz=10.0, model="OS1-64"),
    imu_noise=VECTORNAV,
    imu_model="VectorNav VN-200",
    imu_T_lidar=pose_from_matrix([
        [0.9999135040741837, -0.011166365511073898, -0.006949579221822984, -0.04894521120494695],
        [-0.011356389542502144, -0.9995453006865824, -0.02793249526856565, -0.03126929060348084],
        [-0.006634514801117132, 0.02800900135032654, -0.999585653686922, -0.01755515794222565],
    ]),
)


def _sequence(name: str) -> SequenceFiles:
    if name.startswith("ntu"):
        return SequenceFiles(name, (f"{name}_vn100.bag", f"{name}_os1_128.bag"), "pose_inW.csv")
    return SequenceFiles(name, (f"{name}_vn200.bag", f"{name}_os1_64.bag"), "pose_inW.csv", setup=HANDHELD)


# The paper ran the day sequences only.
SEQUENCES = {
    name: _sequence(name)
    for name in ["ntu_day_01", "ntu_day_02", "ntu_day_10", "kth_day_06", "kth_day_09", "kth_day_10",
                 "tuhh_day_02", "tuhh_day_03", "tuhh_day_04"]
}

DATASET = DatasetDefinition(
    name=NAME,
    title="Multi-Campus (MCD)",
    url="https://mcdviral.github.io/",
    platform="ATV (NTU) and handheld (KTH, TUHH)",
    setup=ATV,
    stamp_at="end",
    point_times_from="start",
    sequences=SEQUENCES,
    # header "num,t,x,y,z,qx,qy,qz,qw", then comma-separated rows, t in decimal seconds
    read_ground_truth=partial(read_pose_columns, columns=("skip", "sec", "x", "y", "z", "qx", "qy", "qz", "qw"),
                              delimiter=",", header_lines=1),
    how_to_obtain="Download the sequence's IMU and Ouster bags and pose_inW.csv from "
    "https://mcdviral.github.io/Download.html (or run `evalio dl multi_campus/<sequence>`).",
)
