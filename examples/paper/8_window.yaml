# Paper Fig. "window": RTE against window length for basic scan-to-scan odometry.
name: paper-window
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
metrics: [rte_trans_m@1s, rte_trans_m@2s, rte_trans_m@5s, rte_trans_m@10s, rte_trans_m@20s, rte_trans_m@30s,
          rte_trans_m@60s, rte_trans_m@120s]
