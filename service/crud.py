"""Every query the service makes, in one place: the writes, then the reads the pages and the API share.

State changes are single conditional UPDATEs (``... WHERE state = 'queued'``),
so two workers, a reconciler and a cancel can race and the database decides:
a run is claimed once, and completed once.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from functools import partial

from sqlalchemy import delete, func, select, text, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from service.ablation import (ALGORITHM_VERSION, AblationSpec, Grid, PlannedRun, SpecError, parse_spec, prepare_grid,
                              scans_on)
from service.models import (
    Experiment,
    ExperimentRun,
    ExperimentState,
    LeaderboardCell,
    LeaderboardRun,
    Metric,
    ResultsVersion,
    Run,
    RunArtifacts,
    RunState,
    sequence_hash,
    utcnow,
)
from service.queue import id_ranges, runs_of


@dataclass
class Submission:
    experiment: Experiment
    #: distinct runs the spec names; for one the scheduler stores (``stored`` False), its grid points times
    #: sequences, before points with equal configurations are found to share runs
    runs: int
    #: of those, stored before (None until the scheduler has stored them)
    already_known: int | None
    #: the runs the caller must put on the queue, as ``[first id, last id, enqueue number]`` ranges of
    #: consecutive ids (``queue.id_ranges``): a spec's new runs are a few numbers however many they are
    enqueue_ranges: list[list[int]]
    #: finished runs stored without a window this spec asks for: their metrics are added from the
    #: stored trajectories (``service.jobs.add_missing_metrics``)
    missing_metrics: list[int]
    #: the spec was submitted before: ``experiment`` is that earlier, live experiment
    repeat: bool = False
    #: False: the experiment was accepted and the scheduler stores its runs (``store_accepted``)
    stored: bool = True

    @property
    def to_enqueue(self) -> list[tuple[int, int]]:
        """(run id, enqueue number) of each run to queue: the new ones first, then those queued again."""
        return runs_of(self.enqueue_ranges)


def _insert(session: Session, model):
    return postgresql.insert(model) if _is_postgresql(session) else sqlite.insert(model)


def submit_experiment(session: Session, spec: AblationSpec, planned: Iterable[PlannedRun],
                      runs_digest: str | None = None) -> Submission:
    """Record the experiment and its runs, and commit; identical runs already stored are shared, not repeated.

    Runs that failed or were cancelled before are queued again: submitting is how a user retries.
    ``runs_digest`` (``ablation.Grid.runs_digest``) is stored with a new experiment.
    """
    submission = record_experiment(session, spec, planned, runs_digest)
    session.commit()
    return submission


def record_experiment(session: Session, spec: AblationSpec, planned: Iterable[PlannedRun],
                      runs_digest: str | None = None) -> Submission:
    """:func:`submit_experiment`'s work in the session's transaction, for the caller to commit.

    On PostgreSQL the planned runs are streamed into the database as they come (``ablation.planned_runs``),
    so a large grid is never held whole; an error in a later grid point leaves the transaction to be rolled
    back. A spec equal to a live experiment's is that experiment again (its failed or cancelled runs queued
    again, as for any submission), not a second experiment with the same runs."""
    _hold_cancels_off(session)
    stored = spec.model_dump(mode="json")
    digest = spec_digest(stored)
    earlier = session.scalar(select(Experiment).where(Experiment.spec_digest == digest, Experiment.cancelled.is_(False),
                                                      Experiment.state == ExperimentState.stored)
                             .order_by(Experiment.id).limit(1))
    incoming = _merge_runs(session, planned)
    if earlier is not None and incoming.differs_from(earlier.id):
        earlier = None  # the same text names other runs now (its data or a pipeline's version changed)
    experiment = earlier or Experiment(name=spec.name, spec=stored, spec_digest=digest, runs_digest=runs_digest)
    if earlier is None:
        session.add(experiment)
        session.flush()
        incoming.add_members(experiment.id)
    missing = runs_missing_windows(session, experiment.id, spec_windows(experiment.spec))
    return Submission(experiment, incoming.runs, incoming.known, incoming.ranges, missing, repeat=earlier is not None)


def accept_experiment(session: Session, grid: Grid) -> Submission:
    """A checked grid (``Grid.check``) as an experiment whose runs the scheduler stores (:func:`store_accepted`),
    committed as ``storing``; or, if a live experiment has the same runs (``Grid.runs_digest``), that one,
    its failed or cancelled runs queued again. Nothing per run is written or read here."""
    _hold_cancels_off(session)
    earlier = session.scalar(select(Experiment).where(Experiment.runs_digest == grid.runs_digest,
                                                      Experiment.cancelled.is_(False),
                                                      Experiment.state != ExperimentState.failed)
                             .order_by(Experiment.id).limit(1))
    if earlier is not None:
        ranges = _requeue_failed_members(session, earlier.id)
        runs = session.scalar(select(func.count(func.distinct(ExperimentRun.run_id)))
                              .where(ExperimentRun.experiment_id == earlier.id))
        missing = runs_missing_windows(session, earlier.id, spec_windows(earlier.spec))
        session.commit()
        stored = earlier.state == ExperimentState.stored
        return Submission(earlier, runs if stored else grid.run_count, runs if stored else None, ranges, missing,
                          repeat=True, stored=stored)
    spec = grid.spec.model_dump(mode="json")
    experiment = Experiment(name=grid.spec.name, spec=spec, spec_digest=spec_digest(spec), runs_digest=grid.runs_digest,
                            state=ExperimentState.storing)
    session.add(experiment)
    session.commit()
    return Submission(experiment, grid.run_count, None, [], [], stored=False)


def store_accepted(session: Session, experiment_id: int, max_runs: int) -> Submission | None:
    """The scheduler's half of :func:`accept_experiment`: expand the experiment's spec, store its runs and
    members, make it ``stored`` and commit; what to queue is returned. None if it is not ``storing`` or
    another scheduler is storing it (its row is locked). A spec that no longer expands (a sequence
    removed since it was accepted) makes the experiment ``failed`` with the error, and stores nothing."""
    _hold_cancels_off(session)  # before the row: a cancel takes this lock, then the row
    experiment = session.scalar(select(Experiment).where(Experiment.id == experiment_id,
                                                         Experiment.state == ExperimentState.storing)
                                .with_for_update(skip_locked=True))
    if experiment is None:
        return None
    if experiment.cancelled:  # before its runs were stored: it has none, and none are queued for it
        experiment.state = ExperimentState.stored
        session.commit()
        return None
    try:
        grid = prepare_grid(parse_spec(experiment.spec), max_runs)
        incoming = _merge_runs(session, grid)
        incoming.add_members(experiment.id)
    except SpecError as e:
        session.rollback()
        session.execute(update(Experiment).where(Experiment.id == experiment_id,
                                                 Experiment.state == ExperimentState.storing)
                        .values(state=ExperimentState.failed, error=str(e)))
        session.commit()
        return None
    experiment.state, experiment.runs_digest = ExperimentState.stored, grid.runs_digest
    missing = runs_missing_windows(session, experiment.id, spec_windows(experiment.spec))
    session.commit()
    return Submission(experiment, incoming.runs, incoming.known, incoming.ranges, missing)


def unstored_experiments(session: Session, older_than_s: float, now: datetime | None = None) -> list[int]:
    """Experiments still ``storing`` a while after they were accepted and not being stored now (their rows
    not locked): their store message was lost. Locked until the caller's transaction ends."""
    cutoff = (now or utcnow()) - timedelta(seconds=older_than_s)
    return list(session.scalars(select(Experiment.id).where(Experiment.state == ExperimentState.storing,
                                                            Experiment.created_at < cutoff)
                                .with_for_update(skip_locked=True)))


@dataclass
class _MergedRuns:
    """Planned runs merged into ``runs``: how many distinct ones came and were known, the ranges to queue,
    and, for the experiment that names them, its members and whether another's are the same."""

    runs: int
    known: int
    ranges: list[list[int]]
    add_members: Callable[[int], None]
    differs_from: Callable[[int], bool]


def _merge_runs(session: Session, planned: Iterable[PlannedRun] | Grid) -> _MergedRuns:
    """The planned runs, or a grid's, merged into ``runs``. On PostgreSQL a grid judged by its sections is
    expanded by the database itself (:func:`_generate_incoming`); any other is streamed into it by COPY."""
    if isinstance(planned, Grid) and not (_is_postgresql(session) and planned.section_parts is not None):
        planned = planned.runs()
    if _is_postgresql(session):  # the run ids stay in the database: the members are joined to them there
        cursor = session.connection().connection.driver_connection.cursor()
        if isinstance(planned, Grid):
            _generate_incoming(cursor, planned)
        else:
            _copy_incoming(cursor, planned)
        runs, known, ranges = _merge_incoming_runs(cursor)
        return _MergedRuns(runs, known, ranges, partial(_join_incoming_members, cursor),
                           partial(_incoming_differs_from, cursor))
    keyed = [(p.key, p) for p in planned]  # a key hashes the whole configuration: compute it once
    unique = dict(keyed)
    ids, known, ranges = _store_by_executemany(session, unique)

    def add_members(experiment_id: int) -> None:
        session.execute(_insert(session, ExperimentRun), [
            dict(zip(_MEMBER_COLUMNS, (experiment_id, p.variant, p.sequence.name, p.point, ids[key])))
            for key, p in keyed])

    def differs_from(experiment_id: int) -> bool:
        return set(session.scalars(select(Run.key).join(ExperimentRun, ExperimentRun.run_id == Run.id)
                                   .where(ExperimentRun.experiment_id == experiment_id))) != unique.keys()

    return _MergedRuns(len(unique), known, ranges, add_members, differs_from)


def _requeue_failed_members(session: Session, experiment_id: int) -> list[list[int]]:
    """The experiment's failed or cancelled runs queued again, as ranges (PostgreSQL makes them itself)."""
    requeue = (f"UPDATE runs SET {_QUEUED_AGAIN} FROM experiment_runs m WHERE m.experiment_id = :experiment "
               "AND runs.id = m.run_id AND runs.state IN ('failed', 'cancelled') RETURNING runs.id, runs.enqueues")
    if _is_postgresql(session):
        return [list(r) for r in session.execute(text(_ranges_of(requeue)), {"experiment": experiment_id})]
    return id_ranges([tuple(r) for r in session.execute(text(requeue), {"experiment": experiment_id})])


def spec_digest(stored_spec: dict) -> str:
    """sha256 of a spec as stored (its canonical JSON): equal specs, equal digests."""
    return hashlib.sha256(json.dumps(stored_spec, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


_RUN_COLUMNS = ("key", "pipeline", "params", "config_key", "sequence", "dataset", "sequence_digest", "scans",
                "sequence_scans")
_MEMBER_COLUMNS = ("experiment_id", "variant", "sequence", "point", "run_id")


def _run_rows(unique: dict[str, PlannedRun]):
    """One tuple of ``_RUN_COLUMNS`` per run (params as their JSON text); a definition's config key is
    hashed once however many sequences share it."""
    config_keys: dict[int, str] = {}
    for key, p in unique.items():
        d = p.definition
        if id(d) not in config_keys:
            config_keys[id(d)] = d.config_key
        yield (key, d.pipeline, d.params_json, config_keys[id(d)], p.sequence.name, p.sequence.dataset,
               p.sequence.digest, p.scans, p.sequence.scan_count)


#: a planned run as COPY sends it: its key, its grid point and its run
_INCOMING_COLUMNS = ("key", "variant", "point", "sequence", "pipeline", "params", "config_key", "dataset",
                     "sequence_digest", "scans", "sequence_scans")
_INCOMING_TABLE = ("CREATE TEMP TABLE incoming (key varchar(64), variant varchar(500), point json, "
                   "sequence varchar(200), pipeline varchar(32), params json, config_key varchar(64), "
                   "dataset varchar(100), sequence_digest varchar(64), scans int, sequence_scans int) ON COMMIT DROP")


def _generate_incoming(cursor, grid: Grid) -> None:
    """PostgreSQL: ``incoming`` as :func:`_copy_incoming` fills it, made by the database from the grid's parts
    (``Grid.section_parts``): Python sends the axes' labels, each section's distinct JSON parts and the
    sequences, and one statement makes every grid point (a join of the axes), its configuration (its
    sections' parts joined), its label, its keys (``sha256()``, as ``ablation.run_key`` and
    ``ConfiguredPipeline.config_key`` hash) and its runs. Nothing per run is done in Python."""
    spec, parts = grid.spec, grid.section_parts
    cursor.execute(_INCOMING_TABLE)
    cursor.execute("CREATE TEMP TABLE grid_labels (axis int, choice int, label text) ON COMMIT DROP")
    cursor.execute("CREATE TEMP TABLE grid_parts (section int, choice text, part text) ON COMMIT DROP")
    cursor.execute("CREATE TEMP TABLE grid_sequences (name text, dataset text, digest text, scans int, "
                   "sequence_scans int) ON COMMIT DROP")
    with cursor.copy("COPY grid_labels FROM STDIN") as copy:
        for a, (_, variants) in enumerate(grid.axes):
            for i, label in enumerate(variants):
                copy.write_row((a, i, label))
    with cursor.copy("COPY grid_parts FROM STDIN") as copy:
        for section, (_, _, jsons) in enumerate(parts):
            for choice, part in jsons.items():
                copy.write_row((section, ",".join(map(str, choice)), part))
    with cursor.copy("COPY grid_sequences FROM STDIN") as copy:
        for seq in grid.identities:
            copy.write_row((seq.name, seq.dataset, seq.digest, scans_on(spec, seq), seq.scan_count))
    axes = [axis for axis, _ in grid.axes]
    joins = [f"JOIN grid_labels a{a} ON a{a}.axis = {a}" for a in range(len(axes))]
    for section, (_, axes_of, _) in enumerate(parts):
        choice = "concat_ws(',', " + ", ".join(f"a{a}.choice" for a in axes_of) + ")" if axes_of else "''"
        joins.append(f"JOIN grid_parts p{section} ON p{section}.section = {section} AND p{section}.choice = {choice}")
    params = " || ".join(f"%s || p{section}.part" for section in range(len(parts))) + " || '}'"
    params_args = [("{" if section == 0 else ",") + f'"{name}":' for section, (name, _, _) in enumerate(parts)]
    if axes:
        variant = "concat_ws(',', " + ", ".join(f"%s || a{a}.label" for a in range(len(axes))) + ")"
        point = "json_build_object(" + ", ".join(f"%s::text, a{a}.label" for a in range(len(axes))) + ")::text"
        label_args, point_args = [f"{axis}=" for axis in axes], axes
    else:
        variant, point, label_args, point_args = "'base'", "'{}'", [], []
    cursor.execute(
        f"WITH points AS (SELECT {variant} AS variant, {point} AS point, {params} AS params "
        f"FROM (SELECT 1) one {' '.join(joins)}) "
        f"INSERT INTO incoming ({', '.join(_INCOMING_COLUMNS)}) "
        "SELECT encode(sha256(convert_to(concat(%s::text, params, '|', q.name, '|', q.digest, '|', q.scans, '|', "
        "%s::text), 'UTF8')), 'hex'), variant, point::json, q.name, %s, params::json, "
        "encode(sha256(convert_to(%s || params, 'UTF8')), 'hex'), q.dataset, q.digest, q.scans, q.sequence_scans "
        "FROM points CROSS JOIN grid_sequences q",
        (*label_args, *point_args, *params_args, f"{spec.pipeline}|{grid.pipeline_version}|", ALGORITHM_VERSION,
         spec.pipeline, f"{spec.pipeline}|"))


def _copy_incoming(cursor, planned: Iterable[PlannedRun]) -> None:
    """PostgreSQL: the planned runs, as they come, into a temporary table by COPY (psycopg parses every
    multi-row VALUES batch afresh, COPY parses nothing: ~5x faster for 10,000 runs).

    Nothing per run stays in Python: a key met again (a grid point whose configuration another point
    has) is sent again and merged once by the database. A point's sequences come one after another: its
    configuration's key and its JSON are worked out once.
    """
    cursor.execute(_INCOMING_TABLE)
    definition = point = None
    with cursor.copy(f"COPY incoming ({', '.join(_INCOMING_COLUMNS)}) FROM STDIN") as copy:
        for p in planned:
            if p.definition is not definition:  # held, so identity cannot be a freed object's
                definition, config_key = p.definition, p.definition.config_key
            if p.point is not point:
                point, point_json = p.point, json.dumps(p.point)
            copy.write_row((p.key, p.variant, point_json, p.sequence.name, definition.pipeline, definition.params_json,
                            config_key, p.sequence.dataset, p.sequence.digest, p.scans, p.sequence.scan_count))


def _merge_incoming_runs(cursor) -> tuple[int, int, list[list[int]]]:
    """The incoming runs merged into ``runs`` by INSERT .. SELECT: (how many distinct runs came, how many
    were known, the ranges to queue: those created here, then failed or cancelled ones queued again).

    The merge goes in key order, so concurrent submissions of one spec lock the same rows in the same order
    and cannot deadlock; ON CONFLICT makes the later one wait for the earlier and create nothing, and
    RETURNING names only the rows created here. The ids become ranges in the database."""
    columns = ", ".join(_RUN_COLUMNS)
    cursor.execute("SELECT count(DISTINCT key) FROM incoming")
    (runs,) = cursor.fetchone()
    cursor.execute(_ranges_of(
        f"INSERT INTO runs ({columns}, algorithm_version, state, attempts, enqueues, scans_done, created_at) "
        f"SELECT DISTINCT ON (key) {columns}, %s, 'queued', 0, 1, 0, %s FROM incoming ORDER BY key "
        "ON CONFLICT (key) DO NOTHING RETURNING id, enqueues"), (_version(), utcnow()))
    created = [list(r) for r in cursor.fetchall()]
    # known: whatever this submission did not create, also when a concurrent one created it meanwhile
    known = runs - sum(last - first + 1 for first, last, _ in created)
    cursor.execute(_ranges_of(
        f"UPDATE runs SET {_QUEUED_AGAIN} FROM (SELECT DISTINCT key FROM incoming) incoming "
        "WHERE runs.key = incoming.key AND runs.state IN ('failed', 'cancelled') RETURNING runs.id, runs.enqueues"))
    return runs, known, created + [list(r) for r in cursor.fetchall()]


#: a failed or cancelled run queued again by a submission, as SQL (the SQLite store's UPDATE sets the same)
_QUEUED_AGAIN = ("state = 'queued', attempts = 0, enqueues = runs.enqueues + 1, error = NULL, traceback = NULL, "
                 "scans_done = 0, heartbeat_at = NULL")


def _ranges_of(returning_id_and_enqueues: str) -> str:
    """SQL of ``queue.id_ranges`` over the (id, enqueues) rows a statement returns: consecutive ids of one
    enqueue number are one island (an id less its row number is constant along one)."""
    return (f"WITH returned AS ({returning_id_and_enqueues}) "
            "SELECT min(id), max(id), enqueues FROM (SELECT id, enqueues, "
            "id - row_number() OVER (PARTITION BY enqueues ORDER BY id) AS island FROM returned) r "
            "GROUP BY enqueues, island ORDER BY 1")


def _incoming_differs_from(cursor, experiment_id: int) -> bool:
    """Whether the incoming runs are other than the experiment's (compared by key, in the database)."""
    members = "SELECT runs.key FROM experiment_runs m JOIN runs ON runs.id = m.run_id WHERE m.experiment_id = %s"
    cursor.execute(f"SELECT EXISTS (SELECT key FROM incoming EXCEPT {members}) "
                   f"OR EXISTS ({members} EXCEPT SELECT key FROM incoming)", (experiment_id, experiment_id))
    return cursor.fetchone()[0]


def _join_incoming_members(cursor, experiment_id: int) -> None:
    """The new experiment's members: every incoming row joined to its run's id, in the database."""
    cursor.execute(
        f"INSERT INTO experiment_runs ({', '.join(_MEMBER_COLUMNS)}) "
        "SELECT %s, m.variant, m.sequence, m.point, runs.id FROM incoming m JOIN runs USING (key)",
        (experiment_id,))


def _store_by_executemany(session: Session, unique: dict[str, PlannedRun]):
    """Any other database (SQLite): one cached INSERT statement executed over all new rows."""
    existing = _ids_by_key(session, list(unique))
    now, version = utcnow(), _version()
    rows = [
        {**dict(zip(_RUN_COLUMNS, row)), "params": unique[row[0]].definition.params, "algorithm_version": version,
         "state": RunState.queued, "attempts": 0, "enqueues": 1, "scans_done": 0, "created_at": now}
        for row in _run_rows(unique) if row[0] not in existing
    ]
    new_ids: list[int] = []
    if rows:
        # ON CONFLICT: a concurrent submission of the same runs wins the race harmlessly
        insert = _insert(session, Run).on_conflict_do_nothing(index_elements=["key"]).returning(Run.id)
        new_ids = list(session.scalars(insert, rows))
    retry = session.execute(
        update(Run).where(Run.id.in_(list(existing.values())), Run.state.in_([RunState.failed, RunState.cancelled]))
        .values(state=RunState.queued, attempts=0, enqueues=Run.enqueues + 1, error=None, traceback=None,
                scans_done=0, heartbeat_at=None).returning(Run.id, Run.enqueues)
    ).all() if existing else []
    known = len(unique) - len(new_ids)  # as for PostgreSQL: a concurrent submission's runs are known too
    ranges = id_ranges([(i, 1) for i in new_ids]) + id_ranges([tuple(r) for r in retry])
    return _ids_by_key(session, list(unique)), known, ranges


#: a PostgreSQL advisory lock: submissions hold it shared (side by side), a cancel exclusively, so a
#: cancel waits for the submissions in flight and sees every experiment that still needs a run; one
#: committed first is seen by the submission, which queues its cancelled runs again. (SQLite
#: transactions write one at a time anyway.)
_SUBMIT_OR_CANCEL = 0x6C6F62656E6368  # "lobench"


def _hold_cancels_off(session: Session) -> None:
    if _is_postgresql(session):
        session.execute(text("SELECT pg_advisory_xact_lock_shared(:key)"), {"key": _SUBMIT_OR_CANCEL})


def _hold_submissions_off(session: Session) -> None:
    if _is_postgresql(session):
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _SUBMIT_OR_CANCEL})


def _is_postgresql(session: Session) -> bool:
    return session.get_bind().dialect.name == "postgresql"


def claim_run(session: Session, run_id: int, worker: str) -> Run | None:
    """queued -> running for exactly one caller; None if the run is not queued (done, taken, cancelled)."""
    now = utcnow()
    claimed = session.execute(
        update(Run).where(Run.id == run_id, Run.state == RunState.queued)
        .values(state=RunState.running, attempts=Run.attempts + 1, worker=worker, started_at=now,
                heartbeat_at=now, scans_done=0)
    ).rowcount
    run = session.get(Run, run_id, populate_existing=True) if claimed else None
    session.commit()  # the last word: if the database goes away before it, the run was never claimed
    return run


def requested_windows(session: Session, run_id: int) -> list[str]:
    """RTE windows the live experiments sharing this run asked for, beyond the standard ones.

    A window this version cannot compute (stored by an older one that let it through) is left out:
    one experiment's metric never fails a run other experiments share."""
    specs = session.scalars(
        select(Experiment.spec).join(ExperimentRun, ExperimentRun.experiment_id == Experiment.id)
        .where(ExperimentRun.run_id == run_id, Experiment.cancelled.is_(False))
    ).all()
    return sorted(set().union(*(spec_windows(spec) for spec in specs)))


def spec_windows(spec: dict) -> set[str]:
    """The RTE windows a stored spec's metrics ask for beyond the standard ones, each as its label."""
    from lo_core.metrics import STANDARD_WINDOWS, parse_metric

    windows = set()
    for metric in spec.get("metrics", []):
        try:
            windows.add(parse_metric(metric)[1])
        except ValueError:
            continue
    return {w for w in windows if w is not None and w not in STANDARD_WINDOWS}


def runs_missing_windows(session: Session, experiment_id: int, windows: set[str]) -> list[int]:
    """The experiment's finished runs stored without the RTE metric of one of ``windows``."""
    from lo_core.metrics import RTE_METRICS, metric_name

    if not windows:
        return []
    names = [metric_name(RTE_METRICS[0], w) for w in sorted(windows)]
    members = select(ExperimentRun.run_id).where(ExperimentRun.experiment_id == experiment_id)
    complete = (select(Metric.run_id).where(Metric.run_id.in_(members), Metric.name.in_(names))
                .group_by(Metric.run_id).having(func.count() == len(names)))
    return list(session.scalars(select(Run.id).where(Run.id.in_(members), Run.state == RunState.done,
                                                     Run.id.not_in(complete)).order_by(Run.id)))


def add_metrics(session: Session, run_id: int, metrics: dict[str, float]) -> int:
    """Metrics computed after a run finished: each stored and counted on the leaderboard once, however
    many computed it. Returns how many were new."""
    if not metrics:
        return 0
    insert = _insert(session, Metric).on_conflict_do_nothing(index_elements=["run_id", "name"]).returning(Metric.name)
    added = set(session.scalars(insert, [{"run_id": run_id, "name": k, "value": _finite(v)} for k, v in metrics.items()]))
    if added:
        _add_to_leaderboard(session, session.get(Run, run_id), {k: metrics[k] for k in added}, completed=False)
        session.execute(update(ResultsVersion).values(version=ResultsVersion.version + 1))
    session.commit()
    return len(added)


def heartbeat(session: Session, run_id: int, worker: str, scans_done: int) -> bool:
    """Record progress; False when the run should stop (cancelled, or taken over after a presumed loss)."""
    alive = session.execute(
        update(Run).where(Run.id == run_id, Run.state == RunState.running, Run.worker == worker)
        .values(heartbeat_at=utcnow(), scans_done=scans_done)
    ).rowcount
    session.commit()
    return bool(alive)


def complete_run(session: Session, run_id: int, worker: str, result: dict) -> bool:
    """running -> done with metrics and artifacts, once: a second completion changes nothing."""
    done = session.execute(
        update(Run).where(Run.id == run_id, Run.state == RunState.running, Run.worker == worker)
        .values(state=RunState.done, finished_at=utcnow(), heartbeat_at=utcnow(), scans_done=result["scans"],
                failed_scans=result["failed_scans"], seconds=result["seconds"],
                scan_median_ms=result["scan_median_ms"], error=None, traceback=None)
    ).rowcount
    if not done:
        session.rollback()
        return False
    session.add_all(Metric(run_id=run_id, name=k, value=_finite(v)) for k, v in result["metrics"].items())
    session.add(RunArtifacts(run_id=run_id, header=result["header"], trajectory=result["trajectory"], scans=result["scan_table"]))
    _add_to_leaderboard(session, session.get(Run, run_id), result["metrics"], completed=True)
    session.execute(update(ResultsVersion).values(version=ResultsVersion.version + 1))
    session.commit()
    return True


def _add_to_leaderboard(session: Session, run: Run, metrics: dict[str, float], completed: bool) -> None:
    """The run's metrics into its configuration's cells, under its dataset group (a twin under the
    dataset it stands for, as the ablation tables group it: never every twin pooled as one) and on its
    board (:attr:`Run.scan_limit`). A cell counts each sequence once: a run just ``completed`` takes the
    place of an earlier run of the configuration on the sequence, whose values leave the cells; metrics
    added to a done run count only while it is the one counted."""
    from service.palette import dataset_group

    slot = {"config_key": run.config_key, "dataset": dataset_group(run.sequence, run.dataset),
            "scan_limit": run.scan_limit, "sequence": run.sequence}
    new = {name: value for name, value in metrics.items() if _finite(value) is not None}
    old: dict[str, float] = {}
    if completed:
        replaced = _count_for_slot(session, slot, run.id)
        if replaced is not None:
            old = dict(session.execute(select(Metric.name, Metric.value)
                                       .where(Metric.run_id == replaced, Metric.value.is_not(None))).all())
    elif _counted_in_slot(session, slot) != run.id:
        return
    _change_cells(session, run, slot, new, old)


def _change_cells(session: Session, run: Run, slot: dict, new: dict[str, float], old: dict[str, float]) -> None:
    """A slot's cells with the ``old`` run's values swapped for the ``new``."""
    entering = sequence_hash(slot["sequence"])  # leaving or entering a cell's set: XOR either way
    cells = [{"metric": name, "config_key": run.config_key, "dataset": slot["dataset"],
              "scan_limit": slot["scan_limit"], "pipeline": run.pipeline,
              "total": new.get(name, 0.0) - old.get(name, 0.0), "count": (name in new) - (name in old),
              "sequence_set": entering if (name in new) != (name in old) else 0}
             for name in sorted(new.keys() | old.keys())]
    if not cells:
        return
    insert = _insert(session, LeaderboardCell)
    here, there = LeaderboardCell.sequence_set, insert.excluded.sequence_set
    session.execute(
        insert.on_conflict_do_update(
            index_elements=["metric", "config_key", "dataset", "scan_limit"],
            set_={"total": LeaderboardCell.total + insert.excluded.total,
                  "count": LeaderboardCell.count + insert.excluded.count,
                  # XOR, written so both databases read it: SQLite has no XOR operator
                  "sequence_set": here.op("|")(there) - here.op("&")(there)},
        ),
        cells,
    )
    if old.keys() - new.keys():  # a metric the replaced run had and this one lacks may have emptied a cell
        session.execute(delete(LeaderboardCell).where(
            LeaderboardCell.config_key == run.config_key, LeaderboardCell.dataset == slot["dataset"],
            LeaderboardCell.scan_limit == slot["scan_limit"], LeaderboardCell.count <= 0))


def _slot_where(slot: dict) -> list:
    return [getattr(LeaderboardRun, column) == value for column, value in slot.items()]


def _count_for_slot(session: Session, slot: dict, run_id: int) -> int | None:
    """Make ``run_id`` the run counted in ``slot``; the run it replaces, if any. A concurrent completion in
    the same slot waits on the row (PostgreSQL) or the database (SQLite), so one replaces the other."""
    created = session.execute(_insert(session, LeaderboardRun).values(**slot, run_id=run_id)
                              .on_conflict_do_nothing().returning(LeaderboardRun.run_id)).first()
    if created is not None:
        return None
    replaced = _counted_in_slot(session, slot)
    session.execute(update(LeaderboardRun).where(*_slot_where(slot)).values(run_id=run_id))
    return replaced


def _counted_in_slot(session: Session, slot: dict) -> int | None:
    """The run ``slot`` counts, its row locked until the transaction ends (PostgreSQL)."""
    return session.scalar(select(LeaderboardRun.run_id).where(*_slot_where(slot)).with_for_update())


def fail_run(session: Session, run_id: int, worker: str, error: str, traceback: str | None = None) -> bool:
    failed = session.execute(
        update(Run).where(Run.id == run_id, Run.state == RunState.running, Run.worker == worker)
        .values(state=RunState.failed, finished_at=utcnow(), error=error[:5000], traceback=traceback)
    ).rowcount
    session.commit()
    return bool(failed)


def finish_cancelled(session: Session, run_id: int, worker: str, scans_done: int) -> None:
    session.execute(
        update(Run).where(Run.id == run_id, Run.state == RunState.running, Run.worker == worker)
        .values(state=RunState.cancelled, finished_at=utcnow(), scans_done=scans_done)
    )
    session.commit()


def cancel_experiment(session: Session, experiment: Experiment) -> int:
    """Cancel the experiment's unfinished runs that no other live experiment still needs. A finished
    experiment has nothing to cancel and stays as it is (not marked cancelled); one whose runs are not stored
    yet is marked, and the scheduler stores none (:func:`store_accepted`)."""
    _hold_submissions_off(session)
    mine = select(ExperimentRun.run_id).where(ExperimentRun.experiment_id == experiment.id)
    unfinished = session.scalar(select(func.count()).select_from(Run).where(
        Run.id.in_(mine), Run.state.in_([RunState.queued, RunState.running])))
    if not unfinished and experiment.state != ExperimentState.storing:
        return 0
    experiment.cancelled = True
    session.flush()
    needed_elsewhere = (
        select(ExperimentRun.run_id).join(Experiment, Experiment.id == ExperimentRun.experiment_id)
        .where(Experiment.id != experiment.id, Experiment.cancelled.is_(False))
    )
    count = session.execute(
        update(Run).where(Run.id.in_(mine), Run.id.not_in(needed_elsewhere),
                          Run.state.in_([RunState.queued, RunState.running]))
        .values(state=RunState.cancelled, finished_at=utcnow())
    ).rowcount
    session.commit()
    return count


def requeue_cancelled_but_needed(session: Session) -> list[tuple[int, int]]:
    """Cancelled runs that a live experiment includes (a cancel that raced a submission, before the
    two took turns): queued again. Returns (id, enqueues) to send."""
    live = (select(ExperimentRun.run_id).join(Experiment, Experiment.id == ExperimentRun.experiment_id)
            .where(Experiment.cancelled.is_(False)))
    rows = session.execute(
        update(Run).where(Run.state == RunState.cancelled, Run.id.in_(live))
        .values(state=RunState.queued, attempts=0, enqueues=Run.enqueues + 1, error=None, traceback=None,
                scans_done=0, heartbeat_at=None).returning(Run.id, Run.enqueues)
    ).all()
    session.commit()
    return [tuple(r) for r in rows]


def expired_runs(session: Session, timeout_s: float, now: datetime | None = None) -> list[Run]:
    cutoff = (now or utcnow()) - timedelta(seconds=timeout_s)
    return list(session.scalars(select(Run).where(Run.state == RunState.running, Run.heartbeat_at < cutoff)))


def requeue_lost(session: Session, run: Run, max_attempts: int) -> tuple[int, int] | None:
    """A run whose worker vanished: queued again, or failed after ``max_attempts``. Returns (id, enqueues) to send."""
    if run.attempts >= max_attempts:
        session.execute(
            update(Run).where(Run.id == run.id, Run.state == RunState.running, Run.heartbeat_at == run.heartbeat_at)
            .values(state=RunState.failed, finished_at=utcnow(),
                    error=f"worker lost {run.attempts} times (no heartbeat); giving up after {max_attempts} attempts")
        )
        session.commit()
        return None
    row = session.execute(
        update(Run).where(Run.id == run.id, Run.state == RunState.running, Run.heartbeat_at == run.heartbeat_at)
        .values(state=RunState.queued, worker=None, enqueues=Run.enqueues + 1).returning(Run.enqueues)
    ).first()
    session.commit()
    return (run.id, row[0]) if row else None


def bump_enqueues(session: Session, run_ids: list[int]) -> list[tuple[int, int]]:
    """Queued runs the broker lost: a new enqueue number each, so their stale messages are told apart."""
    if not run_ids:
        return []
    rows = session.execute(
        update(Run).where(Run.id.in_(run_ids), Run.state == RunState.queued)
        .values(enqueues=Run.enqueues + 1).returning(Run.id, Run.enqueues)
    ).all()
    session.commit()
    return [tuple(r) for r in rows]


# ----------------------------------------------------------------------- reads


def experiments_page(session: Session, limit: int, offset: int) -> tuple[int, list[Experiment]]:
    """How many experiments there are, and one page of them, newest first."""
    total = session.scalar(select(func.count()).select_from(Experiment))
    rows = session.scalars(select(Experiment).order_by(Experiment.id.desc()).limit(limit).offset(offset)).all()
    return total, list(rows)


def experiment_members(session: Session, experiment_id: int, limit: int | None = None,
                       offset: int = 0) -> list[tuple[str, str, Run]]:
    """(variant, sequence, run) of an experiment's runs, by variant and sequence: all, or a page of them."""
    return [tuple(r) for r in session.execute(
        select(ExperimentRun.variant, ExperimentRun.sequence, Run)
        .join(Run, Run.id == ExperimentRun.run_id)
        .where(ExperimentRun.experiment_id == experiment_id)
        .order_by(ExperimentRun.variant, ExperimentRun.sequence).limit(limit).offset(offset)
    ).all()]


def runs_by_id(session: Session, run_ids: set[int]) -> dict[int, Run]:
    if not run_ids:
        return {}
    return {r.id: r for r in session.scalars(select(Run).where(Run.id.in_(run_ids)))}


def valued_metric_names(session: Session, experiment_id: int) -> list[str]:
    """The metrics some run of the experiment has a value of (a 30 m window on a 20 m sequence has none)."""
    return list(session.scalars(
        select(Metric.name).distinct().join(ExperimentRun, ExperimentRun.run_id == Metric.run_id)
        .where(ExperimentRun.experiment_id == experiment_id, Metric.value.is_not(None))
    ).all())


def experiments_of_run(session: Session, run_id: int) -> list[tuple[int, str, str]]:
    """(experiment id, name, variant) of every experiment a run belongs to."""
    return [tuple(r) for r in session.execute(
        select(Experiment.id, Experiment.name, ExperimentRun.variant).join(ExperimentRun, ExperimentRun.experiment_id == Experiment.id)
        .where(ExperimentRun.run_id == run_id).order_by(Experiment.id)
    ).all()]


def progress_counts(session: Session, experiment_id: int) -> dict[str, int]:
    rows = session.execute(
        select(Run.state, func.count()).join(ExperimentRun, ExperimentRun.run_id == Run.id)
        .where(ExperimentRun.experiment_id == experiment_id).group_by(Run.state)
    ).all()
    counts = {s.value: 0 for s in RunState}
    for state, n in rows:
        counts[RunState(state).value] = n
    counts["total"] = sum(counts[s.value] for s in RunState)
    return counts


def _ids_by_key(session: Session, keys: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for chunk in _chunks(keys, 2000):
        out.update(session.execute(select(Run.key, Run.id).where(Run.key.in_(chunk))).all())
    return out


def _chunks(items: list, size: int):
    for i in range(0, len(items), size):
        yield items[i : i + size]


def _finite(value: float | None) -> float | None:
    import math

    return None if value is None or not math.isfinite(value) else float(value)


def _version() -> str:
    from lo_core import __version__

    return __version__
