#!/usr/bin/env python
"""Registration benchmark: lo_core vs kiss-icp, per scan, at 1 and 2 threads.

One invocation renders the sequence once into a temporary lo-bench folder
(simulation is not timed), then runs every (pipeline, threads) combination in
its own subprocess of this script (hidden ``--worker`` mode), one after the
other, so that thread limits really apply:

* lo_core: ``NUMBA_NUM_THREADS=N`` (and the BLAS thread variables) are set in
  the child's environment before numba is imported;
* kiss-icp: ``KissIcpPipeline(threads=N)``; its TBB thread count is fixed by
  the first instance in a process, hence one process per combination.

Each worker first warms up on a throw-away pipeline instance (JIT loading,
allocator), then times every scan of a fresh instance: processing only,
loading excluded (``lo_core.odometry.estimate_trajectory``). Cold vs cached start is
measured in fresh subprocesses with an empty, then populated,
``NUMBA_CACHE_DIR``.

    python bench/registration.py                  # 120 scans, ~10 min on 2 cores
    python bench/registration.py --quick          # 30 scans, smoke run
    python bench/registration.py --json out.json  # also write the raw results
"""

import time

_PROCESS_START = time.perf_counter()  # before any heavy import: the cold-start clock

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from datetime import datetime, timezone  # noqa: E402
from pathlib import Path  # noqa: E402

DEFAULT_SEQUENCE = "synthetic_short/campus_atv_os1_128"
BEST_OVERRIDES = {
    "dewarp.method": "imu",
    "registration.planar_residual": "plane_to_plane",
    "features.types": ["planar"],
}
#: the best config without ground-truth oracles: constant-velocity initialization from the previous
#: estimate, IMU dewarping started from the estimated pose (the IMU graph's velocity/bias stay offline)
BEST_NO_ORACLE_OVERRIDES = {
    **BEST_OVERRIDES,
    "initialization.method": "constant_velocity",
    "initialization.velocity_source": "estimate",
    "dewarp.velocity_source": "estimate",
}
#: pipeline label -> (kind, parameters)
PIPELINES = {
    "lo_core base": ("lo_core", {}),
    "lo_core best": ("lo_core", BEST_OVERRIDES),
    "lo_core best, CV init": ("lo_core", BEST_NO_ORACLE_OVERRIDES),
    "kiss-icp deskew off": ("kiss_icp", {"deskew": False}),
    "kiss-icp deskew on": ("kiss_icp", {"deskew": True}),
}
#: lo_core label -> the kiss-icp label it is compared with
PAIRS = {"lo_core base": "kiss-icp deskew off", "lo_core best": "kiss-icp deskew on",
         "lo_core best, CV init": "kiss-icp deskew on"}
WARMUP_SCANS = 3
THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


# ------------------------------------------------------------------ workers (child processes)


def _make_pipeline(kind: str, params: dict, sequence, threads: int):
    if kind == "lo_core":
        from lo_core.config import PipelineConfig
        from lo_core.pipeline import LidarOdometry

        return LidarOdometry(PipelineConfig.from_overrides(overrides=params), sequence)
    from lo_core.kiss_icp_baseline import KissIcpConfig, KissIcpPipeline

    return KissIcpPipeline(sequence.lidar, KissIcpConfig(deskew=params["deskew"]), threads=threads)


def _accuracy(run, sequence) -> dict:
    """RTE over 10 s (m, % of the windows' ground-truth path, deg) and ATE."""
    import numpy as np

    from lo_core.metrics import evaluate, match_by_stamp, window_pairs
    from lo_core.types import Trajectory

    gt = sequence.ground_truth()
    out = {"rte_trans_m": float("nan"), "rte_trans_pct": float("nan"), "rte_rot_deg": float("nan"),
           "ate_trans_m": float("nan"), "rte_windows": 0, "mean_window_path_m": float("nan")}
    try:
        metrics = evaluate(run.trajectory, gt, window="10s")
    except ValueError as e:
        out["error"] = str(e)
        return out
    out.update({k: metrics[k] for k in ("rte_trans_m", "rte_rot_deg", "ate_trans_m", "ate_rot_deg", "rte_windows")})
    matches = match_by_stamp(run.trajectory, gt)
    matched_gt = Trajectory(gt.stamps_ns[matches.ground_truth_index], gt.poses[matches.ground_truth_index])
    start, end = window_pairs(matched_gt, "10s")
    if len(start):
        path = matched_gt.path_length()
        mean_path = float(np.mean(path[end] - path[start]))
        out["mean_window_path_m"] = mean_path
        out["rte_trans_pct"] = 100.0 * metrics["rte_trans_m"] / mean_path if mean_path > 0 else float("nan")
    return out


def _instrument_kiss(pipeline) -> dict[str, list[float]]:
    """Per-scan seconds of kiss-icp's steps (deskew, voxelize, icp, map update), by wrapping its objects."""
    kiss = pipeline._kiss
    stages: dict[str, list[float]] = {"deskew": [], "voxelize": [], "icp": [], "map_update": []}

    def timed(name, fn):
        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            stages[name].append(time.perf_counter() - t)
            return out
        return wrapper

    kiss.preprocessor.preprocess = timed("deskew", kiss.preprocessor.preprocess)
    kiss.voxelize = timed("voxelize", kiss.voxelize)
    kiss.registration.align_points_to_map = timed("icp", kiss.registration.align_points_to_map)
    kiss.local_map.update = timed("map_update", kiss.local_map.update)
    return stages


def probe_icp_iterations(kiss, threads: int) -> tuple[list[float], list[float]]:
    """Wrap a KissICP's ICP so that each call first runs a 1-iteration ICP from the same guess on
    the same map; returns the lists it fills with each call's seconds (real ICP, one iteration)."""
    from kiss_icp.registration import Registration

    cfg = kiss.config.registration
    one = Registration(max_num_iterations=1, convergence_criterion=cfg.convergence_criterion, max_num_threads=threads)
    real = kiss.registration.align_points_to_map
    full_s, one_s = [], []

    def probed(**kw):
        t = time.perf_counter()
        one.align_points_to_map(**kw)
        one_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        out = real(**kw)
        full_s.append(time.perf_counter() - t)
        return out

    kiss.registration.align_points_to_map = probed
    return full_s, one_s


def _kiss_probe(sequence, params, threads, scans) -> dict:
    """Why kiss-icp is slow here: ICP seconds per scan vs one capped at a single iteration
    (same map, same guess), giving an iteration estimate; and ICP of the points just registered, again,
    from the pose just estimated, against the map they were just added to."""
    import numpy as np

    pipeline = _make_pipeline("kiss_icp", params, sequence, threads)
    kiss = pipeline._kiss
    cfg = kiss.config.registration
    real = kiss.registration.align_points_to_map
    full_s, one_s = probe_icp_iterations(kiss, threads)
    repeat_s = []
    registered = {}
    voxelize = kiss.voxelize

    def capture(frame):
        registered["source"], downsampled = voxelize(frame)
        return registered["source"], downsampled

    kiss.voxelize = capture

    for k, scan in enumerate(sequence.scans(scans)):
        pipeline.process(scan)
        if k >= 1 and k % 10 == 0:  # the same scan again, right after it was registered
            t = time.perf_counter()
            real(points=registered["source"], voxel_map=kiss.local_map, initial_guess=kiss.last_pose,
                 max_correspondance_distance=3 * kiss.adaptive_threshold.get_threshold(),
                 kernel=kiss.adaptive_threshold.get_threshold())
            repeat_s.append(time.perf_counter() - t)
    full, single = np.array(full_s[1:]), np.array(one_s[1:])
    return {
        "max_num_iterations": cfg.max_num_iterations, "convergence_criterion": cfg.convergence_criterion,
        "icp_median_ms": 1000.0 * float(np.median(full)), "one_iteration_median_ms": 1000.0 * float(np.median(single)),
        "iterations_estimate_median": float(np.median(full / single)),
        "iterations_estimate_p95": float(np.percentile(full / single, 95)),
        "repeat_scan_icp_median_ms": 1000.0 * float(np.median(repeat_s)) if repeat_s else None,
    }


def worker_timed(spec: dict) -> dict:
    import numpy as np

    from lo_core.odometry import estimate_trajectory
    from lo_core.sources.lobench_folder import FolderSequence

    sequence = FolderSequence(Path(spec["folder"]))
    kind, params, threads = spec["kind"], spec["params"], spec["threads"]
    # Warm-up on a throw-away instance: JIT loading from the numba cache, first allocations.
    warm = _make_pipeline(kind, params, sequence, threads)
    for scan in sequence.scans(WARMUP_SCANS):
        warm.process(scan)
    del warm
    pipeline = _make_pipeline(kind, params, sequence, threads)
    kiss_stages = _instrument_kiss(pipeline) if kind == "kiss_icp" else None
    cpu_seconds: list[float] = []
    process = pipeline.process

    def process_with_cpu_time(scan):
        # CPU seconds of this process (all its threads): less sensitive than wall time to other load
        c = time.process_time()
        out = process(scan)
        cpu_seconds.append(time.process_time() - c)
        return out

    pipeline.process = process_with_cpu_time
    load_before = os.getloadavg()[0]
    run = estimate_trajectory(sequence, pipeline, limit=spec["scans"])
    result = {"timing": run.timing(), "failed_scans": run.failed_scans, "scans": len(run.reports),
              "params": pipeline.params(), "cpu_median_ms": 1000.0 * float(np.median(cpu_seconds)),
              "loadavg_1min": [load_before, os.getloadavg()[0]]}
    stages: dict[str, float] = {}
    for name in ("initialization", "dewarp", "features", "registration"):
        values = [r.stage_seconds[name] for r in run.reports if name in r.stage_seconds]
        if values:
            stages[name] = 1000.0 * float(np.median(values))
    if kiss_stages is not None:
        for name, values in kiss_stages.items():
            if values:
                stages[name] = 1000.0 * float(np.median(values))
    result["stage_median_ms"] = stages
    if kind == "kiss_icp" and spec.get("probe"):
        result["kiss_probe"] = _kiss_probe(sequence, params, threads, spec["scans"])
    iterations = [r.iterations for r in run.reports[1:] if r.iterations]
    result["median_iterations"] = float(np.median(iterations)) if iterations else None
    result["accuracy"] = _accuracy(run, sequence)
    result["numba_threads"] = int(os.environ.get("NUMBA_NUM_THREADS", "0") or 0)
    return result


def worker_start(spec: dict) -> dict:
    """Cold/cached start: import, construct, then the first scan and the first registration."""
    t = time.perf_counter()
    from lo_core.config import PipelineConfig
    from lo_core.pipeline import LidarOdometry
    from lo_core.sources.lobench_folder import FolderSequence

    imported = time.perf_counter()
    sequence = FolderSequence(Path(spec["folder"]))
    scans = list(sequence.scans(2))  # loading is not part of the start-up cost
    loaded = time.perf_counter()
    pipeline = LidarOdometry(PipelineConfig.from_overrides(overrides=spec["params"]), sequence)
    built = time.perf_counter()
    pipeline.process(scans[0])
    first = time.perf_counter()
    pipeline.process(scans[1])
    second = time.perf_counter()
    return {
        "interpreter_to_main_s": t - _PROCESS_START,
        "import_s": imported - t,
        "construct_s": built - loaded,
        "first_scan_s": first - built,
        "first_registration_s": second - first,
        # import + first scan processed (features); + the first registered scan
        "import_first_scan_s": (imported - _PROCESS_START) + (built - loaded) + (first - built),
        "import_first_registration_s": (imported - _PROCESS_START) + (second - loaded),
    }


# ------------------------------------------------------------------ orchestration (parent)


def _child_env(threads: int, numba_cache: Path, lobench_cache: Path) -> dict:
    env = dict(os.environ)
    for name in THREAD_VARIABLES:
        env[name] = str(threads)
    env["NUMBA_CACHE_DIR"] = str(numba_cache)
    env["LOBENCH_CACHE_DIR"] = str(lobench_cache)
    repo = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _run_child(mode: str, spec: dict, env: dict, workdir: Path, timeout: float) -> dict:
    spec_path = workdir / f"spec-{os.getpid()}-{time.monotonic_ns()}.json"
    out_path = spec_path.with_suffix(".out.json")
    spec_path.write_text(json.dumps(spec))
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--worker", mode, "--spec", str(spec_path), "--out", str(out_path)],
        env=env, capture_output=True, text=True, timeout=timeout,
    )
    wall = time.perf_counter() - started
    if proc.returncode != 0 or not out_path.exists():
        raise RuntimeError(f"worker {mode} {spec.get('label', '')} failed (rc {proc.returncode}):\n{proc.stderr[-4000:]}")
    result = json.loads(out_path.read_text())
    result["process_wall_s"] = wall
    spec_path.unlink()
    out_path.unlink()
    return result


def _source_stamp() -> float:
    """Latest modification time of lo_core's sources (an edit invalidates numba's cache)."""
    root = Path(__file__).resolve().parents[1] / "lo_core"
    return max((f.stat().st_mtime for f in root.rglob("*.py")), default=0.0)


def _machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    return {"nproc": os.cpu_count(), "cpu_model": model or platform.processor(), "python": platform.python_version(),
            "kiss_icp": version("kiss-icp"), "numba": version("numba"), "numpy": version("numpy"),
            "platform": platform.platform()}


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def run_benchmark(args) -> dict:
    from lo_core.catalogue import open_sequence
    from lo_core.imu_graph import imu_states_for
    from lo_core.sources.lobench_folder import FolderSequence, write_folder

    threads = sorted({int(t) for t in args.threads.split(",")})
    own_tmp = args.workdir is None
    workdir = Path(tempfile.mkdtemp(prefix="lobench-registration-")) if own_tmp else Path(args.workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    folder = workdir / "sequence"
    lobench_cache = workdir / "lobench-cache"
    numba_cache = workdir / "numba-cache"
    results: dict = {"command": " ".join([Path(sys.executable).name, *sys.argv]),
                     "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                     "machine": _machine(), "sequence": args.sequence, "scans": args.scans,
                     "warmup_scans": WARMUP_SCANS, "threads": threads, "runs": [], "start": {}}
    try:
        sequence = open_sequence(args.sequence)
        count = min(args.scans + WARMUP_SCANS, sequence.scan_count())
        if args.scans > sequence.scan_count():
            _log(f"{args.sequence} has only {sequence.scan_count()} scans")
        results["scans"] = min(args.scans, sequence.scan_count())
        if not (folder / "sequence.yaml").is_file() or FolderSequence(folder).scan_count() != count:
            _log(f"rendering {count} scans of {args.sequence} into {folder} (not timed)")
            t = time.perf_counter()
            write_folder(sequence, folder, limit=count, replace=True)
            results["render_seconds"] = time.perf_counter() - t
        else:
            _log(f"reusing rendered scans in {folder}")
        folder_seq = FolderSequence(folder)
        results["lidar"] = {"rows": folder_seq.lidar.rows, "columns": folder_seq.lidar.columns,
                            "points_per_scan": int(sum(len(s) for s in folder_seq.scans(5)) / min(5, count))}
        # The offline IMU graph (IMU dewarp of the best config) is solved once here, then cached for every child.
        os.environ["LOBENCH_CACHE_DIR"] = str(lobench_cache)
        t = time.perf_counter()
        imu_states_for(folder_seq)
        results["imu_graph_seconds"] = time.perf_counter() - t

        # Cold start then cached start, in fresh processes (1 thread), before the timed runs use the cache.
        if not args.skip_start:
            shutil.rmtree(numba_cache, ignore_errors=True)
            numba_cache.mkdir()
            for config_label in args.start_configs:
                params = PIPELINES[config_label][1]
                cold_cache = workdir / f"numba-cold-{config_label.replace(' ', '_')}"
                for attempt in range(3):
                    shutil.rmtree(cold_cache, ignore_errors=True)
                    cold_cache.mkdir()
                    stamp = _source_stamp()
                    entry = {}
                    for phase in ("cold", "cached"):
                        _log(f"start-up, {config_label}, {phase} numba cache")
                        entry[phase] = _run_child("start", {"folder": str(folder), "params": params},
                                                  _child_env(1, cold_cache, lobench_cache), workdir, args.timeout)
                    if _source_stamp() == stamp:
                        break
                    # an edited lo_core source invalidates numba's cache: the "cached" start recompiled
                    _log("  lo_core sources changed during the measurement: measuring again")
                    entry["sources_changed"] = True
                results["start"][config_label] = entry
            # the timed runs reuse a populated cache (all configurations compiled)
            for config_label in args.start_configs:
                src = workdir / f"numba-cold-{config_label.replace(' ', '_')}"
                shutil.copytree(src, numba_cache, dirs_exist_ok=True)

        results["source_stamp_before_runs"] = _source_stamp()
        for n in threads:
            for label in args.pipelines:
                kind, params = PIPELINES[label]
                _log(f"{label}, {n} thread(s), {results['scans']} scans")
                spec = {"label": label, "folder": str(folder), "kind": kind, "params": params,
                        "threads": n, "scans": results["scans"],
                        "probe": args.kiss_probe and kind == "kiss_icp" and n == threads[0]}
                r = _run_child("timed", spec, _child_env(n, numba_cache, lobench_cache), workdir, args.timeout)
                r.update({"pipeline": label, "kind": kind, "threads": n})
                results["runs"].append(r)
                t = r["timing"]
                a = r["accuracy"]
                _log(f"  median {t['scan_median_ms']:.1f} ms, p95 {t['scan_p95_ms']:.1f} ms, "
                     f"RTE {a['rte_trans_m']:.3f} m / {a['rte_rot_deg']:.3f} deg, process {r['process_wall_s']:.0f} s")
        results["ratios"] = _ratios(results["runs"])
        results["sources_changed_during_runs"] = _source_stamp() != results["source_stamp_before_runs"]
        if results["sources_changed_during_runs"]:
            _log("warning: lo_core sources changed during the timed runs; rows may time different code")
    finally:
        if own_tmp and not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
        elif own_tmp:
            _log(f"kept {workdir}")
    return results


def _ratios(runs: list[dict]) -> list[dict]:
    by_key = {(r["pipeline"], r["threads"]): r for r in runs}
    out = []
    for lo, kiss in PAIRS.items():
        for n in sorted({r["threads"] for r in runs}):
            if (lo, n) in by_key and (kiss, n) in by_key:
                a, b = by_key[(lo, n)], by_key[(kiss, n)]
                out.append({
                    "lo_core": lo, "kiss_icp": kiss, "threads": n,
                    "median_ratio": a["timing"]["scan_median_ms"] / b["timing"]["scan_median_ms"],
                    "p95_ratio": a["timing"]["scan_p95_ms"] / b["timing"]["scan_p95_ms"],
                    "cpu_ratio": a["cpu_median_ms"] / b["cpu_median_ms"],
                    "rte_trans_lo_m": a["accuracy"]["rte_trans_m"], "rte_trans_kiss_m": b["accuracy"]["rte_trans_m"],
                    "rte_rot_lo_deg": a["accuracy"]["rte_rot_deg"], "rte_rot_kiss_deg": b["accuracy"]["rte_rot_deg"],
                })
    return out


# ------------------------------------------------------------------ report


def _f(value, digits=1) -> str:
    if value is None or value != value:  # None or NaN
        return "–"
    return f"{value:.{digits}f}"


def markdown(results: dict) -> str:
    lines = [
        f"Sequence `{results['sequence']}` ({results.get('lidar', {}).get('rows', '?')} x "
        f"{results.get('lidar', {}).get('columns', '?')}, ~{results.get('lidar', {}).get('points_per_scan', '?')} points/scan), "
        f"{results['scans']} timed scans after {results['warmup_scans']} warm-up scans; "
        f"{results['machine']['nproc']} cores, {results['machine']['cpu_model']}; {results['date_utc']}.",
        "",
        "| pipeline | threads | median ms/scan | p95 ms/scan | CPU ms/scan | stage medians, ms | iters | RTE 10 s m "
        "| RTE 10 s % | RTE 10 s deg | failed | load |",
        "|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    order = {"lo_core": ("dewarp", "features", "registration"), "kiss_icp": ("deskew", "voxelize", "icp", "map_update")}
    for r in results["runs"]:
        t, a, s = r["timing"], r["accuracy"], r.get("stage_median_ms", {})
        stages = " / ".join(f"{name.replace('_', ' ')} {_f(s[name], 2 if s[name] < 10 else 1)}"
                            for name in order[r["kind"]] if name in s)
        lines.append(
            f"| {r['pipeline']} | {r['threads']} | {_f(t['scan_median_ms'])} | {_f(t['scan_p95_ms'])} "
            f"| {_f(r.get('cpu_median_ms'))} | {stages or '–'} | {_f(r.get('median_iterations'), 0)} "
            f"| {_f(a['rte_trans_m'], 3)} | {_f(a['rte_trans_pct'], 2)} | {_f(a['rte_rot_deg'], 3)} | {r['failed_scans']} "
            f"| {'/'.join(_f(x) for x in r.get('loadavg_1min', []))} |"
        )
    lines += ["", "Wall ms/scan is processing only (loading excluded); CPU ms/scan is the process's CPU time per scan "
              "(all threads); stages are per-scan medians (lo_core: dewarp / features / registration = correspondences "
              "+ solve; kiss-icp: deskew / voxelize / ICP / map update); iters is lo_core's median solver iterations; "
              "load is the 1-minute load average before/after the run (2 cores: above ~1 means other work competed)."]
    probes = [r for r in results["runs"] if r.get("kiss_probe")]
    if probes:
        lines += ["", "kiss-icp ICP probe (untimed extra pass; iterations estimated as ICP time / time of a "
                  "1-iteration ICP from the same guess on the same map):", ""]
        for r in probes:
            p = r["kiss_probe"]
            lines.append(
                f"- {r['pipeline']}, {r['threads']} thread(s): ICP median {p['icp_median_ms']:.1f} ms, one iteration "
                f"{p['one_iteration_median_ms']:.1f} ms, so ~{p['iterations_estimate_median']:.0f} iterations per scan "
                f"(p95 ~{p['iterations_estimate_p95']:.0f}; cap {p['max_num_iterations']}, convergence "
                f"{p['convergence_criterion']:g}); ICP of a scan against the map it was just added to, from its own pose: "
                f"{_f(p['repeat_scan_icp_median_ms'])} ms"
            )
    if results.get("sources_changed_during_runs"):
        lines += ["", "**Warning:** lo_core sources were edited during the timed runs; rows may time different code."]
    if results.get("ratios"):
        lines += ["", "Ratios (same run, same thread count; target: lo_core median <= 0.5 x kiss-icp median):", ""]
        for q in results["ratios"]:
            lines.append(
                f"- {q['threads']} thread(s): {q['lo_core']} / {q['kiss_icp']} = **{q['median_ratio']:.2f}x** median "
                f"({q['p95_ratio']:.2f}x p95, {q['cpu_ratio']:.2f}x CPU time); RTE 10 s {_f(q['rte_trans_lo_m'], 3)} m vs {_f(q['rte_trans_kiss_m'], 3)} m, "
                f"{_f(q['rte_rot_lo_deg'], 3)} deg vs {_f(q['rte_rot_kiss_deg'], 3)} deg"
            )
    if results.get("start"):
        lines += ["", "Start-up of lo_core in a fresh process (1 thread), empty vs populated `NUMBA_CACHE_DIR`:", "",
                  "| configuration | cache | import s | construct s | first scan s | import + first scan s "
                  "| first registration s | import + first registration s | process wall s |",
                  "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for label, entry in results["start"].items():
            for phase in ("cold", "cached"):
                s = entry[phase]
                lines.append(
                    f"| {label} | {phase} | {s['interpreter_to_main_s'] + s['import_s']:.2f} | {s['construct_s']:.2f} "
                    f"| {s['first_scan_s']:.2f} "
                    f"| **{s['import_first_scan_s']:.2f}** | {s['first_registration_s']:.2f} "
                    f"| {s['import_first_registration_s']:.2f} | {s['process_wall_s']:.2f} |"
                )
            if entry.get("sources_changed"):
                lines.append(f"| {label} | (lo_core sources were edited during this measurement) | | | | | | | |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Time lo_core (base and best configs) against kiss-icp (deskew off/on), scan by scan, "
                    "at 1 and 2 threads, each combination in its own process; plus lo_core cold/cached start.")
    parser.add_argument("--sequence", default=DEFAULT_SEQUENCE, help=f"catalogue name (default {DEFAULT_SEQUENCE})")
    parser.add_argument("--scans", type=int, default=120, help="timed scans per combination (default 120)")
    parser.add_argument("--quick", action="store_true", help="smoke run: 30 scans (RTE over 10 s needs > 100 scans)")
    parser.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the raw results as JSON")
    parser.add_argument("--pipelines", nargs="*", default=list(PIPELINES), choices=list(PIPELINES),
                        metavar="LABEL", help=f"pipelines to time (default all: {', '.join(map(repr, PIPELINES))})")
    parser.add_argument("--start-configs", nargs="*", default=["lo_core base", "lo_core best"],
                        choices=[k for k, v in PIPELINES.items() if v[0] == "lo_core"],
                        help="lo_core configurations whose cold/cached start is measured")
    parser.add_argument("--no-kiss-probe", dest="kiss_probe", action="store_false",
                        help="skip the kiss-icp iteration probe (an extra untimed pass at the lowest thread count)")
    parser.add_argument("--skip-start", action="store_true", help="skip the cold/cached start measurement")
    parser.add_argument("--workdir", type=Path, help="keep rendered scans and caches here (reused when re-run)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary work directory")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per child process (default 900)")
    parser.add_argument("--worker", choices=["timed", "start"], help=argparse.SUPPRESS)
    parser.add_argument("--spec", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        spec = json.loads(args.spec.read_text())
        result = worker_timed(spec) if args.worker == "timed" else worker_start(spec)
        args.out.write_text(json.dumps(result))
        return 0

    if args.quick:
        args.scans = 30
    results = run_benchmark(args)
    print(markdown(results))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
