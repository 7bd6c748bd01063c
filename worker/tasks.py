"""Celery tasks: thin wrappers around the job function the local runner also calls."""

from __future__ import annotations

import fcntl
from redis.exceptions import ConnectionError as RedisConnectionError
from sqlalchemy.exc import OperationalError

from service.core.config import get_settings
from service.core.db import session_factory
from service.jobs import add_missing_metrics, execute_run
from service.queue import METRICS_TASK, RUN_TASK
from service.reconcile import reconcile
from worker.celery_app import celery_app

#: only trouble reaching the database or broker is worth retrying; a run's own failure is stored
TRANSIENT = (OperationalError, RedisConnectionError)


_warm = False


def _warm_numba_cache() -> None:
    """Each pool process loads the kernels before its first run, one process at a time:
    concurrent compilation of the same kernel can corrupt the shared cache."""
    global _warm
    if _warm:
        return
    from lo_core.imu_graph import cache_dir
    from lo_core.warmup import warm_up

    lock = cache_dir() / "numba-warmup.lock"
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        warm_up()
    _warm = True


@celery_app.task(name=RUN_TASK, autoretry_for=TRANSIENT, retry_backoff=True, retry_backoff_max=300,
                 retry_jitter=True, max_retries=10)
def run_task(run_id: int) -> str:
    _warm_numba_cache()
    return execute_run(run_id)


@celery_app.task(name=METRICS_TASK, autoretry_for=TRANSIENT, retry_backoff=True, max_retries=10)
def metrics_task(run_id: int) -> str:
    return add_missing_metrics(run_id)


@celery_app.task(name="lobench.reconcile", autoretry_for=TRANSIENT, max_retries=0)
def reconcile_task() -> dict:
    return reconcile(session_factory(), get_settings())
