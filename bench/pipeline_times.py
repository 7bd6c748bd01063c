#!/usr/bin/env python
"""Every registered pipeline on one sequence: ms per scan and RTE over 10 s, against kiss_icp.

Runs each pipeline at its defaults (lo_core: the ``odometry`` preset, no oracle, as the others have
none) over the first ``--scans`` scans from the scan cache, one after the other, single-threaded, in
the process each runs in for real (evalio's in a child process; its times are measured there, without
the messages). Prints median and p95 ms per scan, the ratio of the median to kiss_icp's from the same
run, and the RTE over 10 s. Timings on this machine are noisy: read ratios.

    python bench/pipeline_times.py synthetic_short/campus_handheld_os1_64 --scans 150
    python bench/pipeline_times.py synthetic_short/forest_trail_atv_vlp16 --only kiss_icp evalio/kiss
"""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequence", help="a catalogue name")
    parser.add_argument("--scans", type=int, default=150)
    parser.add_argument("--only", nargs="+", metavar="PIPELINE", help="these pipelines (default: every one)")
    parser.add_argument("--json", action="store_true", help="print one JSON object per pipeline")
    args = parser.parse_args(argv)

    from lo_core.catalogue import open_sequence
    from lo_core.paths import cache_dir
    from lo_core.registry import get_pipeline, pipeline_names
    from lo_core.run import RunSpec, compute_run
    from lo_core.sources.scan_cache import CachedScans

    sequence = CachedScans(open_sequence(args.sequence), cache_dir())
    names = args.only or pipeline_names()
    if "kiss_icp" not in names:
        names = ["kiss_icp", *names]
    rows = []
    for name in names:
        entry = get_pipeline(name)
        params = entry.load_preset("odometry") if "odometry" in entry.preset_names() else {}
        spec = RunSpec(name, entry.config(params), scans=args.scans)
        try:
            run, metrics = compute_run(sequence, spec)
        except Exception as e:  # one pipeline's failure is a row, not the end of the table
            rows.append({"pipeline": name, "error": f"{type(e).__name__}: {e}"})
            print(f"{name}: failed: {e}", file=sys.stderr)
            continue
        timing = run.timing()
        rows.append({"pipeline": name, "version": entry.version(), "scans": len(run.reports),
                     "failed_scans": run.failed_scans, "median_ms": timing["scan_median_ms"],
                     "p95_ms": timing["scan_p95_ms"], "rte_m": metrics["rte_trans_m"], "rte_deg": metrics["rte_rot_deg"]})
        print(f"{name}: {timing['scan_median_ms']:.1f} ms/scan", file=sys.stderr)
    kiss = next((r["median_ms"] for r in rows if r["pipeline"] == "kiss_icp" and "median_ms" in r), float("nan"))
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    print(f"{args.sequence}, {args.scans} scans, 1 thread")
    print(f"{'pipeline':<14} {'version':<8} {'med ms':>7} {'p95 ms':>7} {'x kiss':>6} {'RTE m':>6} {'deg':>5}")
    for r in rows:
        if "error" in r:
            print(f"{r['pipeline']:<14} failed: {r['error'][:55]}")
            continue
        print(f"{r['pipeline']:<14} {r['version']:<8} {r['median_ms']:>7.1f} {r['p95_ms']:>7.1f} "
              f"{r['median_ms'] / kiss:>6.2f} {r['rte_m']:>6.3f} {r['rte_deg']:>5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
