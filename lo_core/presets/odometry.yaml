# lo_core as a real odometry: no oracle, nothing read from ground truth while it runs. Each scan
# starts from the last estimated step (constant velocity) and is dewarped with it, then dewarped
# again with its own estimated step (dewarp.refinements). Works on recordings without ground truth.
# With no step yet, the second scan starts from a correlative search (initialization.first_step),
# so that a recording that starts at speed is tracked from its start.
#   lobench odometry BAG --preset odometry --out traj.csv
#   with IMU from the odometry's own poses:  --preset odometry_imu
#   with a local map of the last 10 scans:   --set registration.target=local_map --set registration.local_map_scans=10
initialization:
  method: constant_velocity
  velocity_source: estimate
  first_step: correlative_search
dewarp:
  method: constant_velocity
  velocity_source: estimate
registration:
  # a plane's points include the nearest planar point on another scan line, as in Zhang and
  # Singh's LOAM: on a sparse LiDAR's far ground rings the five nearest all lie on one line,
  # no plane passes the two-lines test, and nothing holds z and pitch (docs/benchmarks.md)
  plane_other_lines: 1
