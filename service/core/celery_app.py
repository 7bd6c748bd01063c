"""The Celery application: Redis broker, results in SQL (no result backend). Its tasks are in worker/."""

from __future__ import annotations

from celery import Celery

from service.core.config import get_settings
from service.core.task_names import CONTROL_QUEUE, CONTROL_TASKS, QUEUE, RECONCILE_TASK

settings = get_settings()
celery_app = Celery("lobench", broker=settings.broker_url, include=["worker.tasks"])
celery_app.conf.update(
    task_default_queue=QUEUE,
    task_routes={task: {"queue": CONTROL_QUEUE} for task in CONTROL_TASKS},
    # a task is acknowledged when it finishes, and given back if its worker dies: runs survive crashes
    task_acks_late=True,
    task_reject_on_worker_lost=True,
    # a run in progress goes on when Redis goes away: it reports to the database, not the broker (Celery 6
    # would cancel it by default; tests/test_faults.py::test_redis_killed_and_restarted_loses_no_run)
    worker_cancel_long_running_tasks_on_connection_loss=False,
    worker_prefetch_multiplier=1,
    broker_transport_options={"visibility_timeout": settings.visibility_timeout_s},
    task_ignore_result=True,
    task_serializer="json",
    accept_content=["json"],
    broker_connection_retry_on_startup=True,
    worker_hijack_root_logger=False,
    beat_schedule={"reconcile": {"task": RECONCILE_TASK, "schedule": settings.reconcile_every_s}},
)
