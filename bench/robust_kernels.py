"""Accuracy of the robust kernel choices on the synthetic twins (RTE over 10 s).

Not a speed benchmark: it records the measurement behind lo_core's default
kernel, Cauchy(0.05 m), versus the reference implementation's Huber(1.0).
Every row runs the same pipeline on the same 15 s slice; only the kernel differs.

    python bench/robust_kernels.py [--scans N]
"""

from __future__ import annotations

import argparse

from lo_core.catalogue import open_sequence
from lo_core.config import PipelineConfig
from lo_core.metrics import evaluate
from lo_core.odometry import estimate_trajectory
from lo_core.pipeline import LidarOdometry

KERNELS = [("huber", 1.0), ("huber", 0.1), ("cauchy", 0.05), ("geman_mcclure", 0.05)]
CASES = [
    ("synthetic_short/indoor_handheld_xt32", {"dewarp.method": "imu"}),
    ("synthetic_short/campus_handheld_os1_64", {"dewarp.method": "imu"}),
    ("synthetic_short/urban_road_car_os2_128", {"dewarp.method": "imu", "initialization.method": "identity"}),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scans", type=int, default=None, help="scans per sequence (default: all 150)")
    args = parser.parse_args()
    print("| sequence | setting | " + " | ".join(f"{k}({s:g})" for k, s in KERNELS) + " |")
    print("|---|---|" + "---:|" * len(KERNELS))
    for name, overrides in CASES:
        seq = open_sequence(name)
        scans = list(seq.scans(args.scans))  # render once, replay for every kernel
        gt = seq.ground_truth()
        path, window = gt.path_length(), int(10 * seq.lidar.rate_hz)
        travelled = float((path[window:] - path[:-window]).mean())  # distance covered in 10 s
        cells = []
        for kernel, scale in KERNELS:
            cfg = PipelineConfig.from_overrides(
                overrides={**overrides, "registration.robust": kernel, "registration.robust_scale": scale}
            )
            replay = _Replay(seq, scans)
            run = estimate_trajectory(replay, LidarOdometry(cfg, seq))
            rte = evaluate(run.trajectory, seq.ground_truth(), window="10s")["rte_trans_m"]
            cells.append(f"{rte:.3f} m ({100 * rte / travelled:.2f} %)")
        setting = ", ".join(f"{k}={v}" for k, v in overrides.items())
        print(f"| {name} | {setting} | " + " | ".join(cells) + " |", flush=True)


class _Replay:
    """The sequence with its scans already rendered."""

    def __init__(self, seq, scans):
        self._seq, self._scans = seq, scans

    def __getattr__(self, attr):
        return getattr(self._seq, attr)

    def scans(self, limit=None):
        return iter(self._scans[:limit])

    def scan_count(self):
        return len(self._scans)


if __name__ == "__main__":
    main()
