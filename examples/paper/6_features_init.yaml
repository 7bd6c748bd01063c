# Paper Fig. "features": each feature set from each initialization, against ground-truth
# initialization of the same feature set (symmetric-log axis in the paper: point features blow up).
name: paper-features-x-init
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
grid:
  features.types:
    planar: [planar]
    edge: [edge]
    point: [point]
    planar_edge: [planar, edge]
  initialization.method: [ground_truth, identity, constant_velocity, imu]
baseline: {initialization.method: ground_truth}
metrics: [rte_trans_m@10s]
