#!/usr/bin/env python
"""How well a sequence's planar features constrain a scan-to-scan registration, measured per scan.

For scans spread over each sequence, the planes lo_core fits among a scan's planar features (the
`odometry` preset's extraction, the scan as recorded) give a point-to-plane information matrix per
plane, ``J^T J`` with ``J = [n, q x n]`` (normal ``n`` through ``q``). Averaged over the planes:

* ``along track``: ``d^T H_tt d`` for the direction of travel ``d`` (from ground truth), the mean of
  ``(n . d)^2``: how much the planes hold the motion itself; small in corridors and on open roads;
* ``min eig``: the smallest eigenvalue of the translation block ``H_tt``: the worst-held direction;
* ``up``: the same as along track for the sensor's up axis, what holds height and (with lever arms)
  pitch and roll;
* ``planes``: how many planes fitted, of how many planar features.

A measured quantity to call a sequence structured or not, instead of the world's name (issue 14).
Medians over the scans.

    python bench/structure.py
    python bench/structure.py --sequences "heldout_dev/*" --scans 10
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

MIN_STEP_M = 0.02  # slower than this between scans, the direction of travel is left undefined


def plane_information(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Mean over the planes of ``J^T J`` with ``J = [n, q x n]``: (6, 6), translation block first."""
    jacobian = np.hstack([normals, np.cross(points, normals)])
    return jacobian.T @ jacobian / max(len(normals), 1)


def scan_row(odometry, sequence, truth, k: int) -> dict | None:
    scan = sequence.scan(k)
    cloud = odometry.features(scan, scan.points)
    normals, points = cloud.vectors["planar"], cloud.points["planar"]
    if len(normals) < 10:
        return None
    H = plane_information(normals, points)[:3, :3]
    step = np.linalg.inv(truth[k]) @ truth[k + 1]
    travel = step[:3, 3]
    row = {"min_eig": float(np.linalg.eigvalsh(H)[0]), "up": float(H[2, 2]), "planes": len(normals),
           "planar": len(cloud.raw["planar"]), "along_track": np.nan}
    if np.linalg.norm(travel) > MIN_STEP_M:
        d = travel / np.linalg.norm(travel)
        row["along_track"] = float(d @ H @ d)
    return row


def sequence_row(name: str, scans: int) -> dict:
    from lo_core.catalogue import open_sequence
    from lo_core.config import PipelineConfig
    from lo_core.imu_graph import cache_dir
    from lo_core.pipeline import LidarOdometry
    from lo_core.presets import load_preset
    from lo_core.sources.scan_cache import CachedScans

    sequence = CachedScans(open_sequence(name), cache_dir())
    odometry = LidarOdometry(PipelineConfig.from_overrides(load_preset("odometry"), {}), sequence)
    truth = sequence.ground_truth_lidar().poses
    count = min(sequence.scan_count(), len(truth)) - 1
    rows = [r for k in np.linspace(0, count - 1, scans).astype(int) if (r := scan_row(odometry, sequence, truth, k))]
    median = lambda key: float(np.nanmedian([r[key] for r in rows]))  # noqa: E731
    return {"sequence": name, **{key: median(key) for key in ("along_track", "min_eig", "up", "planes", "planar")}}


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
