# Paper conclusion on edges: planar + edge against planar only, per environment
# (structured campus and indoor twins against the unstructured forest and road twins).
name: paper-edges
preset: reference_loam  # the reference LOAM's registration: Huber(1.0), 4 solver steps a round, ...
sequences: [synthetic/*]
scans: 3000
base:
  dewarp: {method: imu}
grid:
  features.types:
    planar: [planar]
    planar_edge: [planar, edge]
baseline: {features.types: planar}
metrics: [rte_trans_m@10s]
