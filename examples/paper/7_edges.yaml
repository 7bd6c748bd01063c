# The paper's Sec. V-F and Fig. 9 ("feature comparison"): "We additionally test the performance of the
# various features outright initialized with a constant velocity model ... edge features seemed to
# improve performance rather minimally ... The counterexample to this is in the HeLiPR and Botanic
# Garden trajectories, where the environments are extremely unstructured."
# Here: the base case (no dewarping) from constant velocity (the ground-truth step), each feature set
# against planar only. These runs are also 6_features_init's at constant velocity: computed once.
# Deviations: structured and unstructured are the twins' world kinds (forest and urban road against
# campus and indoor), as the paper names its datasets; not yet a measured quantity (issue 14).
name: paper-edges
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
base:
  initialization: {method: constant_velocity}
grid:
  features.types:
    planar: [planar]
    planar_edge: [planar, edge]
    point: [point]
baseline: {features.types: planar}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
