"""The job: compute one stored run. Celery tasks and the local runner both call :func:`execute_run`.

A run's failure (bad data, a pipeline error) is recorded on the run and is not
an exception here; only trouble reaching the database escapes, so the caller
can retry it.
"""

from __future__ import annotations

import io
import logging
import os
import socket
import threading
import time
import traceback as tb
from collections.abc import Callable
from functools import lru_cache, partial

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from lo_core.metrics import RTE_METRICS, STANDARD_WINDOWS, evaluate_metrics, metric_name
from lo_core.odometry import OdometryResult
from lo_core.run import compute_run
from lo_core.sequence import Sequence
from lo_core.types import Trajectory
from service import crud
from service.configurations import ConfiguredPipeline
from service.core.config import Settings, get_settings
from service.core.db import session_factory as default_session_factory
from service.models import Metric, Run, RunArtifacts, RunState

#: how long a finished run keeps retrying its final write (result, failure, cancellation) while the database is away
RESULT_WRITE_PATIENCE_S = 300.0

log = logging.getLogger(__name__)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def execute_run(
    run_id: int,
    sessions: sessionmaker[Session] | None = None,
    settings: Settings | None = None,
    on_progress: Callable[[int, int], None] | None = None,
) -> str:
    """Claim, compute and store run ``run_id``; returns the state it ended in, or ``"skipped"``."""
    sessions = sessions or default_session_factory()
    settings = settings or get_settings()
    worker = worker_name()
    with sessions() as session:
        # read before the claim commits: once claimed, the database going away costs no attempt (the beats
        # and the result's write wait for it), so nothing after the claim may need it
        windows = STANDARD_WINDOWS + tuple(crud.requested_windows(session, run_id))
        run = crud.claim_run(session, run_id, worker)
    if run is None:
        return "skipped"  # done, cancelled, or claimed by another worker: a duplicate delivery
    store = partial(_store_with_patience, sessions, run_id, worker, settings.heartbeat_s)
    try:  # from the claim on, whatever goes wrong is the run's failure, recorded; never the task's
        # beats from the claim to the result, setup and every scan however slow included
        with _Heartbeat(sessions, run_id, worker, settings.heartbeat_s, on_progress) as beat:
            sequence = prepared_sequence(run.sequence)
            if sequence.digest() != run.sequence_digest:
                raise RuntimeError(f"{run.sequence}: its data changed since the run was submitted (digest differs)")
            spec = ConfiguredPipeline.of(run.pipeline, run.params).run_spec(scans=run.scans, threads=settings.threads,
                                                                    scan_timeout_s=settings.scan_timeout_s)
            odometry, _ = compute_run(sequence, spec, progress=beat, should_stop=beat.stopped, summary=False)
            result = None if beat.stop else result_record(odometry, sequence, windows)
    except OperationalError:
        raise
    except Exception as e:  # the run failed, not the service: record it and let the neighbours go on
        store(crud.fail_run, f"{type(e).__name__}: {e}", tb.format_exc())
        return "failed"
    if result is None:
        store(crud.finish_cancelled, len(odometry.reports))
        return "cancelled"
    store(crud.complete_run, result)
    try:  # a spec submitted while this run computed may ask for a window it was not computed with
        add_missing_metrics(run_id, sessions)
    except Exception:
        log.exception("run %d: its late metrics were not added", run_id)
    return "done"


def result_record(odometry: OdometryResult, sequence: Sequence, windows: tuple[str, ...] = STANDARD_WINDOWS) -> dict:
    timing = odometry.timing()
    return {
        # a sequence without ground truth gives a trajectory and no metrics: a run, not a failure
        "metrics": evaluate_metrics(odometry.trajectory, sequence.ground_truth(), windows)
        if sequence.has_ground_truth else {},
        "header": odometry.trajectory.metadata,
        "trajectory": pack_arrays(stamps_ns=odometry.trajectory.stamps_ns,
                                  poses=odometry.trajectory.poses[:, :3, :].reshape(-1, 12)),
        "scan_table": pack_arrays(**scan_columns(odometry)),
        "scans": len(odometry.reports),
        "failed_scans": odometry.failed_scans,
        "seconds": timing["total_seconds"],
        "scan_median_ms": timing["scan_median_ms"],
    }


def scan_columns(odometry: OdometryResult) -> dict[str, np.ndarray]:
    reports = odometry.reports
    kinds = sorted({k for r in reports for k in r.correspondences})
    columns = {
        "stamp_ns": np.array([r.stamp_ns for r in reports], dtype=np.int64),
        "ok": np.array([r.ok for r in reports], dtype=bool),
        "iterations": np.array([r.iterations for r in reports], dtype=np.int32),
        "condition": np.array([r.condition for r in reports], dtype=np.float64),
        "ms": np.array([r.seconds * 1000.0 for r in reports], dtype=np.float64),
    }
    for kind in kinds:
        columns[f"correspondences_{kind}"] = np.array([r.correspondences.get(kind, 0) for r in reports], dtype=np.int32)
    return columns


def pack_arrays(**arrays: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def unpack_arrays(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data)) as z:
        return {k: z[k] for k in z.files}


def stored_trajectory(artifacts: RunArtifacts) -> Trajectory:
    """The trajectory :func:`result_record` packed, with its header."""
    arrays = unpack_arrays(artifacts.trajectory)
    poses = np.tile(np.eye(4), (len(arrays["stamps_ns"]), 1, 1))
    poses[:, :3, :] = arrays["poses"].reshape(-1, 3, 4)
    return Trajectory(arrays["stamps_ns"], poses, dict(artifacts.header))


def add_missing_metrics(run_id: int, sessions: sessionmaker[Session] | None = None) -> str:
    """The RTE windows live experiments ask of a finished run that it was computed without (a spec
    submitted later, or while it ran), from its stored trajectory: no scan is processed again.
    Returns ``"done"``, or ``"skipped"`` when nothing is missing."""
    sessions = sessions or default_session_factory()
    with sessions() as session:
        run = session.get(Run, run_id)
        if run is None or run.state != RunState.done:
            return "skipped"
        have = set(session.scalars(select(Metric.name).where(Metric.run_id == run_id)))
        windows = [w for w in crud.requested_windows(session, run_id) if metric_name(RTE_METRICS[0], w) not in have]
        artifacts = session.get(RunArtifacts, run_id) if windows else None
        if artifacts is None:
            return "skipped"
        trajectory = stored_trajectory(artifacts)
    sequence = prepared_sequence(run.sequence)
    if not sequence.has_ground_truth or sequence.digest() != run.sequence_digest:
        return "skipped"  # no ground truth, or other data than the run was computed on
    metrics = evaluate_metrics(trajectory, sequence.ground_truth(), tuple(windows))
    with sessions() as session:
        crud.add_metrics(session, run_id, {k: v for k, v in metrics.items() if k not in have})
    return "done"


def store_experiment(experiment_id: int, sessions: sessionmaker[Session] | None = None) -> str:
    """The scheduler's job for an accepted experiment (``crud.accept_experiment``): store its runs, then put
    them on the queue. Only trouble reaching the database or broker escapes, for Celery to retry; a
    message for an experiment stored already, or being stored by another scheduler, changes nothing."""
    from service import queue

    with (sessions or default_session_factory())() as session:
        submission = crud.store_accepted(session, experiment_id, get_settings().max_runs)
    if submission is None:
        return "nothing to store"
    queue.enqueue(submission.to_enqueue)
    queue.enqueue_metrics(submission.missing_metrics)
    return f"stored {submission.runs} runs ({submission.already_known} known)"


def prepared_sequence(name: str) -> Sequence:
    """The catalogue sequence, with rendered scans cached on disk so no worker renders a sequence twice.

    The IMU factor graph is cached by lo_core itself (``lo_core.imu_graph``), in the same directory.
    """
    from lo_core.paths import cache_dir
    from lo_core.sources.scan_cache import CachedScans

    from lo_core.datasets import file_stamps

    sequence = _opened(name, file_stamps(name))
    return CachedScans(sequence, cache_dir()) if hasattr(sequence, "render") else sequence


@lru_cache(maxsize=32)
def _opened(name: str, file_stamps: tuple) -> Sequence:
    """Opened once per process, and again when its files change: a digest remembered from files since
    replaced would let a run compute on other data than the run was submitted with."""
    from lo_core.catalogue import open_sequence

    return open_sequence(name)


class _Heartbeat:
    """Beats from a thread of its own every ``period`` seconds while the job computes, recording the
    scans done: a slow setup (hashing a large bag) or one slow scan never makes a live run look lost.
    As the progress callback it only notes the count; before each scan :meth:`stopped` says whether
    to stop, so a cancelled run stops at its next scan rather than its next beat.

    The check before each scan reads on one autocommit session kept for the run (~0.2 ms; a fresh
    session costs ~1 ms in pool checkout and ping). While the database is unreachable only the beats
    try it, so a scan never waits on a dead connection.
    """

    def __init__(self, sessions, run_id: int, worker: str, period: float, on_progress=None):
        self.sessions, self.run_id, self.worker, self.period = sessions, run_id, worker, period
        self.on_progress = on_progress
        self.done = 0
        self.stop = False
        self.reachable = True
        self._still_mine = select(Run.id).where(Run.id == run_id, Run.state == RunState.running, Run.worker == worker)
        self._watch: Session | None = None
        self._finished = threading.Event()
        self._beats = threading.Thread(target=self._beat_every_period, name=f"heartbeat-run-{run_id}", daemon=True)

    def __enter__(self) -> _Heartbeat:
        self._beats.start()
        return self

    def __exit__(self, *exc) -> None:
        self._finished.set()
        # a beat stuck on an unreachable database must not hold the result back (the result's own write
        # retries until it lands): it is a daemon, and only ever beats a run still running as this worker's
        self._beats.join(timeout=1.0)
        self._close_watch()

    def __call__(self, done: int, total: int) -> None:
        self.done = done
        if self.on_progress:
            self.on_progress(done, total)

    def _beat_every_period(self) -> None:
        while not self._finished.wait(self.period):
            try:
                with self.sessions() as session:
                    if not crud.heartbeat(session, self.run_id, self.worker, self.done):
                        self.stop = True  # cancelled, or taken over after a presumed loss
                self.reachable = True
            except OperationalError:
                self.reachable = False  # a missed beat is not a failure; the run goes on and the next beat may land
            except Exception:  # never end the beats silently: a run without them looks lost
                log.exception("run %d: a heartbeat failed", self.run_id)

    def stopped(self) -> bool:
        if self.stop or not self.reachable:
            return self.stop
        try:
            if self._watch is None:
                self._watch = self.sessions()
                self._watch.connection(execution_options={"isolation_level": "AUTOCOMMIT"})
            self.stop = self._watch.scalar(self._still_mine) is None
        except OperationalError:
            self.reachable = False
            self._close_watch()
        return self.stop

    def _close_watch(self) -> None:
        if self._watch is not None:
            self._watch.close()
            self._watch = None


def _store_with_patience(sessions, run_id: int, worker: str, period: float, write: Callable, *args) -> None:
    """``write(session, run_id, worker, *args)``, retried while the database is unreachable, at least once a
    heartbeat period: the reconciler presumes a silent run lost after the heartbeat timeout, so what the run
    ended with must land soon after the database is back."""
    delay, deadline = min(0.5, period), time.monotonic() + RESULT_WRITE_PATIENCE_S
    while True:
        try:
            with sessions() as session:
                return write(session, run_id, worker, *args)
        except OperationalError as e:
            if time.monotonic() > deadline:
                raise
            reason = str(e.orig or e).strip().splitlines()[0]
            log.warning("run %d: not stored yet, the database is unreachable (%s); trying again in %.1f s",
                        run_id, reason, delay)
            time.sleep(delay)
            delay = min(delay * 2, period)
