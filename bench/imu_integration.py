#!/usr/bin/env python
"""The paper's initialization experiment with both IMU integrations: does the reference's
integration (which stops at the last IMU sample before each scan) decide CV vs IMU?

For every sequence: the initial guess alone (``initialization.method: none``), as the
paper's Fig. "init" measures it, for identity, constant velocity (ground-truth step)
and IMU with ``imu_integration`` exact and reference; RTE over 10 s, and each
guess's median step error. Also the platform's median speed, since the reference's
shortfall is one IMU period of motion.

    python bench/imu_integration.py                           # the short twins, 150 scans
    python bench/imu_integration.py --sequences 'synthetic/*' --scans 600
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

GUESSES = {
    "identity": {"initialization.guess": "identity"},
    "constant velocity": {"initialization.guess": "constant_velocity"},
    "IMU, exact": {"initialization.guess": "imu", "initialization.imu_integration": "exact"},
    "IMU, reference": {"initialization.guess": "imu", "initialization.imu_integration": "reference"},
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sequences", default="synthetic_short/*")
    parser.add_argument("--scans", type=int, default=150)
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand, open_sequence
    from lo_core.config import PipelineConfig
    from lo_core.paths import cache_dir
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory
    from lo_core.pipeline import LidarOdometry
    from lo_core.sources.scan_cache import CachedScans

    print("| sequence | speed (m/s) | IMU rate (Hz) | " + " | ".join(f"{g} RTE 10 s (m)" for g in GUESSES) + " |")
    print("|---|---|---|" + "---|" * len(GUESSES))
    for name in expand(args.sequences):
        seq = CachedScans(open_sequence(name), cache_dir())
        gt = seq.ground_truth()
        seconds = np.diff(gt.stamps_ns) / 1e9
        speed = np.median(np.linalg.norm(np.diff(gt.poses[:, :3, 3], axis=0), axis=1) / seconds)
        imu = seq.imu()
        rate = 1e9 / np.median(np.diff(imu.stamps_ns))
        cells = []
        for overrides in GUESSES.values():
            config = PipelineConfig.from_overrides({"initialization": {"method": "none"}}, overrides)
            run = estimate_trajectory(seq, LidarOdometry(config, seq), limit=args.scans)
            cells.append(evaluate(run.trajectory, gt, window="10s")["rte_trans_m"])
        print(f"| {name.split('/')[-1]} | {speed:.1f} | {rate:.0f} | " + " | ".join(f"{c:.3f}" for c in cells) + " |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
