# lo_core as a real odometry with an IMU: initialization and dewarping integrate the IMU with the
# velocity and biases of a sliding-window gtsam graph over the odometry's own poses
# (lo_core/imu_window.py), not the graph fitted to ground truth. Until that window has three
# poses, initialization repeats the last step and scans are not dewarped.
#   lobench odometry BAG --preset odometry_imu --out traj.csv
initialization:
  method: imu
  velocity_source: estimate
  imu_states: odometry_window
dewarp:
  method: imu
  velocity_source: estimate
  imu_states: odometry_window
