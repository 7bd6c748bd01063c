# The paper's Sec. V-D and Fig. 6 ("pseudo"): "LO was run with only planar features and with varying
# epsilon values ... the introduction of constraints on the orthogonal directions to the normal is
# detrimental ... at epsilon = 0 ... initialization seemed to have a minimal impact ... At epsilon = 1
# when point-to-point is recovered, the results are highly sensitive to initialization."
# Here: the base case (no dewarping) with planar features only, pseudo-point-to-plane, epsilon
# 0, 0.1, ..., 1.0 (the reference's grid) from each of the four initializations (ground truth,
# identity, constant velocity from the ground-truth step, IMU from the offline graph).
# Deviations: the paper shows "a pair of trajectories" and says more behaved alike; this runs each
# twin's first route (7 sequences): its 44 runs per sequence would otherwise be two thirds of the
# whole reproduction.
name: paper-pseudo-epsilon
preset: reference_loam
sequences: [synthetic/campus_handheld_os1_64, synthetic/campus_aggressive_os0_128, synthetic/indoor_handheld_xt32,
            synthetic/campus_backpack_qt64, synthetic/campus_atv_os1_128, synthetic/urban_road_car_os2_128,
            synthetic/forest_trail_atv_vlp16]
scans: 3000
base:
  features: {types: [planar]}
  registration: {planar_residual: pseudo_point_to_plane}
grid:
  registration.epsilon: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
  initialization.method: [ground_truth, identity, constant_velocity, imu]
baseline: {registration.epsilon: 0.0}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
