# Paper Fig. "curvature": LOAM's curvature against the scan-line and nearest-neighbour eigen scores.
name: paper-curvature
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
grid:
  features.curvature: [loam, scanline_eigen, nn_eigen]
baseline: {features.curvature: loam}
metrics: [rte_trans_m@10s]
