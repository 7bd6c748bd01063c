# Paper Fig. "pseudo": pseudo-point-to-plane with growing epsilon (epsilon = 1 is point-to-point),
# from ground-truth and from constant-velocity initialization.
name: paper-pseudo-epsilon
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
  registration: {planar_residual: pseudo_point_to_plane}
grid:
  registration.epsilon: [0.0, 0.01, 0.1, 0.5, 1.0]
  initialization.method: [ground_truth, constant_velocity]
baseline: {registration.epsilon: 0.0}
metrics: [rte_trans_m@10s]
