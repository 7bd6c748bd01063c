"""Celery tasks: thin wrappers around the job function the local runner also calls."""

from __future__ import annotations

from redis.exceptions import ConnectionError as RedisConnectionError
from sqlalchemy.exc import OperationalError

from lo_core.warmup import warm_up_once
from service.core.celery_app import celery_app
from service.core.config import get_settings
from service.core.db import session_factory
from service.jobs import add_missing_metrics, execute_run, store_experiment
from service.queue import enqueue, runs_of
from service.core.task_names import METRICS_TASK, PUBLISH_TASK, RECONCILE_TASK, RUN_TASK, STORE_TASK
from service.reconcile import reconcile

#: only trouble reaching the database or broker is worth retrying; a run's own failure is stored
TRANSIENT = (OperationalError, RedisConnectionError)


@celery_app.task(name=RUN_TASK, autoretry_for=TRANSIENT, retry_backoff=True, retry_backoff_max=300,
                 retry_jitter=True, max_retries=10)
def run_task(run_id: int) -> str:
    warm_up_once()  # each pool process, before its first run
    return execute_run(run_id)


@celery_app.task(name=METRICS_TASK, autoretry_for=TRANSIENT, retry_backoff=True, max_retries=10)
def metrics_task(run_id: int) -> str:
    return add_missing_metrics(run_id)


@celery_app.task(name=RECONCILE_TASK, autoretry_for=TRANSIENT, max_retries=0)
def reconcile_task() -> dict:
    return reconcile(session_factory(), get_settings())


@celery_app.task(name=PUBLISH_TASK, autoretry_for=TRANSIENT, retry_backoff=True, max_retries=10)
def publish_task(ranges: list[list[int]]) -> int:
    """A submission's runs onto the runs' queue (``service.queue.publish_later``)."""
    runs = runs_of(ranges)
    enqueue(runs)
    return len(runs)


@celery_app.task(name=STORE_TASK, autoretry_for=TRANSIENT, retry_backoff=True, max_retries=10)
def store_task(experiment_id: int) -> str:
    """An accepted experiment's runs stored and published (``service.queue.store_later``)."""
    return store_experiment(experiment_id)
