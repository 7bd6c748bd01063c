"""Hilti 2022 SLAM challenge: handheld Hesai PandarXT-32, mostly indoors.

Facts from the challenge's Kalibr calibration as evalio (contagon/evalio)
records it; the body frame is the Alphasense's Bosch BMI085, and the released
``*_imu.txt`` ground truth is already of that IMU.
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

NAME = "hilti_2022"

# Alphasense BMI085, Kalibr noise model of the challenge's calibration files
BMI085 = ImuNoise(gyro_noise=1.9e-4, accel_noise=1.32435e-3, gyro_bias_walk=2.66e-4, accel_bias_walk=4.3e-3,
                  rate_hz=400.0, grade="consumer")

SETUP = SensorSetup(
    lidar_topic="/hesai/pandar",
    imu_topic="/alphasense/imu",
    # 0.5 m minimum range keeps the operator's own body out of the scan
    lidar=LidarParams(rows=32, columns=2000, min_range=0.5, max_range=120.0, rate_hz=10.0, model="PandarXT-32"),
    imu_noise=BMI085,
    imu_model="Bosch BMI085",
    imu_T_lidar=pose_from_quaternion(-0.001, -0.00855, 0.055, 0.7071068, -0.7071068, 0.0, 0.0),
)

# catalogue name -> the challenge's file stem
_STEMS = {
    "construction_upper_level_1": "exp04_construction_upper_level",
    "construction_upper_level_2": "exp05_construction_upper_level_2",
    "construction_upper_level_3": "exp06_construction_upper_level_3",
    "basement_2": "exp14_basement_2",
    "attic_to_upper_gallery_2": "exp16_attic_to_upper_gallery_2",
    "corridor_lower_gallery_2": "exp18_corridor_lower_gallery_2",
}


def _ground_truth_file(stem: str) -> str:
    # the construction sequences' ground truth is published with an extra underscore: "exp_04_..."
    if "construction" in stem:
        return f"exp_{stem[3:]}_imu.txt"
    return f"{stem}_imu.txt"


SEQUENCES = {name: SequenceFiles(name, (f"{stem}.bag",), _ground_truth_file(stem)) for name, stem in _STEMS.items()}

DATASET = DatasetDefinition(
    name=NAME,
    title="Hilti 2022",
    url="https://hilti-challenge.com/dataset-2022.html",
    platform="handheld, indoor",
    setup=SETUP,
    stamp_at="start",
    sequences=SEQUENCES,
    # TUM: "sec.frac x y z qx qy qz qw", space-separated
    read_ground_truth=partial(read_pose_columns, columns=("sec", "x", "y", "z", "qx", "qy", "qz", "qw")),
    how_to_obtain="Download the bag and its *_imu.txt ground truth from "
    "https://hilti-challenge.com/dataset-2022.html (or run `evalio dl hilti_2022/<sequence>`).",
)
