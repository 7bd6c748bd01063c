# Paper Fig. "dewarp": percent change in RTE over no dewarping; CV and IMU dewarping from
# ground-truth values, ground-truth initialization, planar + edge features.
name: paper-dewarp
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
grid:
  dewarp.method: [none, constant_velocity, imu]
baseline: {dewarp.method: none}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
