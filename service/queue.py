"""Putting runs on the Celery queue, and seeing what the broker holds.

Each message's task id is ``run-<id>-<enqueue number>``: the reconciler can
tell which queued runs the broker still knows about without decoding bodies.
"""

from __future__ import annotations

import json
import re

from service.core.task_names import METRICS_TASK, PUBLISH_TASK, QUEUE, RUN_TASK

TASK_ID = re.compile(r"^run-(\d+)-(\d+)$")


def task_id(run_id: int, enqueues: int) -> str:
    return f"run-{run_id}-{enqueues}"


def enqueue(runs: list[tuple[int, int]]) -> None:
    """Send one task per (run id, enqueue number), over one broker connection."""
    if not runs:
        return
    from service.core.celery_app import celery_app

    with celery_app.producer_or_acquire() as producer:
        for run_id, enqueues in runs:
            celery_app.send_task(RUN_TASK, args=[run_id], task_id=task_id(run_id, enqueues), producer=producer)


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


def enqueue_metrics(run_ids: list[int]) -> None:
    """Send one metrics task per finished run that lacks a window a spec asks for."""
    if not run_ids:
        return
    from service.core.celery_app import celery_app

    with celery_app.producer_or_acquire() as producer:
        for run_id in run_ids:
            celery_app.send_task(METRICS_TASK, args=[run_id], producer=producer)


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
