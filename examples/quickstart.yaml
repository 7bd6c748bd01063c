# Does dewarping help? The paper's dewarping experiment in small: no dewarping vs
# constant-velocity vs IMU dewarping (ground-truth velocities and initialization, as in
# the paper), on three short synthetic twins, 60 scans each, with kiss-icp for reference.
#   lobench run examples/quickstart.yaml --workers 2
name: quickstart-dewarping
description: no dewarping vs constant-velocity vs IMU dewarping, kiss-icp for reference
sequences:
  - synthetic_short/campus_handheld_os1_64
  - synthetic_short/campus_atv_os1_128
  - synthetic_short/forest_trail_atv_vlp16
pipeline: lo_core
grid:
  method:
    none: {dewarp.method: none}
    constant_velocity: {dewarp.method: constant_velocity}
    imu: {dewarp.method: imu}
    kiss_icp: {pipeline: kiss_icp}
baseline: {method: none}
metrics: [rte_trans_m@5s, rte_rot_deg@5s, ate_trans_m]
scans: 60
