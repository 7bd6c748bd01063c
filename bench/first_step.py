#!/usr/bin/env python
"""The correlative first step's guess per sequence: scan 1 against scan 0, as the odometry presets call it.

For each sequence: the true step (from ground truth), the guess's error against it (translation in m,
turn in deg), and the search's time (median of 3, after one warm-up). ``--motorway-os1-64 OFFSET`` adds
the held-out motorway with its LiDAR swapped to an OS1-64 and its seed moved by OFFSET, the scene of
``tests/test_pipeline.py::test_a_recording_that_starts_at_speed_is_tracked_from_its_first_step``
(-100: ``heldout_dev``'s seed, as the test). Run it in two worktrees to compare two versions
(docs/benchmarks.md, "The first step made robust"); ``--json`` also writes each guess (x, y in m, yaw in
rad, exactly) to compare them.

    python bench/first_step.py --sequences "heldout_dev_short/*" --motorway-os1-64 -100
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def motorway_os1_64(offset: int):
    from dataclasses import replace

    from lo_core.simulator.catalogue import HELDOUT_SPECS
    from lo_core.simulator.source import SimulatedSequence

    motorway = next(s for s in HELDOUT_SPECS if s.name.startswith("highway"))
    return SimulatedSequence(replace(motorway, lidar="os1_64", seed=motorway.seed + offset, duration_s=0.65), "bench")


def guess_row(name: str, seq) -> dict:
    import numpy as np

    from lo_core.config import InitializationConfig
    from lo_core.first_step import correlative_first_step
    from lo_core.se3 import se3_inverse

    init = InitializationConfig()  # the search's settings at their defaults, as the presets leave them
    s0, s1 = list(seq.scans(2))
    gt = seq.ground_truth_lidar().interpolate(np.array([s0.stamp_ns, s1.stamp_ns]))
    truth = se3_inverse(gt[0]) @ gt[1]

    def search():
        return correlative_first_step(s1.points, s0.points, init.first_step_reach,
                                      np.radians(init.first_step_yaw_reach), init.first_step_min_height)

    search()  # compiled and cached kernels warmed
    times = []
    for _ in range(3):
        start = time.perf_counter()
        guess = search()
        times.append(time.perf_counter() - start)
    yaw = lambda T: np.arctan2(T[1, 0], T[0, 0])  # noqa: E731
    return {"sequence": name, "true_m": float(np.hypot(*truth[:2, 3])), "true_deg": float(np.degrees(yaw(truth))),
            "error_m": float(np.hypot(*(guess[:2, 3] - truth[:2, 3]))),
            "error_deg": float(np.degrees(yaw(guess) - yaw(truth))), "ms": float(np.median(times) * 1e3),
            "guess": [float(guess[0, 3]), float(guess[1, 3]), float(yaw(guess))]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="*", default=["heldout_dev_short/*"], help="catalogue names or globs")
    parser.add_argument("--motorway-os1-64", type=int, nargs="*", default=[], metavar="OFFSET",
                        help="the held-out motorway with an OS1-64, its seed moved by OFFSET (the test: -100)")
    parser.add_argument("--json", help="also write the rows here")
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand, open_sequence

    named = [(f"motorway OS1-64, seed offset {o}", lambda o=o: motorway_os1_64(o)) for o in args.motorway_os1_64]
    for pattern in args.sequences:
        named += [(n, lambda n=n: open_sequence(n)) for n in expand(pattern)]
    print("| sequence | true step | guess error (m / deg) | search ms |\n|---|---|---|---:|")
    rows = []
    for name, opener in named:
        row = guess_row(name, opener())
        rows.append(row)
        print(f"| `{name}` | {row['true_m']:.2f} m, {row['true_deg']:+.2f} deg | {row['error_m']:.2f} / "
              f"{row['error_deg']:+.2f} | {row['ms']:.0f} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
