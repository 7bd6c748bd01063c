#!/usr/bin/env python
"""Planar features per scan of each curvature method, and the planar threshold that makes a method
emit as many as LOAM's curvature: the paper's curvature experiment "tune[s] the various thresholds
for each to emit roughly the same number of features" (examples/paper/3_curvature.yaml uses them).

With the reference preset and planar features only, over scans spread through the first 15 s of
each sequence, it prints the mean count per scan of LOAM's curvature at ``--loam-threshold`` (the
reference's 7.0 for this experiment), then for each eigen method the threshold whose total count
over the sequences equals LOAM's (a bisection on a log scale), with the per-sequence ratio. Where
a method cannot reach LOAM's count at any threshold (nearest-neighbour eigen on sparse sensors,
whose neighbourhoods lie on one scan line, as the paper found), it says so.

    python bench/feature_counts.py
    python bench/feature_counts.py --sequences "synthetic_short/*" --every 15
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("NUMBA_NUM_THREADS", "2")

import numpy as np  # noqa: E402

#: (method, lowest and highest threshold searched)
EIGEN_METHODS = (("scanline_eigen", 1e-4, 10.0), ("nn_eigen", 1e-5, 1.0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=[f"synthetic_short/{n}" for n in _twin_names()],
                        help="catalogue names or globs (default: the seven twins' first routes)")
    parser.add_argument("--scans", type=int, default=150, help="scans read per sequence")
    parser.add_argument("--every", type=int, default=30, help="count every Nth scan")
    parser.add_argument("--loam-threshold", type=float, default=7.0)
    parser.add_argument("--steps", type=int, default=14, help="bisection steps per method")
    args = parser.parse_args(argv)

    from lo_core.catalogue import expand, open_sequence
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans

    names = [n for pattern in args.sequences for n in expand(pattern)]
    data = {}
    for name in names:
        sequence = CachedScans(open_sequence(name), cache_dir())
        data[name] = (sequence, [s for i, s in enumerate(sequence.scans(args.scans)) if i % args.every == 0])

    loam = counts(data, "loam", args.loam_threshold)
    total = sum(loam.values())
    print(f"LOAM curvature, planar threshold {args.loam_threshold:g}: planar features per scan")
    for name, c in loam.items():
        print(f"  {name:48s} {c:8.0f}")
    for method, low, high in EIGEN_METHODS:
        ceiling = counts(data, method, high)
        if sum(ceiling.values()) < total:
            print(f"{method}: at most {sum(ceiling.values()) / total:.2f}x LOAM's count at any threshold up to "
                  f"{high:g} (per sequence: {ratios(ceiling, loam)})")
            continue
        for _ in range(args.steps):
            mid = float(np.sqrt(low * high))
            if sum(counts(data, method, mid).values()) < total:
                low = mid
            else:
                high = mid
        found = counts(data, method, high)
        print(f"{method}: threshold {high:.3g} gives {sum(found.values()) / total:.3f}x LOAM's count "
              f"(per sequence: {ratios(found, loam)})")
    return 0


def _twin_names() -> list[str]:
    from lo_core.simulator.catalogue import SPECS

    return [spec.name for spec in SPECS]


def counts(data: dict, curvature: str, threshold: float) -> dict[str, float]:
    """sequence -> mean planar features per counted scan."""
    from lo_core.config import PipelineConfig
    from lo_core.pipeline import LidarOdometry
    from lo_core.presets import load_preset

    config = load_preset("reference_loam")
    config.setdefault("features", {}).update(curvature=curvature, planar_threshold=threshold, types=["planar"])
    config = PipelineConfig.model_validate(config)
    out = {}
    for name, (sequence, scans) in data.items():
        pipeline = LidarOdometry(config, sequence)
        out[name] = float(np.mean([len(pipeline.scan_features(s, s.points).planar_idx) for s in scans]))
    return out


def ratios(found: dict[str, float], reference: dict[str, float]) -> str:
    return ", ".join(f"{name.split('/', 1)[-1]} {found[name] / reference[name]:.2f}" for name in found)


if __name__ == "__main__":
    sys.exit(main())
