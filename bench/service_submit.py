#!/usr/bin/env python
"""Claim: a 10,000-run spec is answered in under 0.5 s, a 100,000-run spec in under 2 s (issue 20).

Starts the real API (``lobench serve``) on a throw-away PostgreSQL database and Redis db 13, and the
scheduler (``lobench worker --queues lobench.control``, which stores an accepted spec's runs and publishes
a submission's runs), creates a token, then POSTs, in one run:

* a 1-run spec (the server's first request: imports, the sequence's digest; reported, not judged);
* a 100-run spec (10 x 10 grid): the baseline, to see the per-run cost;
* a ``--runs``-run spec (a 10^k grid over real configuration fields, one synthetic_short sequence),
  ``--repeats`` times with a different ``base`` each time so every repeat is all new runs;
* the same spec again: every run already known, nothing new to queue.

Specs above ``LOBENCH_STORE_INLINE_RUNS`` (2,000) are answered once every grid point is checked (202);
after each such answer it waits for the scheduler to store the runs (the experiment ``stored``). After
each answer it waits for the runs to be published (the broker's queue length reaching the expected count), checks that the experiment's runs are all ``queued`` in the database and that the broker
holds a message for every one of them. Finally, in-process on the same database, it splits a submission
of the same size into its parts (expand, store, enqueue), on that PostgreSQL database (runs stored by
COPY) and side by side on SQLite (the embedded default, runs stored by executemany).

    python bench/service_submit.py                  # 10,000 runs, ~1-2 min on 2 cores
    python bench/service_submit.py --runs 100000 --repeats 1
    python bench/service_submit.py --api-workers 2   # lobench serve --workers 2 on the one database

Exits 1 if the median answer misses the claim for its size, or a check fails.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import _service as svc

#: runs -> the answer's claimed bound (s)
CLAIMS_S = {10_000: 0.5, 100_000: 2.0}
SEQUENCE = "synthetic_short/forest_trail_atv_vlp16"
#: ten values each of four real configuration fields: 10^4 grid points
AXES = {
    "registration.epsilon": [round(0.1 * i, 1) for i in range(10)],
    "registration.robust_scale": [round(0.01 * (i + 1), 2) for i in range(10)],
    "registration.max_iterations": [5 * (i + 1) for i in range(10)],
    "features.max_planar": [10 * (i + 1) for i in range(10)],
    "features.max_edge": [2 * (i + 1) for i in range(10)],
}


def spec(name: str, axes: int, min_associations: int) -> dict:
    """A spec over the first ``axes`` axes (10^axes runs); ``min_associations`` makes its runs new."""
    return {"name": name, "sequences": [SEQUENCE], "pipeline": "lo_core",
            "base": {"registration": {"min_associations": min_associations}},
            "grid": dict(list(AXES.items())[:axes]), "metrics": ["rte_trans_m@10s"], "scans": 40}


def wait_for_queue(broker_url: str, expected: int, timeout_s: float = 300.0, settle_s: float = 0.0) -> float:
    """Seconds until the broker's queue holds ``expected`` messages (after ``settle_s``, it must still)."""
    start = time.perf_counter()
    while svc.queue_length(broker_url) < expected:
        if time.perf_counter() - start > timeout_s:
            raise RuntimeError(f"queue has {svc.queue_length(broker_url)} of {expected} messages after {timeout_s} s")
        time.sleep(0.02)
    elapsed = time.perf_counter() - start
    if settle_s:
        time.sleep(settle_s)
    found = svc.queue_length(broker_url)
    if found != expected:
        raise RuntimeError(f"queue holds {found} messages, expected {expected}")
    return elapsed


def check_queued(database_url: str, experiment_id: int, runs: int, broker_ids: set[int]) -> None:
    """Every run of the experiment is queued in the database and has a message on the broker."""
    from sqlalchemy import select

    from service.core.db import session_factory
    from service.models import ExperimentRun, Run, RunState

    with session_factory(database_url)() as session:
        rows = session.execute(
            select(Run.id, Run.state).join(ExperimentRun, ExperimentRun.run_id == Run.id)
            .where(ExperimentRun.experiment_id == experiment_id)
        ).all()
    if len(rows) != runs:
        raise RuntimeError(f"experiment {experiment_id}: {len(rows)} runs stored, expected {runs}")
    not_queued = [r.id for r in rows if RunState(r.state) != RunState.queued]
    if not_queued:
        raise RuntimeError(f"experiment {experiment_id}: {len(not_queued)} runs not queued, e.g. {not_queued[:3]}")
    missing = {r.id for r in rows} - broker_ids
    if missing:
        raise RuntimeError(f"experiment {experiment_id}: {len(missing)} runs have no broker message")


def wait_for_stored(database_url: str, experiment_id: int, timeout_s: float = 600.0) -> float:
    """Seconds until the experiment's runs are stored (at once for one stored before the answer). It reads
    the experiment's row: ``GET /experiments/{id}`` lists every run (seconds for 100,000), and its member
    query, polled while the scheduler inserts them, slowed the store it was timing."""
    from sqlalchemy import select

    from service.core.db import session_factory
    from service.models import Experiment

    start = time.perf_counter()
    while True:
        with session_factory(database_url)() as session:
            state = session.scalar(select(Experiment.state).where(Experiment.id == experiment_id)).value
        if state == "stored":
            return time.perf_counter() - start
        if state != "storing" or time.perf_counter() - start > timeout_s:
            raise RuntimeError(f"experiment {experiment_id} is {state} after {time.perf_counter() - start:.0f} s")
        time.sleep(0.05)


def in_process_breakdown(database_url: str, sqlite_url: str, axes: int) -> tuple[list[list[str]], list[str]]:
    """Fresh 10^axes-run submissions timed part by part in this process, on PostgreSQL (runs stored by COPY)
    and side by side on SQLite (the embedded default, stored by executemany): new runs, then again with all
    runs known (after a warm-up expansion, as a warm server has it)."""
    runs = 10 ** axes
    from sqlalchemy import func, select

    from service import crud, queue
    from service.ablation import expand, parse_spec, prepare_grid
    from service.core.db import session_factory, upgrade
    from service.models import ExperimentRun

    upgrade(sqlite_url)
    expand(parse_spec(spec("warm", 1, 10)), 10_000)
    databases = {"PostgreSQL (COPY)": database_url, "SQLite (executemany)": sqlite_url}
    expand_s, new_s, known_s, enqueue_s = {}, {}, {}, None
    start = time.perf_counter()
    prepare_grid(parse_spec(spec("check", axes, 899)), runs).check()
    check_s = time.perf_counter() - start
    for i, (label, url) in enumerate(databases.items()):
        sessions = session_factory(url)
        start = time.perf_counter()
        parsed = parse_spec(spec(f"breakdown-{i}", axes, 900 + i))
        planned = expand(parsed, runs)
        expand_s[label] = time.perf_counter() - start
        with sessions() as session:
            start = time.perf_counter()
            r = crud.submit_experiment(session, parsed, planned)
            new_s[label] = time.perf_counter() - start
            members = session.scalar(select(func.count()).select_from(ExperimentRun)
                                     .where(ExperimentRun.experiment_id == r.experiment.id))
        if (r.runs, r.already_known, len(r.to_enqueue), members) != (runs, 0, runs, runs):
            raise RuntimeError(f"{label}: {r.runs} runs, {r.already_known} known, {len(r.to_enqueue)} to enqueue, "
                               f"{members} members")
        if enqueue_s is None:
            start = time.perf_counter()
            queue.enqueue(r.to_enqueue)
            enqueue_s = time.perf_counter() - start
        with sessions() as session:
            start = time.perf_counter()
            r = crud.submit_experiment(session, parsed, planned)
            known_s[label] = time.perf_counter() - start
        if (r.runs, r.already_known, len(r.to_enqueue)) != (runs, runs, 0):
            raise RuntimeError(f"{label} again: {r.runs} runs, {r.already_known} known, {len(r.to_enqueue)} to enqueue")
    return [
        ["parse + check every grid point (`Grid.check`: the answer's work above the inline limit)",
         f"{check_s:.2f}", "(same)"],
        ["parse + expand (`ablation.expand`)", *(f"{expand_s[k]:.2f}" for k in databases)],
        [f"store {runs:,} new runs (`crud.submit_experiment`)", *(f"{new_s[k]:.2f}" for k in databases)],
        ["expand + store (the inline answer's work, or the scheduler's)", *(f"{expand_s[k] + new_s[k]:.2f}" for k in databases)],
        [f"store again, all {runs:,} known", *(f"{known_s[k]:.2f}" for k in databases)],
        [f"enqueue {runs:,} messages (the scheduler's work)", f"{enqueue_s:.2f}", "(same)"],
    ], list(databases)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10_000, choices=[10 ** k for k in range(2, len(AXES) + 1)],
                        help="runs of the measured spec (a power of ten: one axis of ten values per zero)")
    parser.add_argument("--repeats", type=int, default=3, help="submissions of that size (each of new runs)")
    parser.add_argument("--api-workers", type=int, default=1, help="processes lobench serve answers with "
                        "(uvicorn workers, LOBENCH_API_WORKERS), one database")
    args = parser.parse_args(argv)
    axes = len(str(args.runs)) - 1
    claim_s = CLAIMS_S.get(args.runs)
    import httpx

    with svc.redis_db() as broker_url, svc.postgres_database() as database_url, \
            tempfile.TemporaryDirectory(prefix="lobench-bench-") as tmp:
        # this process's own service imports (checks, breakdown) must use the same database and broker
        os.environ.update(LOBENCH_DATABASE_URL=database_url, LOBENCH_BROKER_URL=broker_url)
        from service import queue

        env = svc.service_env(database_url, broker_url)
        svc.log(f"database {database_url.rsplit('/', 1)[1]}, broker {broker_url}, load {svc.load_average()}")
        rows, answers, drains, stores = [], [], [], []
        serve = svc.api_server(env, Path(tmp) / "serve.log", 90.0, "--workers", str(args.api_workers))
        with serve as url, svc.scheduler(env, Path(tmp) / "scheduler.log"), httpx.Client(timeout=300) as client:
            token = svc.token_for(database_url)
            queued = 0

            def submit(label: str, body: dict, expect_runs: int, expect_known: int, expect_new: int) -> float:
                nonlocal queued
                elapsed, answer = svc.submit_spec(client, url, token, body)
                known = answer["already_known"] if answer["stored"] else expect_known  # told once stored
                if (answer["runs"], known) != (expect_runs, expect_known):
                    raise RuntimeError(f"{label}: answered {answer}, expected {expect_runs} runs, {expect_known} known")
                stored = wait_for_stored(database_url, answer["id"])
                queued += expect_new
                drain = wait_for_queue(broker_url, queued, settle_s=1.0 if expect_new == 0 else 0.0)
                check_queued(database_url, answer["id"], expect_runs, queue.broker_run_ids())
                rows.append([label, f"{expect_runs:,}", f"{expect_known:,}", f"{elapsed * 1000:.0f}",
                             f"{elapsed / expect_runs * 1e6:.0f}", "-" if answer["stored"] else f"{stored:.2f}",
                             "-" if expect_new == 0 else f"{stored + drain:.2f}"])
                svc.log(f"{label}: {elapsed * 1000:.0f} ms, stored {stored:.2f} s and queue filled {stored + drain:.2f} s "
                        f"later (load {svc.load_average()})")
                return elapsed

            submit("first request (1 run, cold server)", spec("cold", 0, 100), 1, 0, 1)
            per100 = submit("100-run spec (baseline)", spec("hundred", 2, 101), 100, 0, 100)
            for i in range(args.repeats):
                answers.append(submit(f"{args.runs:,}-run spec #{i + 1}", spec(f"measured-{i}", axes, 200 + i),
                                      args.runs, 0, args.runs))
                drains.append(float(rows[-1][-1]))
                stores.append(float(rows[-1][-2]) if rows[-1][-2] != "-" else 0.0)
            again = submit(f"same {args.runs:,}-run spec again (all known)", spec("measured-0", axes, 200),
                           args.runs, args.runs, 0)
        breakdown = in_process_breakdown(database_url, f"sqlite:///{Path(tmp) / 'breakdown.db'}", axes)
        svc.dispose_engine(database_url)

    median = statistics.median(answers)
    print(f"\nsubmission over HTTP, lobench serve ({args.api_workers} process{'es' if args.api_workers > 1 else ''}) on "
          f"PostgreSQL + Redis ({os.cpu_count()} cores, load {svc.load_average()})\n")
    print(svc.table(["submission", "runs", "already known", "answer ms", "us per run", "stored after s",
                     "published after s"], rows))
    print(f"\n{args.runs:,} runs: median answer {median * 1000:.0f} ms (each: "
          f"{', '.join(f'{a * 1000:.0f}' for a in answers)}), {median / per100:.1f}x the 100-run answer; all-known "
          f"resubmission {again * 1000:.0f} ms; the scheduler stored them {statistics.median(stores):.2f} s and "
          f"published them {statistics.median(drains):.2f} s after the answer (medians)")
    print(f"\nwhere a {args.runs:,}-run submission spends its time (in-process; PostgreSQL is the server's database):\n")
    print(svc.table(["part", *(f"{v} s" for v in breakdown[1])], breakdown[0]))
    if claim_s is None:
        print(f"\nno claim for {args.runs:,} runs (claims: {', '.join(f'{n:,}' for n in CLAIMS_S)})")
        return 0
    return svc.verdict(f"a {args.runs:,}-run spec answers in under {claim_s:g} s", median < claim_s,
                       f"median {median:.2f} s")


if __name__ == "__main__":
    sys.exit(main())
