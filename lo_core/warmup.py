"""Compile (or load from cache) every Numba kernel in this process.

Call it once before forking workers: two processes compiling the same kernel at
the same moment can leave each other a corrupt cache entry.
"""

from __future__ import annotations

from lo_core.config import PipelineConfig

SEQUENCE = "synthetic_short/forest_trail_atv_vlp16"
SCANS = 3
#: together these configurations reach every kernel: each curvature, residual family and motion source
CONFIGS = (
    {},
    {"dewarp.method": "imu", "initialization.method": "imu", "features.curvature": "nn_eigen",
     "features.types": ["planar", "edge", "point"], "registration.planar_residual": "plane_to_plane"},
    {"dewarp.method": "constant_velocity", "initialization.method": "constant_velocity",
     "features.curvature": "scanline_eigen", "registration.planar_residual": "pseudo_point_to_plane",
     "registration.epsilon": 0.5, "registration.solver": "levenberg_marquardt"},
)


def warm_up() -> None:
    from lo_core.catalogue import open_sequence
    from lo_core.metrics import evaluate_metrics
    from lo_core.run import RunSpec, run_and_write

    sequence = open_sequence(SEQUENCE)
    for overrides in CONFIGS:
        spec = RunSpec(config=PipelineConfig.from_overrides({}, overrides), scans=SCANS)
        run, _ = run_and_write(sequence, spec)
        evaluate_metrics(run.trajectory, sequence.ground_truth())
