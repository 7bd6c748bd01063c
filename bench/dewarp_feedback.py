#!/usr/bin/env python
"""Constant-velocity dewarping from lo_core's own estimate, with and without the refinement.

Scan-to-scan, dewarping scan k with the previous estimated step puts that step's error
into the registration of k twice, once through k (dewarped with it) and once through the
target k-1 (dewarped with the error before): e_k = (e_{k-2} - e_{k-1}) / 2, whose
characteristic roots are 1/2 and -1, so an alternating error never decays. Dewarping
again with the scan's own estimate (``dewarp.refinements: 1``) gives e_k = e_{k-1} / 3.

Everything from the estimate (constant-velocity initialization), planar features,
plane-to-plane; RTE over 10 s and median ms per scan for: no dewarping, dewarping
with the ground-truth velocity (the paper's oracle), and from the estimate with 0, 1
and 2 refinements.

    python bench/dewarp_feedback.py                       # three short twins, 150 scans
    python bench/dewarp_feedback.py --sequences 'synthetic_short/*' --scans 150
"""

from __future__ import annotations

import argparse
import sys

COMMON = {"features.types": ["planar"], "registration.planar_residual": "plane_to_plane",
          "initialization.method": "constant_velocity", "initialization.velocity_source": "estimate"}
CV = {"dewarp.method": "constant_velocity"}
VARIANTS = {
    "none": {},
    "CV, ground-truth velocity": {**CV, "dewarp.velocity_source": "ground_truth"},
    "CV from estimate, 0 refinements": {**CV, "dewarp.velocity_source": "estimate", "dewarp.refinements": 0},
    "CV from estimate, 1 refinement": {**CV, "dewarp.velocity_source": "estimate", "dewarp.refinements": 1},
    "CV from estimate, 2 refinements": {**CV, "dewarp.velocity_source": "estimate", "dewarp.refinements": 2},
}
DEFAULT_SEQUENCES = ["synthetic_short/urban_road_car_os2_128", "synthetic_short/campus_handheld_os1_64",
                     "synthetic_short/campus_aggressive_os0_128"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sequences", nargs="+", default=DEFAULT_SEQUENCES, help="catalogue names or globs")
    parser.add_argument("--scans", type=int, default=150)
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand, open_sequence
    from lo_core.config import PipelineConfig
    from lo_core.paths import cache_dir
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory
    from lo_core.pipeline import LidarOdometry
    from lo_core.sources.scan_cache import CachedScans

    print("| sequence | dewarping | RTE 10 s (m) | rot (deg) | ms/scan |")
    print("|---|---|---|---|---|")
    for name in [n for pattern in args.sequences for n in expand(pattern)]:
        seq = CachedScans(open_sequence(name), cache_dir())
        for label, overrides in VARIANTS.items():
            config = PipelineConfig.from_overrides({}, {**COMMON, **overrides})
            run = estimate_trajectory(seq, LidarOdometry(config, seq), limit=args.scans)
            m = evaluate(run.trajectory, seq.ground_truth(), window="10s")
            print(f"| {name.split('/')[-1]} | {label} | {m['rte_trans_m']:.3f} | {m['rte_rot_deg']:.2f} | "
                  f"{run.timing()['scan_median_ms']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
