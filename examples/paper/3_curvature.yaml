# The paper's Sec. V-C and Fig. 5 ("curvature"): "Curvature computations methods, namely classical
# scan-line based, scanline-eigenvalue, and nearest neighbor eigenvalue methods ... We tune the
# various thresholds for each to emit roughly the same number of features and run experiments with
# only planar features. The exception is in datasets with small beam sizes, where the
# nearest-neighbor eigenvalue approach failed to gather as many features."
# Here: the base case (no dewarping, ground-truth initialization) with planar features only. LOAM's
# curvature at the reference's planar threshold for this experiment, 7.0 (rpl-cmu/lidar-evaluations);
# the scan-line eigen threshold 0.03 emits as many planar features in total over the seven twins'
# first routes (1.00x; 0.85-1.08x per twin; python bench/feature_counts.py). The nearest-neighbour
# eigen method reaches at most 0.72x at any threshold (0.00x on the VLP-16, 0.12x on the QT64: its
# neighbourhoods lie on one scan line), so it keeps its default 3e-3, where it already saturates.
# Deviations: none beyond the thresholds, which the paper tuned on its data and these are tuned on
# the twins' counts (never on their drift).
name: paper-curvature
preset: reference_loam
sequences: [synthetic/*]
scans: 3000
base:
  features: {types: [planar]}
grid:
  curvature:
    loam: {features.curvature: loam, features.planar_threshold: 7.0}
    scanline_eigen: {features.curvature: scanline_eigen, features.planar_threshold: 0.03}
    nn_eigen: {features.curvature: nn_eigen, features.planar_threshold: 0.003}
baseline: {curvature: loam}
metrics: [rte_trans_m@10s, rte_rot_deg@10s]
