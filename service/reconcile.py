"""The reconciler: makes the database's queued and running runs true again after losses.

- a running run whose heartbeat expired lost its worker: queue it again, or fail it
  after ``max_attempts``;
- a queued run the broker no longer holds (Redis restarted, a message was dropped)
  is sent again.

Duplicate messages are harmless: only one claim of a queued run succeeds.
"""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import select

from service import crud, queue
from service.core.config import Settings
from service.models import Run, RunState, utcnow

#: a queued run younger than this may still be on its way to the broker
ENQUEUE_GRACE_S = 60.0


def reconcile(sessions, settings: Settings) -> dict[str, int]:
    to_send: list[tuple[int, int]] = []
    failed = 0
    resent: list[tuple[int, int]] = []
    with sessions() as session:
        for run in crud.expired_runs(session, settings.heartbeat_timeout_s):
            sent = crud.requeue_lost(session, run, settings.max_attempts)
            if sent:
                to_send.append(sent)
            else:
                failed += 1
        in_broker = queue.broker_run_ids()
        cutoff = utcnow() - timedelta(seconds=ENQUEUE_GRACE_S)
        queued = session.scalars(select(Run.id).where(Run.state == RunState.queued, Run.created_at < cutoff)).all()
        just_requeued = {rid for rid, _ in to_send}
        forgotten = [rid for rid in queued if rid not in in_broker and rid not in just_requeued]
        resent = crud.bump_enqueues(session, forgotten)
    queue.enqueue(to_send + resent)
    return {"requeued_lost": len(to_send), "failed_lost": failed, "resent_forgotten": len(resent)}
