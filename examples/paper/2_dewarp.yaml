# The paper's Sec. V-B and Fig. 4 ("dewarp"): "We compare dewarping strategies similarly, with ground
# truth IMU and constant velocity values, planar and edge features, and ground truth initialization.
# Experiments were ran with stamps at the start of scans ... We report the percent change in wRTE
# between the dewarping methods and no dewarping."
# Here: the base case (ground-truth initialization, planar + edge, point-to-plane, scan to scan) with
# no dewarping, constant velocity from the ground-truth step, or the IMU from ground truth with the
# offline graph's velocity and biases (integrated as the reference does, the preset's choice).
# Deviations: none.
name: paper-dewarp
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
grid:
  dewarp.method: [none, constant_velocity, imu]
baseline: {dewarp.method: none}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
