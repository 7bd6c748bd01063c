#!/usr/bin/env python
"""How hard each sequence's motion is for a constant-velocity model, from its ground truth alone.

Per sequence, over its first ``--scans`` LiDAR stamps (ground truth only: nothing is rendered):

* ``step rot``: RMS rotation between consecutive scans (deg per scan), and the median speed;
* ``CV dev``: RMS rotation of the constant-velocity prediction's error, ``inv(step_k-1) @ step_k``
  (deg per scan): what dewarping and initialization from the last step get wrong;
* ``kiss model error``: kiss-icp's measure of that error (translation + ``2 r sin(theta / 2)`` with its
  default ``max_range`` r = 100 m), whose RMS is its adaptive correspondence threshold: 3x it is how far
  kiss-icp looks for a match;
* for simulated sequences, the body's yaw rate split into the path's heading and the yaw channel.

    python bench/twin_motion.py
    python bench/twin_motion.py --sequences "heldout_dev/*" --scans 300
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

KISS_MAX_RANGE_M = 100.0  # kiss-icp's default data.max_range, which its model error uses


def rotation_angles(T: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip((np.trace(T[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))


def motion_row(name: str, scans: int) -> dict:
    from lo_core.catalogue import open_sequence

    seq = open_sequence(name)
    truth = seq.ground_truth_lidar()
    period_ns = int(round(seq.lidar.sweep_seconds * 1e9))
    stamps = np.arange(truth.stamps_ns[0], truth.stamps_ns[-1], period_ns)[:scans]
    poses = truth.interpolate(stamps)
    steps = np.linalg.inv(poses[:-1]) @ poses[1:]
    deviation = np.linalg.inv(steps[:-1]) @ steps[1:]
    theta = rotation_angles(deviation)
    model_error = np.linalg.norm(deviation[:, :3, 3], axis=1) + 2.0 * KISS_MAX_RANGE_M * np.sin(theta / 2.0)
    row = {
        "sequence": name,
        "speed_m_s": float(np.median(np.linalg.norm(steps[:, :3, 3], axis=1)) / seq.lidar.sweep_seconds),
        "step_rot_rms_deg": float(np.degrees(np.sqrt(np.mean(rotation_angles(steps) ** 2)))),
        "cv_dev_rms_deg": float(np.degrees(np.sqrt(np.mean(theta ** 2)))),
        "kiss_model_error_rms_m": float(np.sqrt(np.mean(model_error ** 2))),
    }
    if hasattr(seq, "channels"):
        row.update(heading_split(seq, (stamps - stamps[0]) / 1e9))
    return row


def heading_split(seq, seconds: np.ndarray) -> dict:
    """RMS yaw rate (deg/s) of the path's heading and of the yaw channel, at the scan times."""
    from lo_core.simulator.motion import CH_X, CH_Y, CH_YAW, _channel, path_heading

    ch = seq.channels
    heading, channel = [], []
    for t in seconds:
        _, dx, ddx = _channel(ch[CH_X], t)
        _, dy, ddy = _channel(ch[CH_Y], t)
        heading.append(path_heading(dx, dy, ddx, ddy)[1])
        channel.append(_channel(ch[CH_YAW], t)[1])
    rms = lambda v: float(np.degrees(np.sqrt(np.mean(np.square(v)))))  # noqa: E731
    return {"heading_rate_rms_deg_s": rms(heading), "yaw_channel_rate_rms_deg_s": rms(channel)}


def markdown(rows: list[dict]) -> str:
    lines = ["| sequence | speed (m/s) | step rot (deg) | CV dev (deg) | kiss model error (m) | heading / yaw channel (deg/s) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        split = (f"{r['heading_rate_rms_deg_s']:.1f} / {r['yaw_channel_rate_rms_deg_s']:.1f}"
                 if "heading_rate_rms_deg_s" in r else "-")
        lines.append(f"| {r['sequence']} | {r['speed_m_s']:.2f} | {r['step_rot_rms_deg']:.2f} | {r['cv_dev_rms_deg']:.2f} | "
                     f"{r['kiss_model_error_rms_m']:.2f} | {split} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["synthetic_short/*"], help="catalogue names or globs")
    parser.add_argument("--scans", type=int, default=150, help="scan stamps per sequence (default 150)")
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand

    names = [n for pattern in args.sequences for n in expand(pattern)]
    if not names:
        print(f"no sequence matches {args.sequences}", file=sys.stderr)
        return 2
    print(markdown([motion_row(n, args.scans) for n in names]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
