# Every registered pipeline on the short twins (the first route of each), at its own defaults and
# without oracles: lo_core as an odometry (preset odometry: constant velocity from its own estimate,
# scan to scan, and with a local map of 10 scans), kiss-icp (deskew off and on), and evalio's eight
# compiled pipelines (the evalio extra; lobench pipelines list). Its leaderboard is in the README.
#   lobench run examples/baselines.yaml --workers 2
name: baselines
description: every registered pipeline at its defaults, no oracles, on the short twins
sequences:
  - synthetic_short/campus_aggressive_os0_128
  - synthetic_short/campus_atv_os1_128
  - synthetic_short/campus_backpack_qt64
  - synthetic_short/campus_handheld_os1_64
  - synthetic_short/forest_trail_atv_vlp16
  - synthetic_short/indoor_handheld_xt32
  - synthetic_short/urban_road_car_os2_128
pipeline: lo_core
preset: odometry
grid:
  pipeline:
    lo_core: lo_core
    lo_core_map10: {pipeline: lo_core, registration.target: local_map, registration.local_map_scans: 10}
    kiss_icp: kiss_icp
    kiss_icp_deskew: {pipeline: kiss_icp, deskew: true}
    evalio/ct: evalio/ct
    evalio/dlio: evalio/dlio
    evalio/form: evalio/form
    evalio/genz: evalio/genz
    evalio/kiss: evalio/kiss
    evalio/liosam: evalio/liosam
    evalio/loam: evalio/loam
    evalio/mad: evalio/mad
baseline: {pipeline: kiss_icp}
metrics: [rte_trans_m@10s, rte_rot_deg@10s, ate_trans_m]
