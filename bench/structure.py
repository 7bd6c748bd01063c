#!/usr/bin/env python
"""How well a sequence's planar features constrain a scan-to-scan registration, per sequence.

The numbers are ``lo_core.structure.sequence_structure``'s (see its module for what each means):
along track (how much the planes hold the direction of travel), min eig (the worst-held direction),
up (height, pitch and roll), and how many planes fit of how many planar features; medians over
scans spread over each sequence. ``lobench reproduce`` reads along track per sequence for the edges
claim, a measured quantity in place of the world's name (issue 14).

    python bench/structure.py
    python bench/structure.py --sequences "heldout_dev/*" --scans 10
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def sequence_row(name: str, scans: int) -> dict:
    from lo_core.catalogue import open_sequence
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans
    from lo_core.structure import sequence_structure

    return {"sequence": name, **sequence_structure(CachedScans(open_sequence(name), cache_dir()), scans)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["synthetic_short/*"], help="catalogue names or globs")
    parser.add_argument("--scans", type=int, default=10, help="scans spread over each sequence (default 10)")
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand

    print("| sequence | along track | min eig | up | planes / planar features |")
    print("|---|---|---|---|---|")
    for name in [n for pattern in args.sequences for n in expand(pattern)]:
        r = sequence_row(name, args.scans)
        print(f"| {name} | {r['along_track']:.3f} | {r['min_eig']:.3f} | {r['up']:.3f} | "
              f"{r['planes']:.0f} / {r['planar']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
