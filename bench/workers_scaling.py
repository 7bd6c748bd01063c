#!/usr/bin/env python
"""Claim: 2 workers finish a grid at least 1.8x faster than 1 worker (on this 2-core machine).

The grid: ``--runs`` lo_core runs (default 8: ``registration.epsilon`` over 8 values with the pseudo
point-to-plane residual) of ``--scans`` scans (default 40) on one synthetic_short sequence: runs of about
equal cost, so the comparison measures parallelism, not how unequal tasks happen to be packed.

Every worker process gets ``NUMBA_NUM_THREADS=1`` and ``LOBENCH_THREADS=1`` (and one BLAS thread), so one
worker uses one core and two workers can use both.

Caches, so neither compilation nor rendering is timed:

* first a throw-away ``lobench run`` of a 1-run spec on the same sequence and scans, into a fresh
  ``LOBENCH_CACHE_DIR`` shared by every later process: it compiles (or loads) the numba kernels and fills
  the disk caches (rendered scans, the IMU graph of the sequence);
* Celery: per configuration a fresh PostgreSQL database (and Redis db 13 flushed), ``lobench serve``, the
  worker processes, then a throw-away 2-run experiment (so every worker process has opened the sequence and
  run the pipeline once), then the measured grid: wall time from the POST to the last run done (polled in
  the database every 0.1 s);
* ``lobench run SPEC --workers N`` (local processes, SQLite, a fresh database per N): a throw-away 2-run
  pass first (every invocation starts new processes, so only the disk caches carry over), then the measured
  pass, timed as the whole command
  (what a user waits for: start-up, migrations, the parent's numba warm-up, spawning) and as the span from
  the first run's start to the last run's end (from the database).

    python bench/workers_scaling.py             # ~4 min on 2 cores
    python bench/workers_scaling.py --runs 6 --scans 60
    python bench/workers_scaling.py --two-as concurrency   # 'lobench worker -c 2' instead of 2 processes

Exits 1 if the Celery ratio (1-worker wall / 2-worker wall) is below 1.8.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _service as svc

CLAIM_RATIO = 1.8
SEQUENCE = "synthetic_short/campus_handheld_os1_64"
EPSILONS = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 0.15, 0.25, 0.4, 0.6]
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "LOBENCH_THREADS": "1", "OMP_NUM_THREADS": "1",
              "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def grid_spec(name: str, runs: int, scans: int, max_iterations: int = 20) -> dict:
    """``runs`` grid points; ``max_iterations`` tells throw-away runs from measured ones (other keys)."""
    return {"name": name, "sequences": [SEQUENCE], "pipeline": "lo_core",
            "base": {"registration": {"planar_residual": "pseudo_point_to_plane",
                                      "max_iterations": max_iterations}},
            "grid": {"registration.epsilon": EPSILONS[:runs]}, "metrics": ["rte_trans_m@2s"], "scans": scans}


def run_stats(database_url: str, experiment_id: int) -> dict:
    """States, per-run compute seconds, the start-to-end span and how many worker processes took part."""
    from sqlalchemy import select

    from service.core.db import session_factory
    from service.models import ExperimentRun, Run

    with session_factory(database_url)() as session:
        runs = session.execute(select(Run).join(ExperimentRun, ExperimentRun.run_id == Run.id)
                               .where(ExperimentRun.experiment_id == experiment_id)).scalars().all()
        states = sorted({r.state.value for r in runs})
        seconds = [r.seconds for r in runs if r.seconds is not None]
        span = (max(r.finished_at for r in runs) - min(r.started_at for r in runs)).total_seconds()
        return {"states": states, "runs": len(runs), "run_s_mean": statistics.mean(seconds),
                "run_s_max": max(seconds), "run_s_min": min(seconds), "span_s": span,
                "workers": len({r.worker for r in runs})}


def wait_done(database_url: str, experiment_id: int, timeout_s: float, broker_url: str | None = None,
              poll_s: float = 0.1, stall_s: float = 20.0) -> None:
    from service import crud
    from service.core.db import session_factory

    deadline = time.monotonic() + timeout_s
    idle_since = None
    with session_factory(database_url)() as session:
        while True:
            counts = crud.progress_counts(session, experiment_id)
            session.rollback()  # a fresh snapshot next time
            # queued runs, none running and no message left: nothing will ever run them (no reconciler here)
            idle = broker_url and counts["queued"] and not counts["running"] and not svc.queue_length(broker_url)
            idle_since = (idle_since or time.monotonic()) if idle else None
            if idle_since and time.monotonic() - idle_since > stall_s:
                raise RuntimeError(f"experiment {experiment_id}: {counts['queued']} runs queued with no broker message "
                                   f"for {stall_s:.0f} s: did another process flush or consume {broker_url}?")
            finished = counts["done"] + counts["failed"] + counts["cancelled"]
            if finished == counts["total"]:
                if counts["done"] != counts["total"]:
                    raise RuntimeError(f"experiment {experiment_id}: {counts}")
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"experiment {experiment_id} not done after {timeout_s:.0f} s: {counts}")
            time.sleep(poll_s)


def celery_pass(workers: int, two_as: str, args, cache_dir: Path, tmp: Path) -> dict:
    import httpx

    label = f"celery-{workers}"
    with svc.redis_db() as broker_url, svc.postgres_database() as database_url:
        env = svc.service_env(database_url, broker_url, LOBENCH_CACHE_DIR=str(cache_dir), **ONE_THREAD)
        with svc.api_server(env, tmp / f"{label}-serve.log") as url, httpx.Client(timeout=60) as client:
            token = svc.token_for(database_url)
            if workers == 1 or two_as == "concurrency":
                commands = [["lobench", "worker", "-c", str(workers), "--loglevel", "WARNING"]]
            else:
                commands = [["lobench", "worker", "-c", "1", "--loglevel", "WARNING"] for _ in range(workers)]
            with contextlib.ExitStack() as stack:
                logs = [stack.enter_context(open(tmp / f"{label}-worker{i}.log", "wb")) for i in range(len(commands))]
                processes = [subprocess.Popen(c, env=env, cwd=svc.REPO, stdout=f, stderr=subprocess.STDOUT)
                             for c, f in zip(commands, logs)]
                for process in processes:
                    stack.callback(svc.stop, process, 60)
                start = time.perf_counter()
                _, warm = svc.submit_spec(client, url, token, grid_spec(f"{label}-warm", 2, args.scans, 19))
                wait_done(database_url, warm["id"], args.timeout, broker_url)
                svc.log(f"{label}: workers up and warm after {time.perf_counter() - start:.1f} s "
                        f"(load {svc.load_average()})")
                load_before = svc.load_average()
                cpu, busy = sum(svc.process_tree_cpu_s(p.pid) for p in processes), svc.machine_busy_s()
                start = time.perf_counter()
                _, answer = svc.submit_spec(client, url, token, grid_spec(f"{label}-grid", args.runs, args.scans))
                wait_done(database_url, answer["id"], args.timeout, broker_url)
                wall = time.perf_counter() - start
                cpu = sum(svc.process_tree_cpu_s(p.pid) for p in processes) - cpu
                busy = svc.machine_busy_s() - busy
                stats = run_stats(database_url, answer["id"])
        svc.dispose_engine(database_url)
    svc.log(f"{label}: {wall:.1f} s wall, {stats}")
    return {"wall_s": wall, "load_before": load_before, "load_after": svc.load_average(),
            "worker_cores": cpu / wall, "other_cores": (busy - cpu) / wall, **stats}


def local_pass(workers: int, args, cache_dir: Path, tmp: Path) -> dict:
    from service.models import Experiment

    directory = tmp / f"local-{workers}"
    directory.mkdir()
    database_url = f"sqlite:///{directory / 'lobench.db'}"
    env = dict(os.environ, LOBENCH_CACHE_DIR=str(cache_dir), **ONE_THREAD)
    env.pop("LOBENCH_DATABASE_URL", None)

    def lobench_run(spec: dict, name: str) -> float:
        path = directory / f"{name}.json"
        path.write_text(json.dumps(spec))
        start, cpu, busy = time.perf_counter(), _children_cpu_s(), svc.machine_busy_s()
        with open(directory / f"{name}.log", "wb") as log_file:
            done = subprocess.run(["lobench", "run", str(path), "--workers", str(workers), "--database", database_url,
                                   "--quiet"], check=False, env=env, cwd=svc.REPO, stdout=log_file, stderr=subprocess.STDOUT,
                                  timeout=args.timeout)
        if done.returncode != 0:
            raise RuntimeError(f"lobench run --workers {workers} exited {done.returncode}; see {directory / name}.log")
        return time.perf_counter() - start, _children_cpu_s() - cpu, svc.machine_busy_s() - busy

    lobench_run(grid_spec(f"local-{workers}-warm", 2, args.scans, 19), "warm")
    load_before = svc.load_average()
    wall, cpu, busy = lobench_run(grid_spec(f"local-{workers}-grid", args.runs, args.scans), "grid")
    from sqlalchemy import select

    from service.core.db import session_factory

    with session_factory(database_url)() as session:
        experiment_id = session.scalar(select(Experiment.id).where(Experiment.name == f"local-{workers}-grid"))
    stats = run_stats(database_url, experiment_id)
    svc.dispose_engine(database_url)
    svc.log(f"local --workers {workers}: {wall:.1f} s command, {stats}")
    return {"wall_s": wall, "load_before": load_before, "load_after": svc.load_average(),
            "worker_cores": cpu / wall, "other_cores": (busy - cpu) / wall, **stats}


def _children_cpu_s() -> float:
    """CPU seconds of this process's waited-for descendants: a finished ``lobench run`` and its pool."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=8, choices=range(2, len(EPSILONS) + 1), metavar="2..12")
    parser.add_argument("--scans", type=int, default=40)
    parser.add_argument("--two-as", choices=("processes", "concurrency"), default="processes",
                        help="two 'lobench worker -c 1' processes, or one 'lobench worker -c 2'")
    parser.add_argument("--no-local", action="store_true", help="skip the 'lobench run --workers N' comparison")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds any one pass may take")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="lobench-bench-") as tmp_name:
        tmp = Path(tmp_name)
        cache_dir = tmp / "cache"
        svc.log(f"warming caches in {cache_dir} (load {svc.load_average()})")
        start = time.perf_counter()
        warm = tmp / "warm"
        warm.mkdir()
        (warm / "spec.json").write_text(json.dumps(grid_spec("cache-warm", 1, args.scans, 18)))
        subprocess.run(["lobench", "run", str(warm / "spec.json"), "--database", f"sqlite:///{warm / 'db.sqlite'}",
                        "--quiet"], env=dict(os.environ, LOBENCH_CACHE_DIR=str(cache_dir), **ONE_THREAD),
                       cwd=svc.REPO, check=True, stdout=subprocess.DEVNULL, timeout=args.timeout)
        svc.log(f"caches warm after {time.perf_counter() - start:.1f} s")
        results = {}
        for workers in (1, 2):
            results[f"celery {workers}"] = celery_pass(workers, args.two_as, args, cache_dir, tmp)
        if not args.no_local:
            for workers in (1, 2):
                results[f"local {workers}"] = local_pass(workers, args, cache_dir, tmp)

    two = "two `lobench worker -c 1`" if args.two_as == "processes" else "`lobench worker -c 2`"
    labels = {"celery 1": "Celery: one `lobench worker -c 1`", "celery 2": f"Celery: {two}",
              "local 1": "`lobench run --workers 1` (SQLite)", "local 2": "`lobench run --workers 2` (SQLite)"}
    rows = [[labels[k], r["runs"], r["workers"], f"{r['wall_s']:.1f}", f"{r['span_s']:.1f}",
             f"{r['run_s_mean']:.2f} ({r['run_s_min']:.2f}-{r['run_s_max']:.2f})", f"{r['worker_cores']:.2f}",
             f"{r['worker_cores'] * r['wall_s'] / r['runs']:.2f}", f"{r['other_cores']:.2f}", f"{r['load_before']} -> {r['load_after']}"]
            for k, r in results.items()]
    print(f"\n{args.runs} runs x {args.scans} scans of {SEQUENCE}, lo_core, NUMBA_NUM_THREADS=1 and LOBENCH_THREADS=1 "
          f"per worker ({os.cpu_count()} cores)\n")
    print(svc.table(["setup", "runs", "worker processes used", "wall s", "first start -> last end s",
                     "s per run: mean (min-max)", "cores used by the workers", "worker CPU s per run", "cores used by everything else",
                     "load average before -> after"], rows))
    print("\n(cores used = CPU seconds / wall seconds over the measured pass; 'everything else' is the rest of the "
          "machine's busy time: API server, PostgreSQL, this script, and other jobs sharing the machine)")
    celery_ratio = results["celery 1"]["wall_s"] / results["celery 2"]["wall_s"]
    print(f"\nCelery, submission to all done: 1 worker / 2 workers = {celery_ratio:.2f}x")
    if not args.no_local:
        print(f"lobench run, whole command: --workers 1 / --workers 2 = "
              f"{results['local 1']['wall_s'] / results['local 2']['wall_s']:.2f}x; first start to last end: "
              f"{results['local 1']['span_s'] / results['local 2']['span_s']:.2f}x")
    return svc.verdict(f"2 workers finish a grid at least {CLAIM_RATIO}x faster than 1 worker",
                       celery_ratio >= CLAIM_RATIO, f"{celery_ratio:.2f}x with Celery")


if __name__ == "__main__":
    sys.exit(main())
