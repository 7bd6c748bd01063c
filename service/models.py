"""The database: experiments, the runs they share, and what each run produced.

A run is identified by ``Run.key``, the content hash of everything that
determines its result; the UNIQUE constraint on it is what makes an identical
run submitted twice (or by two experiments) computed once and shared.
"""

from __future__ import annotations

import enum
import hashlib
from datetime import datetime, timezone

from sqlalchemy import (
    JSON,
    BigInteger,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


class Base(DeclarativeBase):
    pass


class RunState(str, enum.Enum):
    queued = "queued"
    running = "running"
    done = "done"
    failed = "failed"
    cancelled = "cancelled"


class ExperimentState(str, enum.Enum):
    #: accepted, its runs being stored by the scheduler (a spec above ``LOBENCH_STORE_INLINE_RUNS`` runs)
    storing = "storing"
    stored = "stored"
    #: the scheduler could not store its runs (``Experiment.error`` says why); it has none
    failed = "failed"


class Experiment(Base):
    __tablename__ = "experiments"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    spec: Mapped[dict] = mapped_column(JSON)
    #: sha256 of the stored spec (service.crud.spec_digest): submitting it again finds this experiment
    spec_digest: Mapped[str | None] = mapped_column(String(64), index=True)
    #: ``ablation.Grid.runs_digest``: what its runs' keys are made of (None: stored before migration 0008)
    runs_digest: Mapped[str | None] = mapped_column(String(64), index=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    cancelled: Mapped[bool] = mapped_column(default=False)
    state: Mapped[ExperimentState] = mapped_column(Enum(ExperimentState, name="experiment_state"),
                                                   default=ExperimentState.stored, server_default="stored")
    error: Mapped[str | None] = mapped_column(Text)


class Run(Base):
    __tablename__ = "runs"

    id: Mapped[int] = mapped_column(primary_key=True)
    key: Mapped[str] = mapped_column(String(64), unique=True)
    pipeline: Mapped[str] = mapped_column(String(32))
    #: the pipeline's full parameters (lo_core: the whole PipelineConfig)
    params: Mapped[dict] = mapped_column(JSON)
    #: hash of (pipeline, params): runs with equal config_key are one leaderboard entry
    config_key: Mapped[str] = mapped_column(String(64), index=True)
    sequence: Mapped[str] = mapped_column(String(200))
    dataset: Mapped[str] = mapped_column(String(100))
    sequence_digest: Mapped[str] = mapped_column(String(64))
    #: scans the run computes: the spec's limit, or the whole sequence if that is shorter
    scans: Mapped[int] = mapped_column(Integer)
    #: the sequence's own length when the run was submitted
    sequence_scans: Mapped[int] = mapped_column(Integer)
    algorithm_version: Mapped[str] = mapped_column(String(64))

    state: Mapped[RunState] = mapped_column(Enum(RunState, name="run_state"), default=RunState.queued, index=True)
    attempts: Mapped[int] = mapped_column(default=0)
    #: bumped every time the run is (re)queued, so broker messages of older enqueues are recognised
    enqueues: Mapped[int] = mapped_column(default=0)
    worker: Mapped[str | None] = mapped_column(String(200))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    heartbeat_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    finished_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
    scans_done: Mapped[int] = mapped_column(default=0)
    failed_scans: Mapped[int | None] = mapped_column()
    seconds: Mapped[float | None] = mapped_column(Float)
    scan_median_ms: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)
    traceback: Mapped[str | None] = mapped_column(Text)

    metrics: Mapped[list[Metric]] = relationship(cascade="all, delete-orphan")

    @property
    def scan_limit(self) -> int:
        """The leaderboard board the run counts on: 0 for whole sequences, whatever their lengths (a limit
        of 2000 on an 1800-scan sequence and no limit are the same run), else its ``scans``, the first
        scans of a longer sequence."""
        return 0 if self.scans >= self.sequence_scans else self.scans


class ExperimentRun(Base):
    """One grid point of an experiment on one sequence, and the (possibly shared) run computing it.

    ``experiment_id`` and ``run_id`` name an experiment and a run without foreign keys: PostgreSQL checks
    those row by row, which took 70% of a large submission's member insert, and a member is only ever
    written by the join to its run in the transaction creating its experiment (``crud.record_experiment``;
    migration 0007). Nothing deletes runs or experiments.
    """

    __tablename__ = "experiment_runs"

    experiment_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    variant: Mapped[str] = mapped_column(String(500), primary_key=True)  # ablation.MAX_VARIANT_CHARS
    sequence: Mapped[str] = mapped_column(String(200), primary_key=True)
    #: axis -> label of this grid point
    point: Mapped[dict] = mapped_column(JSON)
    run_id: Mapped[int] = mapped_column(Integer, index=True)


class Metric(Base):
    __tablename__ = "metrics"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    #: e.g. ``ate_trans_m`` or ``rte_trans_m@10s``
    name: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[float | None] = mapped_column(Float)

    __table_args__ = (Index("ix_metrics_name_run", "name", "run_id", "value"),)


class LeaderboardRun(Base):
    """The one run a configuration's cell counts for a sequence on one board (:attr:`Run.scan_limit`):
    the latest completed.

    Recomputing a sequence (a new algorithm version, a re-rendered twin, a changed file) makes a second
    run of the same configuration on it; the cell then swaps the old run's values for the new ones
    instead of counting the sequence twice.
    """

    __tablename__ = "leaderboard_runs"

    config_key: Mapped[str] = mapped_column(String(64), primary_key=True)
    dataset: Mapped[str] = mapped_column(String(100), primary_key=True)
    scan_limit: Mapped[int] = mapped_column(Integer, primary_key=True)
    sequence: Mapped[str] = mapped_column(String(200), primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id"))


class LeaderboardCell(Base):
    """Sum and count of one metric over the counted runs (:class:`LeaderboardRun`) of one configuration on
    one dataset group (``service.palette.dataset_group``: a real dataset, or ``<dataset> twin`` for its
    twin) at one scan limit.

    Kept up to date by the run's completion, in the same transaction, so the leaderboard reads
    one row per (configuration, dataset) instead of aggregating every run's metrics on each request.
    """

    __tablename__ = "leaderboard_cells"

    metric: Mapped[str] = mapped_column(String(64), primary_key=True)
    config_key: Mapped[str] = mapped_column(String(64), primary_key=True)
    dataset: Mapped[str] = mapped_column(String(100), primary_key=True)
    #: :attr:`Run.scan_limit`: 0 for whole sequences of any length, N for the first N scans of longer ones
    scan_limit: Mapped[int] = mapped_column(Integer, primary_key=True)
    pipeline: Mapped[str] = mapped_column(String(32))
    total: Mapped[float] = mapped_column(Float)
    count: Mapped[int] = mapped_column(Integer)
    #: which sequences the cell counts: the XOR of their :func:`sequence_hash` es, kept as runs come and
    #: go (XOR undoes itself), so cells over the same set have the same value and are ranked together
    sequence_set: Mapped[int] = mapped_column(BigInteger)


def sequence_hash(sequence: str) -> int:
    """63 bits of the name's sha256: a sequence's part of :attr:`LeaderboardCell.sequence_set` (non-negative,
    so a bigint holds any XOR of them; two sets collide with probability 2^-63)."""
    return int.from_bytes(hashlib.sha256(sequence.encode()).digest()[:8], "big") >> 1


class ResultsVersion(Base):
    """One row counting run completions: what a cached leaderboard compares to know it is stale."""

    __tablename__ = "results_version"

    id: Mapped[int] = mapped_column(primary_key=True)
    version: Mapped[int] = mapped_column(BigInteger)


class RunArtifacts(Base):
    """The estimated trajectory and per-scan diagnostics, as compressed column arrays (npz)."""

    __tablename__ = "run_artifacts"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    header: Mapped[dict] = mapped_column(JSON)
    trajectory: Mapped[bytes] = mapped_column(LargeBinary)
    scans: Mapped[bytes] = mapped_column(LargeBinary)


class ApiToken(Base):
    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100))
    #: sha256 of the token; the token itself is shown once and never stored
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(12))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    revoked_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True))
