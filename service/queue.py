"""Putting runs on the Celery queue, and seeing what the broker holds.

Each message's task id is ``run-<id>-<enqueue number>``: the reconciler can
tell which queued runs the broker still knows about without decoding bodies.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable

from service.core.task_names import METRICS_TASK, PUBLISH_TASK, QUEUE, RUN_TASK, STORE_TASK

TASK_ID = re.compile(r"^run-(\d+)-(\d+)$")


def task_id(run_id: int, enqueues: int) -> str:
    return f"run-{run_id}-{enqueues}"


#: messages buffered per Redis pipeline (kombu's ``Producer.batch``): one round trip for each thousand, not
#: each message (docs/benchmarks.md: 2x faster publishing on a loaded machine)
PUBLISH_BATCH = 1000


def _send(task: str, messages: Iterable[tuple[list, str | None]]) -> None:
    """Each (args, task id or None) as a ``task`` message, over one connection, in pipelined batches. If the
    broker goes away midway, the messages not flushed yet are dropped and the error raised, as before any
    batching: the task sending them is retried, and the reconciler resends queued runs the broker lacks."""
    from service.core.celery_app import celery_app

    with celery_app.producer_or_acquire() as producer, producer.batch(PUBLISH_BATCH):
        for args, message_id in messages:
            celery_app.send_task(task, args=args, task_id=message_id, producer=producer)


def enqueue(runs: list[tuple[int, int]]) -> None:
    """Send one task per (run id, enqueue number)."""
    if runs:
        _send(RUN_TASK, (([run_id], task_id(run_id, enqueues)) for run_id, enqueues in runs))


def id_ranges(runs: list[tuple[int, int]]) -> list[list[int]]:
    """(run id, enqueue number) pairs as ``[first id, last id, enqueue number]`` runs of consecutive ids:
    a submission's new runs are created by one statement, so 100,000 of them are a handful of ranges."""
    ranges: list[list[int]] = []
    for run_id, enqueues in sorted(runs):
        last = ranges[-1] if ranges else None
        if last is not None and last[1] == run_id - 1 and last[2] == enqueues:
            last[1] = run_id
        else:
            ranges.append([run_id, run_id, enqueues])
    return ranges


def runs_of(ranges: list[list[int]]) -> list[tuple[int, int]]:
    return [(run_id, enqueues) for first, last, enqueues in ranges for run_id in range(first, last + 1)]


def publish_later(ranges: list[list[int]]) -> None:
    """One message to the scheduler (``lobench.publish`` on the control queue) with the runs as
    :func:`id_ranges`; it puts them on the runs' queue (:func:`enqueue`): the API answers without sending
    a message per run. If no scheduler takes it, the reconciler's resend of queued runs the broker lacks
    is the same publication, later."""
    if not ranges:
        return
    from service.core.celery_app import celery_app

    celery_app.send_task(PUBLISH_TASK, args=[ranges])


def store_later(experiment_ids: list[int]) -> None:
    """A message to the scheduler (``lobench.store`` on the control queue) per accepted experiment: it
    stores the runs and publishes them. If none takes it, the reconciler sends it again."""
    if experiment_ids:
        _send(STORE_TASK, (([experiment_id], None) for experiment_id in experiment_ids))


def enqueue_metrics(run_ids: list[int]) -> None:
    """Send one metrics task per finished run that lacks a window a spec asks for."""
    if run_ids:
        _send(METRICS_TASK, (([run_id], None) for run_id in run_ids))


def broker_run_ids() -> set[int]:
    """Run ids with a message waiting in, or reserved from, the Redis queue."""
    from service.core.celery_app import celery_app

    with celery_app.connection_for_write() as connection:
        client = connection.default_channel.client
        raw = client.lrange(QUEUE, 0, -1) + list(client.hvals("unacked"))
    ids = set()
    for item in raw:
        try:
            message = json.loads(item)
            if isinstance(message, list):  # unacked entries are [message, exchange, routing_key]
                message = message[0]
            found = TASK_ID.match(message["headers"]["id"])
        except (ValueError, KeyError, TypeError, IndexError):
            continue
        if found:
            ids.add(int(found.group(1)))
    return ids


def broker_reachable() -> bool:
    from service.core.celery_app import celery_app

    try:
        with celery_app.connection_for_write() as connection:
            connection.ensure_connection(max_retries=1, timeout=2)
            connection.default_channel.client.ping()
        return True
    except Exception:
        return False
