#!/usr/bin/env python
"""kiss-icp on the twins: does deskewing help, and does its per-scan time stay flat within a run?

Per sequence, kiss-icp 1.3 at 1 thread with deskew off and on: RTE over 10 s, median ms per scan and
the median of the first and last 25 scans, and its adaptive threshold (sigma; it matches within
3 sigma) over the first and last 25 scans. With deskew off, a probe also times a 1-iteration ICP
from the same guess on the same map before each real one: ICP time over that time estimates the
iterations, and the map's size is read after each scan (the probe's own ICP is not in the timings).

    python bench/kiss_on_twins.py
    python bench/kiss_on_twins.py --sequences synthetic_short/campus_backpack_qt64 --scans 150
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from registration import probe_icp_iterations  # noqa: E402  (the same probe as bench/registration.py's)

DEFAULT_SEQUENCES = ["synthetic_short/campus_handheld_os1_64", "synthetic_short/indoor_handheld_xt32",
                     "synthetic_short/campus_backpack_qt64"]
EDGE = 25  # scans at each end of a run whose medians are compared


def run_kiss(sequence, deskew: bool, scans: int) -> dict:
    from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory

    pipeline = KissIcpPipeline(sequence.lidar, KissIcpConfig(deskew=deskew), threads=1)
    kiss = pipeline._kiss
    sigma, map_points = [], []
    icp_s, one_s = probe_icp_iterations(kiss, threads=1) if not deskew else ([], [])
    process = pipeline.process

    def recorded(scan):
        out = process(scan)
        sigma.append(kiss.adaptive_threshold.get_threshold())
        if not deskew:
            map_points.append(len(kiss.local_map.point_cloud()))
        return out

    pipeline.process = recorded
    run = estimate_trajectory(sequence, pipeline, limit=scans)
    ms = run.scan_seconds * 1000.0
    if one_s:  # the probe's 1-iteration ICP is not kiss-icp's time
        ms = ms - np.array(one_s) * 1000.0
    metrics = evaluate(run.trajectory, sequence.ground_truth(), window="10s")
    row = {"deskew": deskew, "rte_m": metrics["rte_trans_m"], "rot_deg": metrics["rte_rot_deg"],
           "median_ms": float(np.median(ms)), "first_ms": float(np.median(ms[:EDGE])),
           "last_ms": float(np.median(ms[-EDGE:])), "sigma_first": float(np.median(sigma[:EDGE])),
           "sigma_last": float(np.median(sigma[-EDGE:]))}
    if icp_s:
        ratio = np.array(icp_s[1:]) / np.array(one_s[1:])
        row.update(iterations_first=float(np.median(ratio[:EDGE])), iterations_last=float(np.median(ratio[-EDGE:])),
                   map_first=float(np.median(map_points[1:EDGE])), map_last=float(np.median(map_points[-EDGE:])))
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=DEFAULT_SEQUENCES, help="catalogue names or globs")
    parser.add_argument("--scans", type=int, default=150, help="scans per sequence (default 150)")
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand, open_sequence
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans

    print("| sequence | deskew | RTE 10 s (m / deg) | ms/scan: median (first / last 25) | sigma m (first / last) "
          "| ICP iterations (first / last) | map points (first / last) |")
    print("|---|---|---|---|---|---|---|")
    for name in [n for pattern in args.sequences for n in expand(pattern)]:
        sequence = CachedScans(open_sequence(name), cache_dir())
        for deskew in (False, True):
            r = run_kiss(sequence, deskew, args.scans)
            probe = (f"{r['iterations_first']:.0f} / {r['iterations_last']:.0f} | {r['map_first'] / 1e3:.0f}k / "
                     f"{r['map_last'] / 1e3:.0f}k" if "iterations_first" in r else "- | -")
            print(f"| {name} | {'on' if deskew else 'off'} | {r['rte_m']:.3f} / {r['rot_deg']:.2f} | {r['median_ms']:.0f} "
                  f"({r['first_ms']:.0f} / {r['last_ms']:.0f}) | {r['sigma_first']:.2f} / {r['sigma_last']:.2f} | {probe} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
