"""Compile (or load from cache) every Numba kernel in this process.

Two processes compiling the same kernel at the same moment can leave each other a
corrupt cache entry: :func:`warm_up_once` takes turns with every other process on
the machine (a file lock in the cache folder) and runs once per process.
"""

from __future__ import annotations

import fcntl

from lo_core.config import PipelineConfig
from lo_core.paths import cache_dir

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
    from lo_core.run import RunSpec, compute_run

    sequence = open_sequence(SEQUENCE)
    for overrides in CONFIGS:
        spec = RunSpec(config=PipelineConfig.from_overrides({}, overrides), scans=SCANS)
        run, _ = compute_run(sequence, spec)
        evaluate_metrics(run.trajectory, sequence.ground_truth())


_warm = False


def warm_up_once() -> None:
    """:func:`warm_up`, once in this process, one process at a time on this machine."""
    global _warm
    if _warm:
        return
    lock = cache_dir() / "numba-warmup.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        warm_up()
    _warm = True
