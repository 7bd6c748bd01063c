# lo_core set to the registration of the paper's reference LOAM (contagon/loam, driven by
# rpl-cmu/lidar-evaluations' params.py): every choice below is one that reference makes and
# lo_core's default does not. docs/reference-fidelity.md lists each difference, where the
# reference makes it, and what it changes. Which features, curvature, initialization and
# dewarping are left to the experiment; lo_core's defaults are the reference's thresholds.
#   lobench odometry synthetic_short/campus_handheld_os1_64 --config examples/configs/reference_loam.yaml
#   in a spec:  preset: reference_loam   (the spec's base: then overrides it field by field)
preprocess:
  parallel_at_jumps: false   # computeValidPoints: a point at an occlusion skips the parallel test
features:
  suppression: 3             # extractSector*Features mark idx-n+1 .. idx+n-1 (n = neighbor_points 4)
  max_column_gap: 1          # the dense grid's zeros are out of range: a missing return rejects its neighbours
  max_edge: 11               # the sector loops stop once the count *exceeds* the maximum (10 / 50)
  max_planar: 51
  max_point: 51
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
  fit_at: source_point       # associatePlanes/Edges: knnSearch around the moved source point, every round
  plane_min_points: 4        # min_plane_fit_points of num_plane_neighbors 5
  edge_min_linearity: 0.0    # fitLine's condition number is always the maximum: no line is rejected
  plane_fit: algebraic       # fitPlane: least squares of p . a = 1, signed mean offset as its guard
  plane_anchor: nearest_point      # fitPlane: d = points.row(0) . n, the plane through the nearest point
  # plane-to-plane adds the source-plane term where the source fit passes and keeps the point-to-plane
  # term everywhere (associatePlanes with use_plane_to_plane, the API params.py drives)
  unfitted_source: point_to_plane
initialization:
  imu_integration: reference  # integrate_along_lidarscans stops at the last IMU sample before the scan
dewarp:
  imu_integration: reference
