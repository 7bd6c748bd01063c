# The paper's Sec. IV-B and Fig. 2 ("window"): RTE against window length for the base case (no
# dewarping, ground-truth initialization, planar + edge features, point-to-plane, scan to scan).
# Deviations: none.
name: paper-window
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
metrics: [rte_trans_m@1s, rte_trans_m@2s, rte_trans_m@5s, rte_trans_m@10s, rte_trans_m@20s, rte_trans_m@30s,
          rte_trans_m@60s, rte_trans_m@120s]
