#!/usr/bin/env python
"""Claim: submitting a 10,000-run spec answers in under 2 s.

Starts the real API (``lobench serve``) on a throw-away PostgreSQL database and Redis db 13, creates a
token, then POSTs, in one run:

* a 1-run spec (the server's first request: imports, the sequence's digest; reported, not judged);
* a 100-run spec (10 x 10 grid): the baseline, to see the per-run cost;
* a 10,000-run spec (10 x 10 x 10 x 10 grid over real configuration fields, one synthetic_short sequence),
  ``--repeats`` times with a different ``base`` each time so every repeat is 10,000 new runs;
* the same 10,000-run spec again: every run already known, nothing new to queue.

After each answer it waits for the background enqueue to drain (the broker's queue length reaching the
expected count), checks that the experiment's runs are all ``queued`` in the database and that the broker
holds a message for every one of them. Finally, in-process on the same database, it splits a 10,000-run
submission into its parts (expand, store, enqueue) and times two proposed replacements of
``crud.submit_experiment`` side by side with the current one (``minimal_fix_submit``,
``prototype_submit``; the service does not use them).

    python bench/service_submit.py              # ~3-4 min on 2 cores (while the claim fails)
    python bench/service_submit.py --repeats 5

Exits 1 if the median 10,000-run answer takes 2 s or more, or a check fails.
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

CLAIM_S = 2.0
SEQUENCE = "synthetic_short/forest_trail_atv_vlp16"
#: ten values each of four real configuration fields: 10^4 grid points
AXES = {
    "registration.epsilon": [round(0.1 * i, 1) for i in range(10)],
    "registration.robust_scale": [round(0.01 * (i + 1), 2) for i in range(10)],
    "registration.max_iterations": [5 * (i + 1) for i in range(10)],
    "features.max_planar": [10 * (i + 1) for i in range(10)],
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


def minimal_fix_submit(session, spec, planned):
    """The smallest proposed change to ``crud.submit_experiment``, measured here (the service does not use it):
    each run key computed once, and rows passed as executemany parameters,
    ``session.execute(insert(Run).on_conflict_do_nothing(...), rows)``, instead of
    ``insert(Run).values(chunk)``: SQLAlchemy then compiles one cached statement and batches the rows itself
    ("insertmanyvalues"), on PostgreSQL and SQLite alike. Otherwise the same code, the same rows."""
    from sqlalchemy import select, update

    from service.models import Experiment, ExperimentRun, Run, RunState, utcnow

    experiment = Experiment(name=spec.name, spec=spec.model_dump(mode="json"))
    session.add(experiment)
    session.flush()
    keyed = [(p.key, p) for p in planned]
    unique = dict(keyed)
    existing = crud_ids_by_key(session, list(unique))
    rows = [
        {"key": key, "pipeline": p.definition.pipeline, "params": p.definition.params,
         "config_key": p.definition.config_key, "sequence": p.sequence.name, "dataset": p.sequence.dataset,
         "sequence_digest": p.sequence.digest, "scans": p.scans, "algorithm_version": _algorithm_version(),
         "state": RunState.queued, "attempts": 0, "enqueues": 1, "scans_done": 0, "created_at": utcnow()}
        for key, p in unique.items() if key not in existing
    ]
    if rows:
        session.execute(crud_insert(session, Run).on_conflict_do_nothing(index_elements=["key"]), rows)
    ids = crud_ids_by_key(session, list(unique))
    new_ids = [ids[k] for k in unique if k not in existing]
    retry = session.execute(
        update(Run).where(Run.id.in_(list(existing.values())), Run.state.in_([RunState.failed, RunState.cancelled]))
        .values(state=RunState.queued, attempts=0, enqueues=Run.enqueues + 1, error=None, traceback=None,
                scans_done=0, heartbeat_at=None).returning(Run.id, Run.enqueues)
    ).all() if existing else []
    session.execute(crud_insert(session, ExperimentRun), [
        {"experiment_id": experiment.id, "variant": p.variant, "sequence": p.sequence.name, "point": p.point,
         "run_id": ids[key]} for key, p in keyed])
    enqueues = dict(session.execute(select(Run.id, Run.enqueues).where(Run.id.in_(new_ids))).all()) if new_ids else {}
    session.commit()
    return experiment, len(unique), len(existing), [(i, enqueues.get(i, 1)) for i in new_ids] + [tuple(r) for r in retry]


def crud_ids_by_key(session, keys):
    from service import crud

    return crud._ids_by_key(session, keys)


def crud_insert(session, model):
    from service import crud

    return crud._insert(session, model)


def prototype_submit(session, spec, planned):
    """A proposal for ``crud.submit_experiment`` on PostgreSQL, measured here (the service does not use it).

    Same rows, same keys, same answer; the differences: each definition's params are JSON-encoded once and
    its config key and run keys hashed from that text (the current code re-encodes params for every key,
    and computes every run key twice); runs and members go in by COPY into a temporary table and one
    ``INSERT ... SELECT ... ON CONFLICT DO NOTHING RETURNING`` (the current multi-row ``insert().values(chunk)``
    makes SQLAlchemy compile a new 28,000-parameter statement per 2,000 rows, uncached).
    """
    import hashlib
    import json

    from service.models import Experiment, utcnow

    def sha(text: str) -> str:
        return hashlib.sha256(text.encode()).hexdigest()

    experiment = Experiment(name=spec.name, spec=spec.model_dump(mode="json"))
    session.add(experiment)
    session.flush()
    encoded: dict[int, tuple[str, str]] = {}
    runs: dict[str, tuple] = {}
    member_keys = []
    version = json.dumps(_algorithm_version())
    for p in planned:
        d = p.definition
        if id(d) not in encoded:  # sort_keys JSON of {"params", "pipeline"}: identical to run_key's hashing input
            params = json.dumps(d.params, sort_keys=True, separators=(",", ":"))
            encoded[id(d)] = (params, sha(f'{{"params":{params},"pipeline":{json.dumps(d.pipeline)}}}'))
        params, config_key = encoded[id(d)]
        key = sha(f'{{"algorithm_version":{version},"params":{params},"pipeline":{json.dumps(d.pipeline)},'
                  f'"scans":{p.scans},"sequence":{json.dumps(p.sequence.name)},'
                  f'"sequence_digest":{json.dumps(p.sequence.digest)}}}')
        member_keys.append(key)
        runs.setdefault(key, (key, d.pipeline, params, config_key, p.sequence.name, p.sequence.dataset,
                              p.sequence.digest, p.scans))
    with session.connection().connection.driver_connection.cursor() as cursor:
        cursor.execute("CREATE TEMP TABLE incoming (key varchar(64), pipeline varchar(32), params json, "
                       "config_key varchar(64), sequence varchar(200), dataset varchar(100), "
                       "sequence_digest varchar(64), scans int) ON COMMIT DROP")
        with cursor.copy("COPY incoming FROM STDIN") as copy:
            for row in runs.values():
                copy.write_row(row)
        cursor.execute("SELECT count(*) FROM incoming JOIN runs USING (key)")
        known = cursor.fetchone()[0]
        cursor.execute(
            "INSERT INTO runs (key, pipeline, params, config_key, sequence, dataset, sequence_digest, scans, "
            "algorithm_version, state, attempts, enqueues, scans_done, created_at) "
            "SELECT key, pipeline, params, config_key, sequence, dataset, sequence_digest, scans, %s, 'queued', "
            "0, 1, 0, %s FROM incoming ON CONFLICT (key) DO NOTHING RETURNING id, enqueues",
            (_algorithm_version(), utcnow()))
        to_enqueue = cursor.fetchall()
        cursor.execute(
            "UPDATE runs SET state = 'queued', attempts = 0, enqueues = runs.enqueues + 1, error = NULL, "
            "traceback = NULL, scans_done = 0, heartbeat_at = NULL FROM incoming "
            "WHERE runs.key = incoming.key AND runs.state IN ('failed', 'cancelled') RETURNING runs.id, runs.enqueues")
        to_enqueue += cursor.fetchall()
        cursor.execute("SELECT key, id FROM incoming JOIN runs USING (key)")
        ids = dict(cursor.fetchall())
        with cursor.copy("COPY experiment_runs (experiment_id, variant, sequence, point, run_id) FROM STDIN") as copy:
            for p, key in zip(planned, member_keys):
                copy.write_row((experiment.id, p.variant, p.sequence.name, json.dumps(p.point), ids[key]))
    session.commit()
    return experiment, len(runs), known, to_enqueue, member_keys


def checked_prototype_submit(session, spec, planned):
    *answer, keys = prototype_submit(session, spec, planned)
    if keys != [p.key for p in planned]:
        raise RuntimeError("the prototype's run keys differ from ablation.run_key")
    return answer


def _algorithm_version() -> str:
    from lo_core import __version__

    return __version__


def in_process_breakdown(database_url: str) -> list[list[str]]:
    """Fresh 10,000-run submissions timed part by part in this process: the current ``submit_experiment``,
    the minimal fix and the COPY prototype above, each on new runs, then each again with all runs known
    (after a warm-up expansion, as a warm server has it)."""
    from sqlalchemy import func, select

    from service import crud, queue
    from service.ablation import expand, parse_spec
    from service.core.db import session_factory
    from service.models import ExperimentRun

    sessions = session_factory(database_url)
    expand(parse_spec(spec("warm", 1, 10)), 10_000)
    def current(session, parsed, planned):
        r = crud.submit_experiment(session, parsed, planned)
        return r.experiment, r.runs, r.already_known, r.to_enqueue

    variants = {
        "current": current,
        "minimal fix": minimal_fix_submit,
        "COPY prototype": checked_prototype_submit,
    }
    expand_s, new_s, known_s, enqueue_s = {}, {}, {}, None
    for i, (label, submit) in enumerate(variants.items()):
        start = time.perf_counter()
        parsed = parse_spec(spec(f"breakdown-{label}", 4, 900 + i))
        planned = expand(parsed, 10_000)
        expand_s[label] = time.perf_counter() - start
        with sessions() as session:
            start = time.perf_counter()
            experiment, runs, known, to_enqueue = submit(session, parsed, planned)
            new_s[label] = time.perf_counter() - start
            members = session.scalar(select(func.count()).select_from(ExperimentRun)
                                     .where(ExperimentRun.experiment_id == experiment.id))
        if (runs, known, len(to_enqueue), members) != (10_000, 0, 10_000, 10_000):
            raise RuntimeError(f"{label}: {runs} runs, {known} known, {len(to_enqueue)} to enqueue, {members} members")
        if enqueue_s is None:
            start = time.perf_counter()
            queue.enqueue(to_enqueue)
            enqueue_s = time.perf_counter() - start
        with sessions() as session:
            start = time.perf_counter()
            _, runs, known, to_enqueue = submit(session, parsed, planned)
            known_s[label] = time.perf_counter() - start
        if (runs, known, len(to_enqueue)) != (10_000, 10_000, 0):
            raise RuntimeError(f"{label} again: {runs} runs, {known} known, {len(to_enqueue)} to enqueue")
    return [
        ["parse + expand (`ablation.expand`)", *(f"{expand_s[k]:.2f}" for k in variants)],
        ["store 10,000 new runs", *(f"{new_s[k]:.2f}" for k in variants)],
        ["store again, all 10,000 known", *(f"{known_s[k]:.2f}" for k in variants)],
        ["enqueue 10,000 messages (after the answer)", f"{enqueue_s:.2f}", "(same)", "(same)"],
    ], list(variants)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="10,000-run submissions (each of new runs)")
    args = parser.parse_args(argv)
    import httpx

    with svc.redis_db() as broker_url, svc.postgres_database() as database_url, \
            tempfile.TemporaryDirectory(prefix="lobench-bench-") as tmp:
        # this process's own service imports (checks, breakdown) must use the same database and broker
        os.environ.update(LOBENCH_DATABASE_URL=database_url, LOBENCH_BROKER_URL=broker_url)
        from service import queue

        env = svc.service_env(database_url, broker_url)
        svc.log(f"database {database_url.rsplit('/', 1)[1]}, broker {broker_url}, load {svc.load_average()}")
        rows, answers, drains = [], [], []
        with svc.api_server(env, Path(tmp) / "serve.log") as url, httpx.Client(timeout=120) as client:
            token = svc.token_for(database_url)
            queued = 0

            def submit(label: str, body: dict, expect_runs: int, expect_known: int, expect_new: int) -> float:
                nonlocal queued
                elapsed, answer = svc.submit_spec(client, url, token, body)
                if (answer["runs"], answer["already_known"]) != (expect_runs, expect_known):
                    raise RuntimeError(f"{label}: answered {answer}, expected {expect_runs} runs, {expect_known} known")
                queued += expect_new
                drain = wait_for_queue(broker_url, queued, settle_s=1.0 if expect_new == 0 else 0.0)
                check_queued(database_url, answer["id"], expect_runs, queue.broker_run_ids())
                rows.append([label, f"{expect_runs:,}", f"{expect_known:,}", f"{elapsed * 1000:.0f}",
                             f"{elapsed / expect_runs * 1e6:.0f}", "-" if expect_new == 0 else f"{drain:.2f}"])
                svc.log(f"{label}: {elapsed * 1000:.0f} ms, queue drained {drain:.2f} s later (load {svc.load_average()})")
                return elapsed

            submit("first request (1 run, cold server)", spec("cold", 0, 100), 1, 0, 1)
            per100 = submit("100-run spec (baseline)", spec("hundred", 2, 101), 100, 0, 100)
            for i in range(args.repeats):
                answers.append(submit(f"10,000-run spec #{i + 1}", spec(f"ten-thousand-{i}", 4, 200 + i),
                                      10_000, 0, 10_000))
                drains.append(float(rows[-1][-1]))
            again = submit("same 10,000-run spec again (all known)", spec("ten-thousand-0", 4, 200), 10_000, 10_000, 0)
        breakdown = in_process_breakdown(database_url)
        svc.dispose_engine(database_url)

    median = statistics.median(answers)
    print(f"\nsubmission over HTTP, lobench serve on PostgreSQL + Redis ({os.cpu_count()} cores, load {svc.load_average()})\n")
    print(svc.table(["submission", "runs", "already known", "answer ms", "us per run", "queue drained after s"], rows))
    print(f"\n10,000 runs: median answer {median * 1000:.0f} ms (each: {', '.join(f'{a * 1000:.0f}' for a in answers)}), "
          f"{median / per100:.1f}x the 100-run answer; all-known resubmission {again * 1000:.0f} ms; "
          f"background enqueue drains in {statistics.median(drains):.2f} s (median)")
    print("\nwhere a 10,000-run submission spends its time (in-process, same database), and the prototype:\n")
    print(svc.table(["part", *(f"{v} s" for v in breakdown[1])], breakdown[0]))
    ok = median < CLAIM_S
    print(f"\nclaim 'a 10,000-run spec answers in under {CLAIM_S:.0f} s': {'HOLDS' if ok else 'FAILS'} "
          f"(median {median:.2f} s)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
