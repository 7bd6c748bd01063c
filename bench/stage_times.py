#!/usr/bin/env python
"""Where lo_core's time goes on one sequence: ms per scan, per stage, and RTE over 10 s.

Runs one configuration (a preset plus ``--set`` settings) over the first ``--scans`` scans of a
sequence from the scan cache, single-threaded, and prints the median and mean ms per scan, the mean
ms of each stage (initialization, dewarp, features, registration; what is left is the local map's
upkeep), the mean registration rounds and the RTE over 10 s. ``--profile`` adds the 25 functions
with the most time of their own. Compare code versions by running it from two checkouts one after
the other (timings on this machine are noisy: alternate, and read ratios).

    python bench/stage_times.py heldout_dev_short/parking_lot_car_xt32 --preset odometry \\
        --set registration.target=local_map --set registration.local_map_scans=10
    python bench/stage_times.py synthetic_short/campus_atv_os1_128 --preset reference_loam --profile
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequence", help="a catalogue name")
    parser.add_argument("--preset", default="odometry", help="a lo_core preset (lobench presets)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a dotted setting")
    parser.add_argument("--scans", type=int, default=200)
    parser.add_argument("--warm", type=int, default=10, help="first scans left out of the times")
    parser.add_argument("--profile", action="store_true", help="cProfile the timed scans")
    args = parser.parse_args(argv)

    from lo_core.catalogue import open_sequence
    from lo_core.config import PipelineConfig
    from lo_core.paths import cache_dir
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory
    from lo_core.pipeline import LidarOdometry
    from lo_core.presets import load_preset
    from lo_core.sources.scan_cache import CachedScans

    overrides = {}
    for setting in args.set:
        field, _, value = setting.partition("=")
        overrides[field] = yaml.safe_load(value)
    config = PipelineConfig.from_overrides(load_preset(args.preset), overrides)
    sequence = CachedScans(open_sequence(args.sequence), cache_dir())
    list(sequence.scans(args.scans))  # rendered or read once before timing
    pipeline = LidarOdometry(config, sequence)
    profiler = None
    if args.profile:
        import cProfile

        profiler = cProfile.Profile()
    started = time.perf_counter()
    run = estimate_trajectory(sequence, _Profiled(pipeline, profiler, args.warm), limit=args.scans)
    wall = time.perf_counter() - started
    reports = run.reports[args.warm:]
    seconds = np.array([r.seconds for r in reports])
    stages: dict[str, list[float]] = {}
    for r in reports:
        for stage, s in r.stage_seconds.items():
            stages.setdefault(stage, []).append(s)
    metrics = evaluate(run.trajectory, sequence.ground_truth(), window="10s")
    print(f"{args.sequence} {args.preset} {' '.join(args.set)}".strip())
    print(f"  {1e3 * np.median(seconds):.1f} ms per scan (median), {1e3 * seconds.mean():.1f} mean, "
          f"{len(run.reports)} scans in {wall:.1f} s")
    print("  stages (mean ms): " + ", ".join(f"{k} {1e3 * np.mean(v):.2f}" for k, v in stages.items()))
    print(f"  rounds per scan {np.mean([r.iterations for r in reports]):.2f}; "
          f"RTE over 10 s {metrics['rte_trans_m']:.4f} m, {metrics['rte_rot_deg']:.3f} deg")
    if profiler is not None:
        import pstats

        pstats.Stats(profiler).sort_stats("tottime").print_stats(25)
    return 0


class _Profiled:
    """The pipeline, profiled after its first ``warm`` scans."""

    def __init__(self, pipeline, profiler, warm: int):
        self.pipeline, self.profiler, self.warm, self.count = pipeline, profiler, warm, 0
        self.pose_offset_s = pipeline.pose_offset_s

    def params(self) -> dict:
        return self.pipeline.params()

    def process(self, scan):
        self.count += 1
        if self.profiler is None or self.count <= self.warm:
            return self.pipeline.process(scan)
        self.profiler.enable()
        try:
            return self.pipeline.process(scan)
        finally:
            self.profiler.disable()


if __name__ == "__main__":
    sys.exit(main())
