# The paper's Sec. V-A and Fig. 3 ("init"): "we compute the wRTE for each initialization scheme with
# no optimization, including using the identity, constant velocity, and IMU integration. For the
# constant velocity, we use ground truth poses from the prior timestep to compute, and the IMU
# integration integrates on top of a ground truth poses with velocity and biases from our offline
# factor graph optimization."
# Here: initialization.method none reports the guess as the estimate; constant velocity repeats the
# previous ground-truth step; the IMU integrates from the ground-truth pose with the offline graph's
# velocity and biases, both as the reference does (stopping at the last IMU sample before the scan)
# and exactly (to the scan stamp), so the findings can say which reproduces the paper and why.
# Deviations: none in the setup (the IMU integrated exactly is an addition).
name: paper-initialization
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
base:
  initialization: {method: none, velocity_source: ground_truth}
grid:
  guess:
    identity: {initialization.guess: identity}
    constant_velocity: {initialization.guess: constant_velocity}
    imu_reference: {initialization.guess: imu, initialization.imu_integration: reference}
    imu_exact: {initialization.guess: imu, initialization.imu_integration: exact}
baseline: {guess: identity}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
