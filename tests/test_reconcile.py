"""The reconciler against real Redis: lost workers' runs are queued again (or failed after
N attempts), and queued runs the broker forgot are sent again."""

from __future__ import annotations

import json
from datetime import timedelta

import pytest
import redis

from service import crud, queue
from service.ablation import expand, parse_spec
from service.core.config import Settings
from service.core.db import session_factory, upgrade
from service.core.task_names import QUEUE
from service.models import Run, RunState, utcnow
from service.reconcile import reconcile

SPEC = {"name": "r", "sequences": ["synthetic_short/campus_handheld_os1_64"], "scans": 5,
        "grid": {"features.sectors": [4, 6, 8]}}


@pytest.fixture
def setup(sqlite_url, redis_url):
    upgrade(sqlite_url)
    spec = parse_spec(SPEC)
    sessions = session_factory(sqlite_url)
    with sessions() as s:
        sub = crud.submit_experiment(s, spec, expand(spec, 10))
    settings = Settings(database_url=sqlite_url, broker_url=redis_url, heartbeat_timeout_s=60, max_attempts=2)
    return sessions, settings, [rid for rid, _ in sub.to_enqueue]


def age(sessions, run_id, **fields):
    with sessions() as s:
        run = s.get(Run, run_id)
        for k, v in fields.items():
            setattr(run, k, v)
        s.commit()


def test_queued_runs_the_broker_forgot_are_sent_again(setup):
    sessions, settings, ids = setup
    assert queue.broker_run_ids() == set()  # as after a Redis restart: nothing was ever sent
    assert reconcile(sessions, settings)["resent_forgotten"] == 0  # too young: may still be on its way
    for rid in ids:
        age(sessions, rid, created_at=utcnow() - timedelta(minutes=5))
    assert reconcile(sessions, settings)["resent_forgotten"] == 3
    assert queue.broker_run_ids() == set(ids)
    assert reconcile(sessions, settings)["resent_forgotten"] == 0  # what the broker holds is not sent twice


def test_runs_of_lost_workers_are_requeued_then_failed(setup):
    sessions, settings, ids = setup
    queue.enqueue([(rid, 1) for rid in ids])
    stale = utcnow() - timedelta(minutes=10)
    age(sessions, ids[0], state=RunState.running, attempts=1, heartbeat_at=stale, worker="gone:1")
    age(sessions, ids[1], state=RunState.running, attempts=2, heartbeat_at=stale, worker="gone:2")
    age(sessions, ids[2], state=RunState.running, attempts=1, heartbeat_at=utcnow(), worker="alive:3")
    result = reconcile(sessions, settings)
    assert (result["requeued_lost"], result["failed_lost"]) == (1, 1)
    with sessions() as s:
        again, failed, alive = (s.get(Run, i) for i in ids)
        assert again.state == RunState.queued and again.enqueues == 2 and again.worker is None
        assert failed.state == RunState.failed and "worker lost 2 times" in failed.error
        assert alive.state == RunState.running
    # the requeued run's new message can be claimed; its old message would find it already running
    with sessions() as s:
        assert crud.claim_run(s, ids[0], "new:1") is not None
        assert crud.claim_run(s, ids[0], "old:1") is None


def test_cancelled_runs_a_live_experiment_includes_are_queued_again(setup):
    """What a cancel that raced a submission left behind before the two took turns (issue 18)."""
    from service.models import Experiment

    sessions, settings, ids = setup
    with sessions() as s:
        gone = crud.submit_experiment(s, parse_spec({**SPEC, "name": "gone", "grid": {"features.sectors": [5]}}),
                                      expand(parse_spec({**SPEC, "grid": {"features.sectors": [5]}}), 10))
    for rid in ids + [gone.to_enqueue[0][0]]:
        age(sessions, rid, state=RunState.cancelled)
    with sessions() as s:
        s.get(Experiment, gone.experiment.id).cancelled = True
        s.commit()
    result = reconcile(sessions, settings)
    assert result["requeued_cancelled"] == 3 and result["resent_forgotten"] == 0
    assert queue.broker_run_ids() == set(ids)
    with sessions() as s:
        assert {s.get(Run, rid).state for rid in ids} == {RunState.queued}
        assert s.get(Run, gone.to_enqueue[0][0]).state == RunState.cancelled  # nobody live needs it
    assert reconcile(sessions, settings)["requeued_cancelled"] == 0


def test_runs_travel_to_the_scheduler_as_ranges():
    runs = [(7, 1), (5, 1), (6, 1), (9, 1), (10, 2), (11, 2)]
    assert queue.id_ranges(runs) == [[5, 7, 1], [9, 9, 1], [10, 11, 2]]
    assert sorted(queue.runs_of(queue.id_ranges(runs))) == sorted(runs)
    assert queue.id_ranges([(i, 1) for i in range(1, 100_001)]) == [[1, 100_000, 1]]  # a spec's new runs


def test_a_submission_sends_the_scheduler_one_message_and_it_publishes_every_run(setup, redis_url, tmp_path):
    """The API's interpreter sends one message however many runs; the scheduler's process sends the runs."""
    import redis

    from service.core.task_names import CONTROL_QUEUE, QUEUE
    from tests.service_processes import process, service_env, wait_for

    sessions, settings, ids = setup
    queue.publish_later(queue.id_ranges([(rid, 1) for rid in ids]))
    client = redis.Redis.from_url(redis_url)
    assert client.llen(CONTROL_QUEUE) == 1 and client.llen(QUEUE) == 0
    env = service_env(settings.database_url, redis_url, tmp_path / "cache")
    with process(["worker", "--queues", "lobench.control", "--concurrency", "1"], env, tmp_path / "scheduler.log"):
        wait_for(lambda: queue.broker_run_ids() == set(ids), 60, "the scheduler to publish the runs")
    assert client.llen(QUEUE) == len(ids)  # each once


def test_runs_published_in_pipelined_batches_all_reach_the_broker(redis_url):
    """More messages than one batch holds (``queue.PUBLISH_BATCH``): every one arrives, once, with its task id."""
    runs = [(run_id, 1 + run_id % 3) for run_id in range(1, 2 * queue.PUBLISH_BATCH + 502)]
    queue.enqueue(runs)
    assert queue.broker_run_ids() == {run_id for run_id, _ in runs}
    raw = redis.Redis.from_url(redis_url).lrange(QUEUE, 0, -1)
    assert sorted(json.loads(m)["headers"]["id"] for m in raw) == sorted(queue.task_id(*r) for r in runs)
