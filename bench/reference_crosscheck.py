#!/usr/bin/env python
"""lo_core's reference preset against the paper's own LOAM, compiled (evalio's ``loam``), on the same scans.

For every sequence, each pipeline runs over the same cached scans with
constant-velocity initialization from its own estimate and no dewarping
(evalio's ``loam`` does exactly that: it starts each registration from its
last step), and the script reports:

* RTE over 10 s (translation and rotation) per pipeline, and lo_core's ratio to
  the compiled reference (target: within 15 %);
* per-scan relative-pose differences between lo_core's steps and the reference's
  (median and 95th percentile), and each one's median step error against
  ground truth;
* median ms per scan (both single-threaded, in the same run).

Pipelines (``--pipelines`` picks some):

* ``loam s2s``: evalio ``loam``, scan-to-scan, with the parameters the paper's
  runs set (rpl-cmu/lidar-evaluations ``params.py``) and, where it sets none,
  the reference library's own defaults (contagon/loam ``registration.h``);
* ``loam s2s evalio``: evalio ``loam`` with evalio's defaults but scan-to-scan;
* ``loam map3``: evalio ``loam`` with all of evalio's defaults (a 3-scan local map);
* ``lo_core reference``: ``examples/configs/reference_loam.yaml``, the paper's fork (contagon/loam);
* ``lo_core as evalio's loam``: the preset with evalio's upstream LOAM's plane (least-squares plane, no
  scan-line guard): the like-for-like check of the implementation;
* ``lo_core default``: lo_core's own defaults, for what the preset changes;
* ``kiss-icp``: kiss-icp 1.3 (deskew off, 1 thread), for speed: not in the default set.

    python bench/reference_crosscheck.py                          # every short twin, 150 scans
    python bench/reference_crosscheck.py --sequences 'synthetic/*' --scans 600
    python bench/reference_crosscheck.py --json out.json --jobs 2
    python bench/reference_crosscheck.py --one-at-a-time --pipelines 'loam s2s' 'lo_core reference'

Needs the ``evalio`` extra. Scans come from (and go to) the scan cache.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

# Single-threaded, like evalio's loam: set before numba is first imported (here or in a worker).
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

PRESET = "reference_loam"
CV_FROM_ESTIMATE = {"initialization.method": "constant_velocity", "initialization.velocity_source": "estimate"}
#: evalio ``loam`` set to the paper's runs: params.py's feature and iteration values, the rest from
#: contagon/loam's RegistrationParams defaults (evalio's own defaults differ in the lines marked)
PAPER_LOAM = {
    "num_local_map_scans": 1,
    "neighbor_points": 4,  # evalio 3
    "number_sectors": 6,
    "max_edge_feats_per_sector": 10,  # evalio 5
    "max_planar_feats_per_sector": 50,
    "edge_feat_threshold": 50.0,  # evalio 100
    "planar_feat_threshold": 1.0,
    "occlusion_thresh": 0.9,  # evalio 0.5
    "parallel_thresh": 0.01,  # evalio 1.0
    "max_icf_iterations": 20,
    "rotation_convergence_thresh": 1e-3,  # evalio 1e-4
    "position_convergence_thresh": 1e-2,  # evalio 1e-3
    "num_edge_neighbors": 5,
    "max_edge_neighbor_dist": 1.0,  # evalio 2.0
    "min_line_fit_points": 3,
    "min_line_condition_number": 10.0,  # evalio 5.0
    "num_plane_neighbors": 5,
    "max_plane_neighbor_dist": 2.0,  # evalio 4.0
    "min_plane_fit_points": 4,
    "max_avg_point_plane_dist": 0.1,  # evalio 0.2
}
LOCAL_MAP_10 = {"registration.target": "local_map", "registration.local_map_scans": 10}
PIPELINES = {
    "loam s2s": ("evalio", PAPER_LOAM),
    "loam s2s evalio": ("evalio", {"num_local_map_scans": 1}),
    "loam map3": ("evalio", {}),
    "lo_core reference": ("lo_core on the preset", {}),
    # the preset set to what evalio compiles: upstream DanMcGann/loam, whose planes are the least-squares
    # planes (not through the nearest point) with no scan-line guard; the paper ran the contagon fork
    "lo_core as evalio's loam": ("lo_core on the preset", {"registration.plane_anchor": "fit",
                                                           "registration.plane_min_lines": 1}),
    "lo_core default": ("lo_core", {}),
    "kiss-icp": ("kiss_icp", {}),  # deskew off, 1 thread: the speed yardstick
    "kiss-icp deskew": ("kiss_icp", {"deskew": True}),
    # lo_core as a real odometry, nothing from ground truth (presets odometry and odometry_imu), scan-to-scan
    # or a local map; "odometry imu": constant-velocity initialization with the window's IMU dewarping
    "lo_core odometry": ("lo_core preset odometry", {}),
    "lo_core odometry map10": ("lo_core preset odometry", LOCAL_MAP_10),
    "lo_core odometry imu": ("lo_core preset odometry_imu", {"initialization.method": "constant_velocity"}),
    "lo_core odometry_imu": ("lo_core preset odometry_imu", {}),
    "lo_core odometry_imu map10": ("lo_core preset odometry_imu", LOCAL_MAP_10),
}
DEFAULT_PIPELINES = ["loam s2s", "loam map3", "lo_core reference", "lo_core as evalio's loam", "lo_core default"]
REFERENCE = "loam s2s"
REVERTED = "lo_core reference, default "


def reverted_pipelines() -> dict:
    """The preset with one field at a time back at lo_core's default: what each choice changes."""
    from lo_core.config import PipelineConfig
    from lo_core.presets import load_preset

    default = PipelineConfig().model_dump(mode="json")
    out = {}
    for section, fields in load_preset(PRESET).items():
        for name, value in fields.items():
            if default[section][name] != value:
                out[f"{REVERTED}{section}.{name}"] = ("lo_core on the preset", {f"{section}.{name}": default[section][name]})
    return out


def lo_core_config(kind: str, overrides: dict):
    """lo_core's configuration for a pipeline entry: dotted overrides on a preset or on the defaults.
    The reference preset and the defaults are initialised by constant velocity from the estimate;
    the odometry presets bring their own initialization."""
    from lo_core.config import PipelineConfig
    from lo_core.presets import load_preset

    if kind.startswith("lo_core preset "):
        return PipelineConfig.from_overrides(load_preset(kind.removeprefix("lo_core preset ")), overrides)
    base = load_preset(PRESET) if kind == "lo_core on the preset" else {}
    return PipelineConfig.from_overrides(base, {**overrides, **CV_FROM_ESTIMATE})


def run_one(task):
    """One (sequence, pipeline) in a worker process: poses, step errors, timing, RTE."""
    name, label, scans, settings = task
    from lo_core.catalogue import open_sequence
    from lo_core.evalio_pipeline import EvalioPipeline, evalio_kit
    from lo_core.paths import cache_dir
    from lo_core.metrics import evaluate
    from lo_core.odometry import estimate_trajectory
    from lo_core.pipeline import LidarOdometry
    from lo_core.sources.scan_cache import CachedScans

    sequence = CachedScans(open_sequence(name), cache_dir())
    kind, params = {**PIPELINES, **reverted_pipelines()}[label]
    if kind == "evalio":
        make = lambda: EvalioPipeline("loam", params, *evalio_kit(sequence))  # noqa: E731
    elif kind == "kiss_icp":
        from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline

        make = lambda: KissIcpPipeline(sequence.lidar, KissIcpConfig(**params), threads=1)  # noqa: E731
    else:
        make = lambda: LidarOdometry(lo_core_config(kind, {**params, **settings}), sequence)  # noqa: E731
    estimate_trajectory(sequence, make(), limit=3)  # warm-up: JIT loading, allocator
    started = time.perf_counter()
    run = estimate_trajectory(sequence, make(), limit=scans)
    metrics = evaluate(run.trajectory, sequence.ground_truth(), window="10s")
    lidar = run.trajectory.poses @ sequence.imu_T_lidar
    truth = sequence.ground_truth_lidar().interpolate(run.trajectory.stamps_ns)
    return {
        "sequence": name, "pipeline": label, "scans": len(run.reports),
        "rte_trans_m": metrics["rte_trans_m"], "rte_rot_deg": metrics["rte_rot_deg"],
        "ate_trans_m": metrics["ate_trans_m"],
        "scan_median_ms": run.timing()["scan_median_ms"], "failed_scans": run.failed_scans,
        "wall_s": time.perf_counter() - started,
        "steps": steps(lidar).tolist(), "gt_steps": steps(truth).tolist(),
    }


def steps(poses: np.ndarray) -> np.ndarray:
    return np.linalg.inv(poses[:-1]) @ poses[1:]


def step_differences(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step: translation (m) and rotation (deg) of ``inv(b) a``."""
    d = np.linalg.inv(b) @ a
    cos = np.clip((np.trace(d[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return np.linalg.norm(d[:, :3, 3], axis=1), np.degrees(np.arccos(cos))


def summarise(results: list[dict]) -> list[dict]:
    by = {(r["sequence"], r["pipeline"]): r for r in results}
    rows = []
    for (name, label), r in sorted(by.items()):
        ref = by.get((name, REFERENCE))
        own = np.array(r["steps"])
        err_t, err_r = step_differences(own, np.array(r["gt_steps"]))
        row = {k: r[k] for k in ("sequence", "pipeline", "scans", "rte_trans_m", "rte_rot_deg", "ate_trans_m",
                                  "scan_median_ms", "failed_scans")}
        row["step_err_median_mm"] = float(np.median(err_t) * 1000)
        row["step_err_median_deg"] = float(np.median(err_r))
        if ref is not None:
            row["rte_ratio_to_reference"] = r["rte_trans_m"] / ref["rte_trans_m"]
            dt, dr = step_differences(own, np.array(ref["steps"]))
            row["vs_reference_median_mm"] = float(np.median(dt) * 1000)
            row["vs_reference_p95_mm"] = float(np.percentile(dt, 95) * 1000)
            row["vs_reference_median_deg"] = float(np.median(dr))
            row["time_ratio_to_reference"] = r["scan_median_ms"] / ref["scan_median_ms"]
        rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    head = ("| sequence | pipeline | RTE 10 s (m) | rot (deg) | / loam s2s | step vs loam s2s, median / p95 (mm) "
            "| step error vs GT, median (mm) | ms/scan |")
    out = [head, "|" + "---|" * 8]
    for r in rows:
        ratio = f"{r['rte_ratio_to_reference']:.2f}" if "rte_ratio_to_reference" in r else "-"
        vs = (f"{r['vs_reference_median_mm']:.1f} / {r['vs_reference_p95_mm']:.1f}"
              if "vs_reference_median_mm" in r and r["pipeline"] != REFERENCE else "-")
        out.append(f"| {r['sequence'].split('/')[-1]} | {r['pipeline']} | {r['rte_trans_m']:.3f} | "
                   f"{r['rte_rot_deg']:.2f} | {ratio} | {vs} | {r['step_err_median_mm']:.1f} | "
                   f"{r['scan_median_ms']:.0f} |")
    return "\n".join(out)


LIKE_FOR_LIKE = "lo_core as evalio's loam"


def verdict(rows: list[dict], candidate: str = LIKE_FOR_LIKE, tolerance: float = 0.15) -> list[str]:
    misses = [f"{r['sequence']}: {r['rte_ratio_to_reference']:.2f}x" for r in rows
              if r["pipeline"] == candidate and "rte_ratio_to_reference" in r
              and abs(r["rte_ratio_to_reference"] - 1.0) > tolerance]
    return misses


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sequences", nargs="+", default=["synthetic_short/*"],
                        help="catalogue names or globs (default: the short twins)")
    parser.add_argument("--scans", type=int, default=150, help="scans per sequence (default 150)")
    parser.add_argument("--pipelines", nargs="+", default=DEFAULT_PIPELINES, choices=list(PIPELINES))
    parser.add_argument("--one-at-a-time", action="store_true",
                        help="also run the preset with each of its fields back at lo_core's default")
    parser.add_argument("--jobs", type=int, default=1, help="processes side by side (timings noisier above 1)")
    parser.add_argument("--json", type=Path, help="also write the rows (and the raw steps) here")
    parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                        help="dotted lo_core settings applied to every lo_core pipeline, e.g. "
                             "registration.plane_other_lines=1 (values read as YAML)")
    args = parser.parse_args(argv)
    settings = {}
    for item in args.set:
        field, sep, value = item.partition("=")
        if not sep or not field:
            parser.error(f"--set {item!r}: expected FIELD=VALUE")
        settings[field] = yaml.safe_load(value)
    try:
        import evalio  # noqa: F401
    except ImportError:
        print("needs evalio: pip install 'lo-bench[evalio]'", file=sys.stderr)
        return 2
    from lo_core.catalogue import expand

    names = [n for pattern in args.sequences for n in expand(pattern)]
    if not names:
        print(f"no sequence matches {' '.join(args.sequences)}", file=sys.stderr)
        return 2
    labels = list(args.pipelines) + (list(reverted_pipelines()) if args.one_at_a_time else [])
    tasks = [(n, p, args.scans, settings) for n in names for p in labels]
    started = time.perf_counter()
    results = []
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for k, result in enumerate(pool.map(run_one, tasks), 1):
            results.append(result)
            print(f"[{k}/{len(tasks)}] {result['sequence']} {result['pipeline']}: RTE {result['rte_trans_m']:.3f} m, "
                  f"{result['scan_median_ms']:.0f} ms/scan", file=sys.stderr, flush=True)
    rows = summarise(results)
    print(markdown(rows))
    print(f"\n{len(names)} sequences x {len(labels)} pipelines, {args.scans} scans, "
          f"{time.perf_counter() - started:.0f} s, {args.jobs} job(s)"
          + (f", lo_core with {' '.join(args.set)}" if args.set else ""))
    if LIKE_FOR_LIKE in labels and REFERENCE in labels:
        misses = verdict(rows)
        print(f"{LIKE_FOR_LIKE} within 15% of loam s2s on every sequence" if not misses
              else f"{LIKE_FOR_LIKE} outside 15% of loam s2s: " + "; ".join(misses))
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
