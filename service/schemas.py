"""Request and response bodies of the HTTP API (the ORM models live in service.models)."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel


class ErrorBody(BaseModel):
    message: str
    field: str | None = None


class SubmissionOut(BaseModel):
    id: int
    #: distinct runs the spec names; while the scheduler stores them (``stored`` false), grid points times
    #: sequences (points with equal configurations share runs)
    runs: int
    #: of those, stored before; null until the scheduler has stored them
    already_known: int | None
    #: the same spec was submitted before: ``id`` is that experiment (its failed runs queued again)
    repeat: bool = False
    #: false: the spec was checked and accepted, and the scheduler stores its runs (the experiment's
    #: ``state`` is ``storing`` until then); specs above LOBENCH_STORE_INLINE_RUNS runs
    stored: bool = True


class Progress(BaseModel):
    queued: int
    running: int
    done: int
    failed: int
    cancelled: int
    total: int


class ExperimentOut(BaseModel):
    id: int
    name: str
    created_at: datetime
    cancelled: bool
    #: storing (accepted; the scheduler is storing its runs), stored, or failed (``error`` says why; no runs)
    state: str = "stored"
    error: str | None = None
    progress: Progress


class ExperimentRunOut(BaseModel):
    run_id: int
    variant: str
    sequence: str
    state: str
    scans_done: int
    scans: int
    attempts: int
    error: str | None


class ExperimentDetail(ExperimentOut):
    spec: dict
    runs: list[ExperimentRunOut]


class ExperimentPage(BaseModel):
    total: int
    items: list[ExperimentOut]


class RunOut(BaseModel):
    id: int
    key: str
    pipeline: str
    params: dict
    sequence: str
    dataset: str
    sequence_digest: str
    scans: int
    algorithm_version: str
    state: str
    attempts: int
    worker: str | None
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None
    scans_done: int
    failed_scans: int | None
    seconds: float | None
    scan_median_ms: float | None
    error: str | None
    traceback: str | None
    metrics: dict[str, float | None]


class CancelOut(BaseModel):
    id: int
    cancelled_runs: int


class Health(BaseModel):
    status: str
    database: bool
    broker: bool
