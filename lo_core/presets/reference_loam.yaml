# lo_core set to the registration of the paper's reference LOAM (contagon/loam, driven by
# rpl-cmu/lidar-evaluations' params.py): every choice below is one that reference makes and
# lo_core's default does not. docs/reference-fidelity.md lists each difference, where the
# reference makes it, and what it changes. Features, initialization and dewarping are left
# to the experiment (lo_core's defaults are already the reference's feature parameters).
#   lobench odometry synthetic_short/campus_handheld_os1_64 --config examples/configs/reference_loam.yaml
#   in a spec:  preset: reference_loam   (the spec's base: then overrides it field by field)
registration:
  robust: huber              # Huber(1.0) on every residual (registration.cpp: new ceres::HuberLoss(1.0))
  robust_scale: 1.0
  solver: levenberg_marquardt  # Ceres' default trust region strategy
  max_iterations: 20         # params.py: reg_params.max_iterations = 20
  inner_iterations: 4        # registration-inl.h: at most 4 Ceres iterations per association round
  convergence_rotation: 0.001
  convergence_translation: 0.01
  min_associations: 100
  plane_radius: 2.0          # max_plane_neighbor_dist
  edge_radius: 1.0           # max_edge_neighbor_dist
  max_correspondence_distance: 2.0  # max_point_neighbor_dist
  plane_anchor: nearest_point      # target_plane_points.row(0), the nearest target planar point
  unfitted_source: skip            # plane-to-plane drops a point whose source plane fit fails
initialization:
  imu_integration: reference  # integrate_along_lidarscans stops at the last IMU sample before the scan
dewarp:
  imu_integration: reference
