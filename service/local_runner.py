"""``lobench run``: an ablation spec on this machine's processes, into a local database.

The same submission, job and analysis code as the service, with a process pool
in place of Celery: runs already done in the database are skipped, so an
interrupted ``lobench run`` resumes where it stopped.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Executor, ProcessPoolExecutor, wait
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass

from sqlalchemy import select

from lo_core.warmup import warm_up_once
from service import crud
from service.ablation import AblationSpec, expand
from service.core.config import Settings
from service.core.db import session_factory, upgrade
from service.jobs import add_missing_metrics
from service.models import ExperimentRun, Run, RunState

POLL_S = 0.5


@dataclass
class LocalResult:
    experiment_id: int
    runs: int
    already_known: int
    states: dict[str, int]
    #: the same spec was run before into this database: ``experiment_id`` is that experiment
    repeat: bool = False


def run_spec_locally(spec: AblationSpec, settings: Settings, workers: int = 1, show_progress: bool = True,
                pool: Executor | None = None) -> LocalResult:
    """Submit the spec to the local database and compute its pending runs, on ``pool`` if given (so
    several experiments share one set of worker processes) or on ``workers`` new processes."""
    upgrade(settings.database_url)
    planned = expand(spec, settings.max_runs)
    sessions = session_factory(settings.database_url)
    with sessions() as session:
        submission = crud.submit_experiment(session, spec, planned)
        experiment_id = submission.experiment.id
        pending = _pending_runs(session, experiment_id)
    if pending:
        with nullcontext(pool) if pool is not None else local_workers(settings, workers) as runners:
            _execute(pending, runners, sessions, show_progress)
    for run_id in submission.missing_metrics:  # from stored trajectories: milliseconds each
        add_missing_metrics(run_id, sessions)
    with sessions() as session:
        states = crud.progress_counts(session, experiment_id)
    return LocalResult(experiment_id, submission.runs, submission.already_known, states, submission.repeat)


@contextmanager
def local_workers(settings: Settings, workers: int) -> Iterator[Executor]:
    """``workers`` processes ready to compute runs, kernels compiled first."""
    warm_up_once()  # kernels compiled here, before the pool's processes load them
    # spawn, not fork: the parent has started Numba's and TBB's thread pools, which do not survive a fork
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_child_init, initargs=(settings.model_dump(),)) as pool:
        yield pool


def _pending_runs(session, experiment_id: int) -> list[tuple[int, str, int]]:
    """(id, label, scans) of the experiment's runs still to compute: queued ones, and ones a killed
    ``lobench run`` left running (nothing else runs against a local database)."""
    session.execute(
        Run.__table__.update()
        .where(Run.id.in_(select(ExperimentRun.run_id).where(ExperimentRun.experiment_id == experiment_id)),
               Run.state == RunState.running)
        .values(state=RunState.queued)
    )
    session.commit()
    rows = session.execute(
        select(Run.id, Run.pipeline, Run.sequence, Run.scans).join(ExperimentRun, ExperimentRun.run_id == Run.id)
        .where(ExperimentRun.experiment_id == experiment_id, Run.state == RunState.queued).distinct()
        .order_by(Run.id)
    ).all()
    return [(r.id, f"#{r.id} {r.pipeline} {r.sequence}", r.scans) for r in rows]


def _execute(pending, pool: Executor, sessions, show_progress: bool) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[state]}"),
               TimeElapsedColumn())
    with Progress(*columns, disable=not show_progress) as progress:
        overall = progress.add_task("[bold]all runs", total=len(pending), state="")
        bars = {rid: progress.add_task(label, total=scans, state="queued", visible=False)
                for rid, label, scans in pending}
        running = {pool.submit(_child_run, rid) for rid, _, _ in pending}
        while running:
            finished, running = wait(running, timeout=POLL_S, return_when=FIRST_COMPLETED)
            _refresh(progress, bars, sessions)
            for future in finished:
                future.result()  # a run's own failure is stored; only a broken service raises here
                progress.advance(overall)
        _refresh(progress, bars, sessions)


def _refresh(progress, bars: dict[int, int], sessions) -> None:
    with sessions() as session:
        rows = session.execute(select(Run.id, Run.state, Run.scans_done).where(Run.id.in_(list(bars)))).all()
    for rid, state, done in rows:
        state = RunState(state)
        # before its first scan a run opens its sequence: a twin renders then (once, cached), which takes a while
        shown = "opening the sequence" if state == RunState.running and done == 0 else state.value
        progress.update(bars[rid], completed=done, state=shown, visible=state == RunState.running)


_child_settings: Settings | None = None


def _child_init(settings: dict) -> None:
    global _child_settings
    _child_settings = Settings(**settings)


def _child_run(run_id: int) -> str:
    from service.jobs import execute_run

    return execute_run(run_id, sessions=session_factory(_child_settings.database_url), settings=_child_settings)
