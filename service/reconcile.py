"""The reconciler: makes the database's queued and running runs true again after losses.

- a running run whose heartbeat expired lost its worker: queue it again, or fail it
  after ``max_attempts``;
- a queued run the broker no longer holds (Redis restarted, a message was dropped)
  is sent again;
- a cancelled run that a live experiment includes is queued again;
- an experiment still ``storing`` a while after it was accepted, and not being stored, is sent to the
  scheduler again (its store message was lost).

Duplicate messages are harmless: only one claim of a queued run succeeds.
"""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import select

from service import crud, queue
from service.core.config import Settings
from service.models import Run, RunState, utcnow


def reconcile(sessions, settings: Settings) -> dict[str, int]:
    lost: list[tuple[int, int]] = []
    failed = 0
    with sessions() as session:
        for run in crud.expired_runs(session, settings.heartbeat_timeout_s):
            sent = crud.requeue_lost(session, run, settings.max_attempts)
            if sent:
                lost.append(sent)
            else:
                failed += 1
        repaired = crud.requeue_cancelled_but_needed(session)
        in_broker = queue.broker_run_ids()
        cutoff = utcnow() - timedelta(seconds=settings.enqueue_grace_s)
        queued = session.scalars(select(Run.id).where(Run.state == RunState.queued, Run.created_at < cutoff)).all()
        just_requeued = {rid for rid, _ in lost + repaired}
        forgotten = [rid for rid in queued if rid not in in_broker and rid not in just_requeued]
        resent = crud.bump_enqueues(session, forgotten)
        unstored = crud.unstored_experiments(session, settings.enqueue_grace_s)
        session.commit()
    queue.enqueue(lost + repaired + resent)
    queue.store_later(unstored)
    return {"requeued_lost": len(lost), "failed_lost": failed, "resent_forgotten": len(resent),
            "requeued_cancelled": len(repaired), "resent_unstored": len(unstored)}
