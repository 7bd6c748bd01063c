"""Oxford Spires: backpack Hesai QT64 around Oxford colleges, ROS 2 bags.

Facts from the dataset's calibration (ori-drs/oxford_spires_dataset
config/sensor.yaml) as evalio (contagon/evalio) records it. Both sensors are
calibrated to the camera; the body frame is the Alphasense's Bosch BMI085.
Each sequence folder is itself a ROS 2 bag directory (``metadata.yaml`` and
one ``.db3``), with ``gt-tum.txt`` beside them.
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
from lo_core.datasets.hilti_2022 import BMI085
from lo_core.se3 import se3_inverse
from lo_core.types import NS_PER_S, LidarParams

NAME = "oxford_spires"

CAM_T_LIDAR = pose_from_quaternion(
    0.003242860366163889, -0.07368532755947366, -0.05485800045216396,
    0.5023769275907106, 0.49990425097844265, -0.49648618825384844, 0.5012131556048427,
)
CAM_T_IMU = pose_from_quaternion(
    -0.005000230026155717, -0.0031440163748744266, -0.07336562959794378,
    -0.003150684959962717, 0.7095105504964175, -0.7046875827967661, 0.0005124164367280889,
)
IMU_T_LIDAR = se3_inverse(CAM_T_IMU) @ CAM_T_LIDAR
# The ground truth was solved in the LiDAR frame and reported in the rig's "base"
# frame, which sensor.yaml puts 12.4 cm below the LiDAR, turned 180 deg about z.
GT_T_LIDAR = pose_from_quaternion(0.0, 0.0, 0.124, 0.0, 0.0, 1.0, 0.0)

SETUP = SensorSetup(
    lidar_topic="/hesai/pandar",
    imu_topic="/alphasense_driver_ros/imu",
    lidar=LidarParams(rows=64, columns=1200, min_range=1.0, max_range=60.0, rate_hz=10.0, model="QT64"),
    imu_noise=BMI085,
    imu_model="Bosch BMI085",
    imu_T_lidar=IMU_T_LIDAR,
    imu_T_gt=IMU_T_LIDAR @ se3_inverse(GT_T_LIDAR),
)

_DB3 = {
    "blenheim_palace_01": "1710406700_2024-03-14-08-58-21_0_blurred_filtered_compressed.db3",
    "blenheim_palace_02": "1710407340_2024-03-14-09-09-01_0_blurred_filtered_compressed.db3",
    "blenheim_palace_05": "1710410169_2024-03-14-09-56-09_0_blurred_filtered.db3",
    "bodleian_library_02": "1716183690_2024-05-20-06-41-31_0_blurred_filtered_compressed.db3",
    "christ_church_03": "1710755015_2024-03-18-09-43-36_0_blurred_filtered.db3",
    "keble_college_02": "1710255615_2024-03-12-15-00-16_0_blurred_filtered_compressed.db3",
    "keble_college_03": "1710256011_2024-03-12-15-06-52_0_blurred_filtered_compressed.db3",
    "observatory_quarter_01": "1710338090_2024-03-13-13-54-51_blurred_filtered_compressed.db3",
    "observatory_quarter_02": "1710338490_2024-03-13-14-01-30_blurred_filtered.db3",
}

# The paper's list leaves out the sequences split over two bags (christ_church_01/02,
# keble_college_04) and christ_church_05.
SEQUENCES = {
    name: SequenceFiles(name, (".",), "gt-tum.txt", extra=(db3, "metadata.yaml")) for name, db3 in _DB3.items()
}

DATASET = DatasetDefinition(
    name=NAME,
    title="Oxford Spires",
    url="https://dynamic.robots.ox.ac.uk/datasets/oxford-spires/",
    platform="backpack",
    setup=SETUP,
    stamp_at="start",
    sequences=SEQUENCES,
    # TUM, with some poses repeated a few ms apart: keep poses at least 10 ms apart, as evalio does
    read_ground_truth=partial(read_pose_columns, columns=("sec", "x", "y", "z", "qx", "qy", "qz", "qw"),
                              min_step_ns=NS_PER_S // 100),
    how_to_obtain="Download the ROS 2 bag folder (the .db3 and metadata.yaml) and gt-tum.txt from "
    "https://dynamic.robots.ox.ac.uk/datasets/oxford-spires/ (or run `evalio dl oxford_spires/<sequence>`).",
)
