# Paper Fig. "init": how good is each initialization on its own? No optimization is run
# (initialization.method: none reports the guess); CV uses ground-truth velocities, IMU
# integrates on ground truth with the offline graph's velocities and biases.
name: paper-initialization
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  initialization: {method: none, velocity_source: ground_truth}
grid:
  initialization.guess: [identity, constant_velocity, imu]
baseline: {initialization.guess: identity}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
