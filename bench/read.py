#!/usr/bin/env python
"""Read benchmark: decoding PointCloud2 bags into scans, against registering those scans.

One process, one thread count (``--threads``, set in ``NUMBA_NUM_THREADS`` and
the BLAS variables before numba is imported):

1. renders ``--scans`` (+3 warm-up) scans of a simulated sequence once, into
   memory (not timed), and writes them as a bag per storage with
   ``write_bag`` (the Ouster layout: 64 x 1024 x 48 bytes = 3 MiB a cloud);
2. per storage, times ``RosbagSequence.scans()`` scan by scan after a warm-up
   pass (numba kernels loaded): reading the bytes, deserialising, decoding the
   PointCloud2 and assembling the Scan; then once more split into those stages;
3. times lo_core's registration (default configuration, ``estimate_trajectory``:
   processing only, loading excluded) on the scans of the first storage's
   bag, after a warm-up on a throw-away pipeline, as ``bench/registration.py``.

    python bench/read.py                    # 100 scans of synthetic_short/campus_handheld_os1_64, ~1 min
    python bench/read.py --scans 30 --storages sqlite3
    python bench/read.py --json out.json
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

DEFAULT_SEQUENCE = "synthetic_short/campus_handheld_os1_64"
WARMUP_SCANS = 3
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _stats(seconds) -> dict:
    import numpy as np

    ms = np.asarray(seconds) * 1000.0
    return {"median_ms": float(np.median(ms)), "p95_ms": float(np.percentile(ms, 95)), "mean_ms": float(ms.mean()),
            "scans_per_s": float(len(ms) / (ms.sum() / 1000.0))}


def _timed_scans(seq, limit) -> list[float]:
    """Seconds between consecutive scans of the generator: everything a consumer waits for."""
    out = []
    t = time.perf_counter()
    for _ in seq.scans(limit):
        now = time.perf_counter()
        out.append(now - t)
        t = now
    return out


def _stages(seq, limit) -> dict:
    """Median ms per scan of each stage of reading, with the reader's own pieces."""
    import numpy as np

    from lo_core.sources.bag_files import open_reader
    from lo_core.sources.pointcloud2 import decode_cloud

    read, deserialise, decode, assemble = [], [], [], []
    with open_reader(seq.paths) as reader:
        connections = [c for c in reader.connections if c.topic == seq.lidar_topic]
        messages = reader.messages(connections=connections)
        for k in range(limit):
            t0 = time.perf_counter()
            connection, _, raw = next(messages)
            t1 = time.perf_counter()
            msg = reader.deserialize(raw, connection.msgtype)
            t2 = time.perf_counter()
            cloud = decode_cloud(msg, "bench")
            t3 = time.perf_counter()
            seq._assemble(cloud, k)
            t4 = time.perf_counter()
            read.append(t1 - t0), deserialise.append(t2 - t1), decode.append(t3 - t2), assemble.append(t4 - t3)
    return {name: 1000.0 * float(np.median(v)) for name, v in
            [("read", read), ("deserialise", deserialise), ("decode", decode), ("assemble", assemble)]}


def _registration(seq, scans) -> dict:
    from lo_core.config import PipelineConfig
    from lo_core.odometry import estimate_trajectory
    from lo_core.pipeline import LidarOdometry

    warm = LidarOdometry(PipelineConfig(), seq)
    for scan in seq.scans(WARMUP_SCANS):
        warm.process(scan)
    del warm
    run = estimate_trajectory(seq, LidarOdometry(PipelineConfig(), seq), limit=scans)
    return {**_stats(run.scan_seconds), "failed_scans": run.failed_scans}


def run_benchmark(args) -> dict:
    import tempfile

    from lo_core.catalogue import open_sequence
    from lo_core.sources.bag_writer import write_bag
    from lo_core.sources.rosbag import RosbagSequence
    from lo_core.sequence import Sequence

    source = open_sequence(args.sequence)
    count = min(args.scans + WARMUP_SCANS, source.scan_count())
    print(f"rendering {count} scans of {args.sequence} (not timed)", file=sys.stderr, flush=True)
    rendered = list(source.scans(count))

    class Rendered(Sequence):
        name, dataset, lidar = source.name, source.dataset, source.lidar
        imu_noise, imu_T_lidar = source.imu_noise, source.imu_T_lidar

        def scans(self, limit=None):
            return iter(rendered[:limit])

        def scan_count(self):
            return len(rendered)

        def ground_truth(self):
            return source.ground_truth()

        def imu(self):
            return source.imu()

        def digest(self):
            return source.digest()

    results = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "sequence": args.sequence,
               "scans": count - WARMUP_SCANS, "threads": args.threads, "loadavg_before": os.getloadavg()[0],
               "lidar": {"rows": source.lidar.rows, "columns": source.lidar.columns},
               "points_per_scan": int(sum(len(s) for s in rendered) / len(rendered)), "storages": {}}
    with tempfile.TemporaryDirectory(prefix="lobench-read-") as work:
        for storage in args.storages:
            out = Path(work) / storage
            t = time.perf_counter()
            write_bag(Rendered(), out, storage=storage)
            write_s = time.perf_counter() - t
            size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
            t = time.perf_counter()
            seq = RosbagSequence(out)
            open_s = time.perf_counter() - t
            _timed_scans(seq, WARMUP_SCANS)
            per_scan = _timed_scans(seq, None)[WARMUP_SCANS:]
            entry = {"write_s": write_s, "bag_mib": size / 2**20, "open_s": open_s, **_stats(per_scan),
                     "stages_median_ms": _stages(seq, count)}
            results["storages"][storage] = entry
            print(f"{storage}: {entry['median_ms']:.1f} ms/scan, {entry['scans_per_s']:.0f} scans/s "
                  f"(stages {entry['stages_median_ms']})", file=sys.stderr, flush=True)
            if storage == args.storages[0]:
                print("registering the same scans (lo_core default configuration)", file=sys.stderr, flush=True)
                results["registration"] = _registration(seq, None)
    results["loadavg_after"] = os.getloadavg()[0]
    reg = results["registration"]["median_ms"]
    for entry in results["storages"].values():
        entry["ratio_to_registration"] = entry["median_ms"] / reg
    return results


def markdown(results: dict) -> str:
    reg = results["registration"]
    lines = [
        f"`{results['sequence']}` ({results['lidar']['rows']} x {results['lidar']['columns']}, "
        f"~{results['points_per_scan']:,} valid points/scan), {results['scans']} scans, {results['threads']} thread(s), "
        f"load {results['loadavg_before']:.1f} -> {results['loadavg_after']:.1f}.",
        "",
        "| storage | bag MiB | read + decode median ms/scan | p95 | scans/s | read / deserialise / decode / assemble, median ms "
        "| x lo_core registration |",
        "|---|---:|---:|---:|---:|---|---:|",
    ]
    for storage, e in results["storages"].items():
        s = e["stages_median_ms"]
        lines.append(
            f"| {storage} | {e['bag_mib']:.0f} | {e['median_ms']:.1f} | {e['p95_ms']:.1f} | {e['scans_per_s']:.0f} "
            f"| {s['read']:.1f} / {s['deserialise']:.1f} / {s['decode']:.1f} / {s['assemble']:.1f} "
            f"| **{e['ratio_to_registration']:.2f}x** |")
    lines += ["", f"lo_core registration on the same scans (default configuration, processing only): median "
              f"{reg['median_ms']:.1f} ms/scan, p95 {reg['p95_ms']:.1f} ms, {reg['scans_per_s']:.1f} scans/s, "
              f"{reg['failed_scans']} failed."]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Scans/s decoding PointCloud2 bags, vs lo_core registration time.")
    parser.add_argument("--sequence", default=DEFAULT_SEQUENCE, help=f"catalogue name (default {DEFAULT_SEQUENCE})")
    parser.add_argument("--scans", type=int, default=100, help="timed scans (default 100)")
    parser.add_argument("--storages", default="sqlite3,mcap,ros1", help="comma-separated (default sqlite3,mcap,ros1)")
    parser.add_argument("--threads", type=int, default=1, help="numba/BLAS threads (default 1)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the raw results as JSON")
    args = parser.parse_args(argv)
    args.storages = [s.strip() for s in args.storages.split(",") if s.strip()]
    for variable in THREAD_VARIABLES:  # before numba is imported
        os.environ[variable] = str(args.threads)
    results = run_benchmark(args)
    print(markdown(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
