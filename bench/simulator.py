#!/usr/bin/env python
"""Simulator rendering speed: scans per second of ``seq.render(k)``.

For each sequence, renders a few warm-up scans (JIT loading, world build),
then times ``render(k)`` for k in range(N) and prints a Markdown table. The ray
caster is a parallel Numba kernel: set ``NUMBA_NUM_THREADS`` to limit it.

    python bench/simulator.py
    python bench/simulator.py --scans 50 --sequences synthetic_short/campus_atv_os1_128
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

DEFAULT_SEQUENCES = [
    "synthetic_short/campus_handheld_os1_64",
    "synthetic_short/campus_atv_os1_128",
    "synthetic_short/forest_trail_atv_vlp16",
]


def time_sequence(name: str, scans: int, warmup: int) -> dict:
    import numpy as np

    from lo_core.catalogue import open_sequence

    t = time.perf_counter()
    seq = open_sequence(name)
    opened = time.perf_counter() - t
    t = time.perf_counter()
    for k in range(warmup):
        seq.render(k)
    warm = time.perf_counter() - t
    count = min(scans, seq.scan_count())
    seconds, points = [], []
    for k in range(count):
        t = time.perf_counter()
        scan = seq.render(k)
        seconds.append(time.perf_counter() - t)
        points.append(len(scan))
    s = np.array(seconds)
    return {
        "sequence": name, "rows": seq.lidar.rows, "columns": seq.lidar.columns, "scans": count,
        "points_per_scan": float(np.mean(points)), "open_s": opened, "warmup_s": warm,
        "median_ms": 1000.0 * float(np.median(s)), "p95_ms": 1000.0 * float(np.percentile(s, 95)),
        "scans_per_s": count / float(s.sum()),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Time the simulator: seq.render(k) for k in range(N) after a warm-up.")
    parser.add_argument("--sequences", nargs="+", default=DEFAULT_SEQUENCES, metavar="NAME",
                        help="catalogue names (default: %(default)s)")
    parser.add_argument("--scans", type=int, default=30, help="timed scans per sequence (default 30)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed scans rendered first (default 2)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the results as JSON")
    args = parser.parse_args(argv)

    import numba

    load_before = os.getloadavg()[0]
    results = [time_sequence(name, args.scans, args.warmup) for name in args.sequences]
    print(f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; numba threads: {numba.get_num_threads()} "
          f"(NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'unset')}), {os.cpu_count()} cores; "
          f"{args.scans} timed scans after {args.warmup} warm-up; 1-min load average {load_before:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after")
    print()
    print("| sequence | rows x cols | points/scan | median ms/scan | p95 ms/scan | scans/s |")
    print("|---|---|---:|---:|---:|---:|")
    for r in results:
        print(f"| `{r['sequence']}` | {r['rows']} x {r['columns']} | {r['points_per_scan']:.0f} | {r['median_ms']:.0f} "
              f"| {r['p95_ms']:.0f} | {r['scans_per_s']:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"numba_threads": numba.get_num_threads(), "results": results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
