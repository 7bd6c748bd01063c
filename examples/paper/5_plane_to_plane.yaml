# The paper's Sec. V-E and Fig. 8 ("plane-to-plane"): "We also empirically test plane-to-plane
# features against the standard point-to-plane counterpart. Only planar features are used along with
# ground truth initialization. We present the results as the percent change over standard
# point-to-plane in wRTE."
# Here: the base case (no dewarping, ground-truth initialization) with planar features only.
# Deviations: none.
name: paper-plane-to-plane
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
base:
  features: {types: [planar]}
grid:
  registration.planar_residual: [point_to_plane, plane_to_plane]
baseline: {registration.planar_residual: point_to_plane}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
