# The paper's Sec. V-F and Fig. 7 ("features"): "We specifically test the combination of point
# features, planar features, and planar and edge features ... Point features were chosen at the exact
# locations of edge and planar features ... Fig. 7 shows the relative change from initialization
# using a constant velocity model to initializing with the identity."
# Here: the base case (no dewarping) with each feature set, from constant velocity (the ground-truth
# step, the paper's oracle) and from identity; the baseline is constant velocity, so each change is
# the paper's "from constant velocity to identity". Point features sit at a sector's planar and edge
# feature locations, thinned evenly to the point maximum (lo_core/features.py, select_features).
# Deviations: none.
name: paper-features-x-init
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
grid:
  features.types:
    planar: [planar]
    planar_edge: [planar, edge]
    point: [point]
  initialization.method: [constant_velocity, identity]
baseline: {initialization.method: constant_velocity}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
