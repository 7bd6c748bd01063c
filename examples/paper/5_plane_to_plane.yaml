# Paper Fig. "plane-to-plane": point-to-plane against plane-to-plane residuals.
name: paper-plane-to-plane
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
grid:
  registration.planar_residual: [point_to_plane, plane_to_plane]
baseline: {registration.planar_residual: point_to_plane}
metrics: [rte_trans_m@10s]
