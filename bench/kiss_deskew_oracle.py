#!/usr/bin/env python
"""Why kiss-icp's deskewing hurts on a twin: the same scans fed to kiss-icp four ways.

Per sequence (a simulated one: the exact motion is needed), kiss-icp 1.3 at 1 thread on the first
``--scans`` scans:

* ``off``: the rendered scans, kiss-icp's deskew off (poses at the scan stamp);
* ``on``: the rendered scans, kiss-icp's own deskew (from its last step; poses at the sweep's end);
* ``oracle``: each scan deskewed to its sweep's end with the *exact* motion, kiss-icp's deskew off
  (poses at the sweep's end): what perfect deskewing gives, and a check that the twin's per-point
  stamps and kiss-icp's convention agree;
* ``cv_truth``: each scan deskewed as kiss-icp does (constant velocity from the last step, to the sweep's
  end), but with the *exact* last step (from the end of the sweep before the previous one to the previous sweep's end) instead of
  kiss-icp's estimate of it, kiss-icp's deskew off: what the constant-velocity prediction costs on this
  motion, without kiss-icp's estimation errors;
* ``mean_truth``: the same with the exact motion over this very sweep (its mean velocity): what the
  constant-velocity shape within one sweep costs, with a perfect prediction of its mean;
* ``on_first_oracle``: as ``on``, but the first scan deskewed with the exact motion (kiss-icp starts
  from a zero velocity, so its own deskew leaves the first scan bent, and its map keeps that scan's
  points: a voxel full of 20 points takes no more);
* ``static``: every beam fired from the pose at the scan stamp (``render(k, static=True)``): no
  distortion at all.

For each: RTE over 10 s, ms per scan (median of the first and last 25), kiss-icp's adaptive
threshold sigma (first / last 25), ICP iterations (the 1-iteration probe of ``bench/registration.py``),
the local map's size, and the RMS error of each estimated step (pose to next pose) against the exact
one: the step kiss-icp's own deskew bends the next sweep with.

``--without-tilt-harmonics`` runs a counterfactual, not a twin: the same sequence with the second
harmonic of pitch and roll set to 0 (``docs/simulator.md``, "Open: the tilt harmonics"), everything
else (the path, the world, the yaw sway, the first harmonic of the tilt) unchanged, rendered afresh
and not cached. It tests whether that harmonic is what the results above depend on.

    python bench/kiss_deskew_oracle.py --sequences synthetic_short/campus_handheld_os1_64 --scans 150
    python bench/kiss_deskew_oracle.py --without-tilt-harmonics --variants off on
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from registration import probe_icp_iterations  # noqa: E402

EDGE = 25
VARIANTS = ("off", "on", "oracle", "cv_truth", "mean_truth", "on_first_oracle", "static")


class _Rendered:
    """A simulated sequence rendered afresh, never from the scan cache (a counterfactual must not reach
    it); with ``static``, every beam fired from the pose at the scan stamp."""

    def __init__(self, sim, static: bool = False):
        self._sim, self._static = sim, static

    def __getattr__(self, name):
        return getattr(self._sim, name)

    def scans(self, limit=None):
        count = self._sim.scan_count() if limit is None else min(limit, self._sim.scan_count())
        for k in range(count):
            yield self._sim.render(k, static=self._static)


def oracle_deskew(sim, scan):
    """Points moved to the LiDAR frame at the scan's last point time, with the exact motion."""
    t0 = (scan.stamp_ns - sim.scan_stamp_ns(0)) / 1e9
    t_end = float(scan.t.max())
    times, inverse = np.unique(scan.t, return_inverse=True)
    poses = sim.body_poses_at(np.append(t0 + times, t0 + t_end)) @ sim.imu_T_lidar
    end_T = np.linalg.inv(poses[-1]) @ poses[:-1]  # lidar_end_T_lidar(t) per distinct time
    R, p = end_T[inverse, :3, :3], end_T[inverse, :3, 3]
    return np.einsum("nij,nj->ni", R, scan.points) + p


def cv_truth_deskew(sim, scan, steps_back: int = 1):
    """kiss-icp's deskew, ``exp((s - 1) log(delta))`` with ``s`` the point's time normalised over the
    sweep, and ``delta`` the exact motion over one sweep period: the last step, as kiss-icp predicts it
    (``steps_back=1``: from two sweep ends back to the previous sweep's end), or this sweep's own (0)."""
    from lo_core.se3 import se3_exp, se3_log

    t0 = (scan.stamp_ns - sim.scan_stamp_ns(0)) / 1e9
    t_min, t_end = float(scan.t.min()), float(scan.t.max())
    period = sim.lidar.sweep_seconds
    end = t0 + t_end - steps_back * period
    ends = sim.body_poses_at(np.array([end - period, end])) @ sim.imu_T_lidar
    xi = se3_log(np.linalg.inv(ends[0]) @ ends[1])
    times, inverse = np.unique(scan.t, return_inverse=True)
    s = (times - t_min) / (t_end - t_min)
    T = np.array([se3_exp((si - 1.0) * xi) for si in s])
    R, p = T[inverse, :3, :3], T[inverse, :3, 3]
    return np.einsum("nij,nj->ni", R, scan.points) + p


def step_errors(estimate, truth) -> tuple[float, float]:
    """RMS error of the estimated motion from one pose to the next against the exact one (m, deg): the
    step kiss-icp deskews the next sweep with."""
    exact = truth.interpolate(estimate.stamps_ns)
    est_steps = np.linalg.inv(estimate.poses[:-1]) @ estimate.poses[1:]
    true_steps = np.linalg.inv(exact[:-1]) @ exact[1:]
    err = np.linalg.inv(true_steps) @ est_steps
    angle = np.arccos(np.clip((np.trace(err[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    return float(np.sqrt(np.mean(np.sum(err[:, :3, 3] ** 2, axis=1)))), float(np.degrees(np.sqrt(np.mean(angle ** 2))))


def run(name, cached, sim, variant, scans, fixed_threshold=None):
    from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory
    from lo_core.types import Scan

    pipeline = KissIcpPipeline(cached.lidar, KissIcpConfig(deskew=variant in ("on", "on_first_oracle"), fixed_threshold=fixed_threshold), threads=1)
    kiss = pipeline._kiss
    icp_s, one_s = probe_icp_iterations(kiss, threads=1)
    sigma, map_points = [], []
    process = pipeline.process

    def recorded(scan):
        if variant in ("oracle", "cv_truth", "mean_truth"):
            points = (oracle_deskew(sim, scan) if variant == "oracle"
                      else cv_truth_deskew(sim, scan, steps_back=1 if variant == "cv_truth" else 0))
            scan = Scan(scan.stamp_ns, points, scan.t, scan.row, scan.col, scan.intensity)
        if variant == "on_first_oracle" and not sigma:
            scan = Scan(scan.stamp_ns, oracle_deskew(sim, scan), scan.t, scan.row, scan.col, scan.intensity)
        out = process(scan)
        sigma.append(kiss.adaptive_threshold.get_threshold())
        map_points.append(len(kiss.local_map.point_cloud()))
        return out

    pipeline.process = recorded
    if variant in ("oracle", "cv_truth", "mean_truth"):
        pipeline.pose_offset_s = cached.lidar.sweep_seconds
    source = _Rendered(sim, static=True) if variant == "static" else cached
    result = estimate_trajectory(source, pipeline, limit=scans)
    ms = (result.scan_seconds - np.array(one_s)) * 1000.0
    ratio = np.array(icp_s[1:]) / np.array(one_s[1:])
    truth = cached.ground_truth()
    m = evaluate(result.trajectory, truth, window="10s")
    step_m, step_deg = step_errors(result.trajectory, truth)
    return {"sequence": name, "variant": variant, "rte_m": m["rte_trans_m"], "rot_deg": m["rte_rot_deg"],
            "step_m": step_m, "step_deg": step_deg,
            "ms_first": float(np.median(ms[:EDGE])), "ms_last": float(np.median(ms[-EDGE:])),
            "sigma_first": float(np.median(sigma[:EDGE])), "sigma_last": float(np.median(sigma[-EDGE:])),
            "it_first": float(np.median(ratio[:EDGE])), "it_last": float(np.median(ratio[-EDGE:])),
            "map_first": float(np.median(map_points[1:EDGE])), "map_last": float(np.median(map_points[-EDGE:]))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", nargs="+", default=["synthetic_short/campus_handheld_os1_64"])
    parser.add_argument("--scans", type=int, default=150)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--without-tilt-harmonics", action="store_true",
                        help="counterfactual: the second harmonic of pitch and roll set to 0 (not cached)")
    parser.add_argument("--fixed-threshold", type=float, default=None,
                        help="metres: kiss-icp's adaptive threshold off, this sigma instead (a diagnosis)")
    args = parser.parse_args(argv)
    from lo_core.catalogue import expand, open_sequence
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans

    print("| sequence | variant | RTE 10 s (m / deg) | ms/scan (first / last 25) | sigma m (first / last) "
          "| ICP iterations (first / last) | map points (first / last) | step error (m / deg) |")
    print("|---|---|---|---|---|---|---|---|")
    for name in [n for pattern in args.sequences for n in expand(pattern)]:
        sim = open_sequence(name)
        if args.without_tilt_harmonics:
            from lo_core.simulator.motion import CH_PITCH, CH_ROLL

            channels = sim.channels.copy()
            channels[CH_PITCH, 1, 0] = channels[CH_ROLL, 1, 0] = 0.0
            sim.__dict__["channels"] = channels  # the world is built from x and y only: unchanged
            cached = _Rendered(sim)
            name = f"{name} (no tilt harmonics)"
        else:
            cached = CachedScans(sim, cache_dir())
        if args.fixed_threshold:
            name = f"{name} (sigma fixed at {args.fixed_threshold:g} m)"
        for variant in args.variants:
            r = run(name, cached, sim, variant, args.scans, args.fixed_threshold)
            print(f"| {name} | {variant} | {r['rte_m']:.3f} / {r['rot_deg']:.2f} | {r['ms_first']:.0f} / {r['ms_last']:.0f} "
                  f"| {r['sigma_first']:.2f} / {r['sigma_last']:.2f} | {r['it_first']:.0f} / {r['it_last']:.0f} "
                  f"| {r['map_first'] / 1e3:.0f}k / {r['map_last'] / 1e3:.0f}k | {r['step_m']:.3f} / {r['step_deg']:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
