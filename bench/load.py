#!/usr/bin/env python
"""Claim: the leaderboard and an experiment's status hold up under concurrent clients while a Celery worker
computes a grid, with no errors.

A throw-away PostgreSQL database, Redis db 13, ``lobench serve`` (one uvicorn process, as shipped) and one
``lobench worker -c 1`` (one numba thread). A first small experiment (2 runs) warms the worker and gives the
leaderboard content. Then, twice, ``--clients`` concurrent keep-alive clients (asyncio + httpx, one
connection each, loopback only) alternate ``GET /api/v1/leaderboard?metric=rte_trans_m@2s`` and
``GET /api/v1/experiments/{id}`` for ``--seconds`` (and at most ``--max-requests``):

* *idle*: the worker has nothing to do (the baseline);
* *workers running*: the worker computes a 12-run grid sized to outlast the phase (the phase starts once
  a grid run is running); every completion bumps the results version, so leaderboard answers are
  recomputed, not served from the cache.

Reported per phase and endpoint: requests, requests/s, p50/p95/p99 latency, errors (anything but a 200, or
no answer), grid runs finished and scans computed during the phase, and the load average. The load generator runs on the same
2 cores as the server, the worker and PostgreSQL: its own CPU share is printed too.

    python bench/load.py                       # ~2 min on 2 cores
    python bench/load.py --clients 16 --seconds 30

Exits 1 on any error, or if the worker computed no scan during the second phase (then it was not loaded).
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import math
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

METRIC = "rte_trans_m@2s"


@dataclass
class LoadResult:
    seconds: float
    latencies_ms: dict[str, list[float]] = field(default_factory=dict)
    errors: dict[str, int] = field(default_factory=dict)
    error_samples: list[str] = field(default_factory=list)
    cpu_s: float = 0.0

    @property
    def requests(self) -> int:
        return sum(len(v) for v in self.latencies_ms.values()) + sum(self.errors.values())

    @property
    def total_errors(self) -> int:
        return sum(self.errors.values())

    def rows(self, phase: str) -> list[list]:
        out = []
        for label in self.latencies_ms:
            ms = np.asarray(self.latencies_ms[label])
            p50, p95, p99 = np.percentile(ms, [50, 95, 99]) if len(ms) else (math.nan,) * 3
            out.append([phase, label, len(ms) + self.errors[label], f"{(len(ms) + self.errors[label]) / self.seconds:.1f}",
                        f"{p50:.1f}", f"{p95:.1f}", f"{p99:.1f}", self.errors[label]])
        return out


def require_loopback(base_url: str) -> None:
    host = urlsplit(base_url).hostname or ""
    if host != "localhost":
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise SystemExit(f"{base_url}: this load test only targets loopback addresses")


async def _hammer(base_url: str, paths: dict[str, str], clients: int, seconds: float, max_requests: int,
                  headers: dict[str, str], transport) -> LoadResult:
    import httpx

    result = LoadResult(seconds=seconds, latencies_ms={k: [] for k in paths}, errors=dict.fromkeys(paths, 0))
    labels = list(paths)
    sent = 0
    deadline = time.perf_counter() + seconds

    async def client(offset: int) -> None:
        nonlocal sent
        async with httpx.AsyncClient(base_url=base_url, headers=headers, timeout=30, transport=transport,
                                     limits=httpx.Limits(max_connections=1)) as http:
            i = offset
            while time.perf_counter() < deadline and sent < max_requests:
                sent += 1
                label = labels[i % len(labels)]
                i += 1
                start = time.perf_counter()
                try:
                    response = await http.get(paths[label])
                except httpx.HTTPError as e:
                    result.errors[label] += 1
                    result.error_samples.append(f"{label}: {type(e).__name__}: {e}")
                    continue
                if response.status_code == 200:
                    result.latencies_ms[label].append((time.perf_counter() - start) * 1e3)
                else:
                    result.errors[label] += 1
                    result.error_samples.append(f"{label}: {response.status_code} {response.text[:200]}")

    cpu, start = time.process_time(), time.perf_counter()
    await asyncio.gather(*(client(k) for k in range(clients)))
    result.seconds, result.cpu_s = time.perf_counter() - start, time.process_time() - cpu
    return result


def run_load(base_url: str, paths: dict[str, str], clients: int, seconds: float, max_requests: int = 100_000,
             headers: dict[str, str] | None = None, transport=None) -> LoadResult:
    """``clients`` concurrent clients, each cycling through ``paths`` (label -> path) on one keep-alive
    connection, for ``seconds`` or ``max_requests`` requests in all, whichever comes first. Over the network
    only to loopback; ``transport`` (e.g. ``httpx.ASGITransport(app)``) keeps it in-process."""
    if transport is None:
        require_loopback(base_url)
    return asyncio.run(_hammer(base_url, paths, clients, seconds, max_requests, headers or {}, transport))


def grid_progress(database_url: str, experiment_id: int) -> tuple[int, int, int]:
    """(runs done, runs running, scans computed so far: the heartbeats' count for running runs)."""
    from sqlalchemy import func, select

    from service.core.db import session_factory
    from service.models import ExperimentRun, Run, RunState

    with session_factory(database_url)() as session:
        runs = (select(Run.state, Run.scans_done).join(ExperimentRun, ExperimentRun.run_id == Run.id)
                .where(ExperimentRun.experiment_id == experiment_id).subquery())
        done, running, scans = session.execute(select(
            func.count().filter(runs.c.state == RunState.done), func.count().filter(runs.c.state == RunState.running),
            func.coalesce(func.sum(runs.c.scans_done), 0))).one()
    return done, running, scans


def main(argv=None) -> int:
    import tempfile

    import httpx

    # here, not at import: tests import run_load without the benchmarks' modules on their path
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import _service as svc
    from workers_scaling import EPSILONS, ONE_THREAD, grid_spec, run_stats, wait_done

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=20.0, help="per phase")
    parser.add_argument("--max-requests", type=int, default=50_000, help="per phase")
    parser.add_argument("--timeout", type=float, default=600.0, help="for the warm-up experiment")
    args = parser.parse_args(argv)

    rows, results, computed = [], {}, {}
    with tempfile.TemporaryDirectory() as tmp, svc.redis_db() as broker_url, \
            svc.postgres_database("lobench_load") as database_url:
        tmp = Path(tmp)
        env = svc.service_env(database_url, broker_url, LOBENCH_CACHE_DIR=str(tmp / "cache"), **ONE_THREAD)
        with svc.api_server(env, tmp / "serve.log") as url, httpx.Client(timeout=60) as client, \
                open(tmp / "worker.log", "wb") as worker_log:
            token = svc.token_for(database_url)
            worker = subprocess.Popen(["lobench", "worker", "-c", "1", "--loglevel", "WARNING"], env=env, cwd=svc.REPO,
                                      stdout=worker_log, stderr=subprocess.STDOUT)
            try:
                _, warm = svc.submit_spec(client, url, token, grid_spec("load-warm", 2, 40, 19))
                wait_done(database_url, warm["id"], args.timeout, broker_url)
                run_s = run_stats(database_url, warm["id"])["run_s_mean"]
                svc.log(f"worker warm: {run_s:.1f} s per 40-scan run (load {svc.load_average()})")
                paths = {"leaderboard": f"/api/v1/leaderboard?metric={METRIC}",
                         "experiment status": f"/api/v1/experiments/{warm['id']}"}

                load = {"idle": svc.load_average()}
                results["idle"] = run_load(url, paths, args.clients, args.seconds, args.max_requests)
                load["idle"] += f" -> {svc.load_average()}"

                # 12 runs lasting ~2x the phase (runs slow down under the load), within the sequence's 150 scans
                scans = min(150, max(40, math.ceil(40 * 2 * args.seconds / (len(EPSILONS) * run_s))))
                _, grid = svc.submit_spec(client, url, token, grid_spec("load-grid", len(EPSILONS), scans))
                paths["experiment status"] = f"/api/v1/experiments/{grid['id']}"
                started = time.monotonic()
                while grid_progress(database_url, grid["id"])[1] == 0 and time.monotonic() - started < 60:
                    time.sleep(0.2)  # the loaded phase starts with the worker computing
                before, load["workers running"] = grid_progress(database_url, grid["id"]), svc.load_average()
                results["workers running"] = run_load(url, paths, args.clients, args.seconds, args.max_requests)
                load["workers running"] += f" -> {svc.load_average()}"
                after = grid_progress(database_url, grid["id"])
                computed["workers running"] = (after[0] - before[0], after[2] - before[2])
                computed["idle"] = (0, 0)
                total = len(EPSILONS)
            finally:
                svc.stop(worker, 60)
                worker_log.flush()
                worker_tail = (tmp / "worker.log").read_text()[-3000:]
        svc.dispose_engine(database_url)

    for phase, result in results.items():
        rows += result.rows(phase)
    print(f"\n{args.clients} clients, {args.seconds:.0f} s per phase (at most {args.max_requests} requests), "
          f"loopback, one uvicorn process, one Celery worker (-c 1, 1 numba thread); grid {total} runs x {scans} scans\n")
    print(svc.table(["phase", "endpoint", "requests", "req/s", "p50 ms", "p95 ms", "p99 ms", "errors"], rows))
    print()
    print(svc.table(["phase", "requests/s (all)", "errors", "grid runs finished meanwhile", "grid scans computed meanwhile",
                     "load generator CPU share", "load average before -> after"],
                    [[phase, f"{r.requests / r.seconds:.1f}", r.total_errors, *computed[phase],
                      f"{r.cpu_s / r.seconds:.2f} cores", load[phase]] for phase, r in results.items()]))
    print("(scans computed: the runs' heartbeat counts, every 5 s, so a lower bound)")
    errors = sum(r.total_errors for r in results.values())
    for phase, result in results.items():
        for sample in result.error_samples[:5]:
            print(f"{phase}: {sample}")
    scans_meanwhile = computed["workers running"][1]
    ok = errors == 0 and scans_meanwhile > 0
    if not scans_meanwhile:
        print(f"the worker computed nothing during the loaded phase; its log ends:\n{worker_tail}")
    return svc.verdict("no errors under load while a worker runs", ok,
                       f"{errors} errors; {scans_meanwhile} grid scans computed during the loaded phase")


if __name__ == "__main__":
    sys.exit(main())
