# Paper Fig. "curvature": LOAM's curvature against the scan-line and nearest-neighbour eigen scores,
# selecting planar features only, as the paper did.
name: paper-curvature
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
  features: {types: [planar]}
grid:
  features.curvature: [loam, scanline_eigen, nn_eigen]
baseline: {features.curvature: loam}
metrics: [rte_trans_m@10s]
