#!/usr/bin/env python
"""Per-scan time against kiss-icp, measured scan by scan in one process (claim: lo_core at most 0.5x).

Runs kiss-icp (deskew off, 1 thread, the yardstick of `bench/reference_crosscheck.py`) and each chosen
pipeline side by side in one process: each runs a block of ``--block`` scans in its turn, the order
rotating from block to block, so each pipeline's time is measured under the same machine state as
kiss-icp's, a second or two apart. Timings on this machine can differ by 1.4x from one process to the
next, so runs in separate processes cannot tell such ratios apart; handing every scan to each in turn
would measure each with caches the others just emptied. Prints each pipeline's median ms per scan and
its ratio to kiss-icp's median, with HOLDS or FAILS against ``--target``.

    python bench/speed_ratio.py heldout_fresh2_short/parking_lot_car_xt32 --scans 300
    python bench/speed_ratio.py heldout_fresh2_short/village_car_os1_64 --pipelines "lo_core odometry map10"
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from reference_crosscheck import PIPELINES, lo_core_config  # noqa: E402

YARDSTICK = "kiss-icp"
LO_CORE = [name for name, (kind, _) in PIPELINES.items() if kind.startswith("lo_core preset ")]


def make_pipeline(label: str, sequence):
    from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline
    from lo_core.pipeline import LidarOdometry

    kind, params = PIPELINES[label]
    if kind == "kiss_icp":
        return KissIcpPipeline(sequence.lidar, KissIcpConfig(**params), threads=1)
    if not kind.startswith("lo_core"):
        raise SystemExit(f"{label!r}: only kiss-icp and lo_core pipelines run in this process")
    return LidarOdometry(lo_core_config(kind, params), sequence)


def interleaved_seconds(sequence, labels: list[str], scans: int, warm: int, block: int) -> dict[str, np.ndarray]:
    """Each pipeline's seconds per scan: blocks of ``block`` scans handed to each pipeline in turn, the
    order rotating from block to block; the first scan of each block is left out (its caches are cold
    after the other pipelines' turns), and so are the first ``warm`` scans."""
    pipelines = [make_pipeline(label, sequence) for label in labels]
    streams = [iter(sequence.scans(scans)) for _ in labels]
    seconds = {label: [] for label in labels}
    for b in range(-(-scans // block)):
        for k in range(len(labels)):
            j = (b + k) % len(labels)
            for i in range(b * block, min((b + 1) * block, scans)):
                scan = next(streams[j], None)
                if scan is None:
                    break
                started = time.perf_counter()
                pipelines[j].process(scan)
                if i >= warm and i > b * block:
                    seconds[labels[j]].append(time.perf_counter() - started)
    for pipeline in pipelines:
        pipeline.close()
    return {label: np.array(s) for label, s in seconds.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequences", nargs="+", help="catalogue names")
    parser.add_argument("--pipelines", nargs="+", default=LO_CORE, choices=[p for p in PIPELINES if p != YARDSTICK],
                        help="lo_core pipelines of bench/reference_crosscheck.py (default: the odometry presets)")
    parser.add_argument("--scans", type=int, default=300)
    parser.add_argument("--warm", type=int, default=10, help="first scans left out of the times")
    parser.add_argument("--block", type=int, default=20, help="scans each pipeline runs in its turn")
    parser.add_argument("--target", type=float, default=0.5, help="the claim: at most this times kiss-icp")
    args = parser.parse_args(argv)

    from lo_core.catalogue import open_sequence
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans

    labels = [YARDSTICK, *args.pipelines]
    print(f"claim: per-scan time at most {args.target}x kiss-icp's (medians over the same scans, 1 thread)")
    print("| sequence | pipeline | ms/scan | / kiss-icp | verdict |")
    print("|---|---|---|---|---|")
    held = True
    for name in args.sequences:
        sequence = CachedScans(open_sequence(name), cache_dir())
        list(sequence.scans(args.scans))  # rendered or read once before timing
        seconds = interleaved_seconds(sequence, labels, args.scans, args.warm, args.block)
        yardstick = seconds[YARDSTICK]
        print(f"| {name} | {YARDSTICK} | {1e3 * np.median(yardstick):.1f} | - | - |")
        for label in args.pipelines:
            ratio = float(np.median(seconds[label]) / np.median(yardstick))
            verdict = "HOLDS" if ratio <= args.target else "FAILS"
            held &= ratio <= args.target
            print(f"| {name} | {label} | {1e3 * np.median(seconds[label]):.1f} | {ratio:.2f}x | {verdict} |")
    print("HOLDS" if held else "FAILS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
