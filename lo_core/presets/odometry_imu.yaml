# lo_core as a real odometry with an IMU: initialization and dewarping integrate the IMU with the
# velocity and biases of a sliding-window gtsam graph over the odometry's own poses
# (lo_core/imu_window.py), not the graph fitted to ground truth. Until the window has a second
# of poses, initialization and dewarping are the preset odometry's: the estimated step (from a
# correlative search before there is one), refined.
#   lobench odometry BAG --preset odometry_imu --out traj.csv
initialization:
  method: imu
  velocity_source: estimate
  imu_states: odometry_window
  first_step: correlative_search
dewarp:
  method: imu
  velocity_source: estimate
  imu_states: odometry_window
registration:
  # a plane's points include the nearest planar point on another scan line, as in Zhang and
  # Singh's LOAM: on a sparse LiDAR's far ground rings the five nearest all lie on one line,
  # no plane passes the two-lines test, and nothing holds z and pitch (docs/benchmarks.md)
  plane_other_lines: 1
