"""The job function against a real database: claims once, completes once, records failures,
stops on cancel; submission deduplicates, also under concurrent submissions."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from sqlalchemy import func, select

from lo_core.catalogue import open_sequence
from lo_core.metrics import evaluate_metrics
from lo_core.run import compute_run
from service import crud
from service.ablation import expand, parse_spec
from service.core.config import Settings
from service.core.db import session_factory, upgrade
from service.jobs import execute_run, unpack_arrays
from service.models import Experiment, ExperimentRun, LeaderboardCell, Metric, Run, RunArtifacts, RunState

SEQ = "synthetic_short/forest_trail_atv_vlp16"
SPEC = {"name": "jobs", "sequences": [SEQ], "scans": 6, "metrics": ["ate_trans_m"],
        "grid": {"features.curvature": ["loam", "nn_eigen"]}}


@pytest.fixture(params=["sqlite", "postgresql"])
def db(request):
    url = request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "postgres_url")
    upgrade(url)
    return url


def submit(url, data=SPEC):
    spec = parse_spec(data)
    with session_factory(url)() as session:
        return crud.submit_experiment(session, spec, expand(spec, 100))


def settings(url, **kw):
    return Settings(**{"database_url": url, "heartbeat_s": 0.05, **kw})


def test_run_is_computed_stored_and_equal_to_a_direct_run(db):
    sub = submit(db)
    run_id = sub.to_enqueue[0][0]
    assert execute_run(run_id, session_factory(db), settings(db)) == "done"
    with session_factory(db)() as s:
        run = s.get(Run, run_id)
        assert run.state == RunState.done and run.scans_done == 6 and run.attempts == 1
        stored = {m.name: m.value for m in run.metrics}
        artifacts = s.get(RunArtifacts, run_id)
        # the run the queue gave first, whichever grid point that is (submission orders runs by key)
        planned = next(p for p in expand(parse_spec(SPEC), 100) if p.key == run.key)
        definition_spec = planned.definition.run_spec(scans=6)
    sequence = open_sequence(SEQ)
    direct, _ = compute_run(sequence, definition_spec)
    expected = evaluate_metrics(direct.trajectory, sequence.ground_truth())
    assert stored.keys() == expected.keys()
    for name, value in expected.items():
        assert (stored[name] is None and np.isnan(value)) or stored[name] == pytest.approx(value, rel=1e-9), name
    trajectory = unpack_arrays(artifacts.trajectory)
    np.testing.assert_array_equal(trajectory["stamps_ns"], direct.trajectory.stamps_ns)
    np.testing.assert_allclose(trajectory["poses"].reshape(-1, 3, 4), direct.trajectory.poses[:, :3, :], atol=1e-12)
    assert artifacts.header["sequence"] == SEQ
    assert len(unpack_arrays(artifacts.scans)["iterations"]) == 6


def test_second_delivery_and_second_completion_change_nothing(db):
    sub = submit(db)
    run_id = sub.to_enqueue[0][0]
    sessions = session_factory(db)
    assert execute_run(run_id, sessions, settings(db)) == "done"
    assert execute_run(run_id, sessions, settings(db)) == "skipped"
    with sessions() as s:
        run = s.get(Run, run_id)
        count = s.scalar(select(func.count()).select_from(Metric).where(Metric.run_id == run_id))
        # a late duplicate completion, as from a worker presumed dead: refused
        late = {"metrics": {"ate_trans_m": 9.9}, "header": {}, "trajectory": b"", "scan_table": b"", "scans": 6,
                "failed_scans": 0, "seconds": 1.0, "scan_median_ms": 1.0}
        assert not crud.complete_run(s, run_id, run.worker, late)
        assert s.scalar(select(func.count()).select_from(Metric).where(Metric.run_id == run_id)) == count
        assert s.get(Run, run_id).attempts == 1


def test_a_failing_run_is_recorded_and_its_neighbour_finishes(db):
    sub = submit(db)
    (bad, _), (good, _) = sub.to_enqueue
    sessions = session_factory(db)
    with sessions() as s:  # the data changed under the run: its recorded digest no longer matches
        s.get(Run, bad).sequence_digest = "0" * 64
        s.commit()
    assert execute_run(bad, sessions, settings(db)) == "failed"
    assert execute_run(good, sessions, settings(db)) == "done"
    with sessions() as s:
        failed = s.get(Run, bad)
        assert failed.state == RunState.failed and "data changed" in failed.error and failed.traceback
        assert s.get(Run, good).state == RunState.done


def test_cancel_stops_queued_and_running_runs(db):
    sub = submit(db)
    (first, _), (second, _) = sub.to_enqueue
    sessions = session_factory(db)

    def cancel_midway(done, total):
        if done == 2:
            with sessions() as s:
                crud.cancel_experiment(s, s.get(Experiment, sub.experiment.id))

    assert execute_run(first, sessions, settings(db), on_progress=cancel_midway) == "cancelled"
    assert execute_run(second, sessions, settings(db)) == "skipped"  # queued when cancelled: never starts
    with sessions() as s:
        assert s.get(Run, first).state == RunState.cancelled and s.get(Run, first).scans_done < 6
        assert s.get(Run, second).state == RunState.cancelled and s.get(Run, second).attempts == 0


def test_a_scan_longer_than_the_heartbeat_timeout_never_makes_a_live_run_look_lost(db):
    """Heartbeats come from a thread of their own. When they came between scans, a slow scan (or a
    setup hashing a large bag) outlasted the timeout: the reconciler queued the live run again and
    its result was discarded."""
    from service.reconcile import reconcile

    run_id = submit(db).to_enqueue[0][0]
    sessions = session_factory(db)
    config = settings(db, heartbeat_s=0.1, heartbeat_timeout_s=1.0)
    passes, beats = [], []

    def slow_scan(done, total):
        if done == 2:
            with sessions() as s:
                before = s.get(Run, run_id).heartbeat_at
            time.sleep(2.5)  # this scan takes 2.5 heartbeat timeouts
            with sessions() as s:
                beats.append(s.get(Run, run_id).heartbeat_at > before)
            passes.append(reconcile(sessions, config))

    assert execute_run(run_id, sessions, config, on_progress=slow_scan) == "done"
    assert beats == [True] and passes[0]["requeued_lost"] == 0
    with sessions() as s:
        run = s.get(Run, run_id)
        assert run.state == RunState.done and run.attempts == 1 and run.scans_done == 6


def test_cancelling_a_finished_experiment_leaves_it_finished(db):
    sub = submit(db)
    sessions = session_factory(db)
    for run_id, _ in sub.to_enqueue:
        assert execute_run(run_id, sessions, settings(db)) == "done"
    with sessions() as s:
        assert crud.cancel_experiment(s, s.get(Experiment, sub.experiment.id)) == 0
    with sessions() as s:
        assert s.get(Experiment, sub.experiment.id).cancelled is False
        assert {s.get(Run, rid).state for rid, _ in sub.to_enqueue} == {RunState.done}


def test_a_window_another_experiment_stored_never_fails_a_shared_run(db):
    """An older version let ``@1e400s`` through (stored as "infs"); a cancelled experiment asked for 3
    scans. Neither reaches the shared run: it is computed with the live experiments' windows."""
    first = submit(db, {**SPEC, "name": "live", "metrics": ["ate_trans_m", "rte_trans_m@4"]})
    sessions = session_factory(db)
    for name, metrics, cancelled in (("old", ["rte_trans_m@infs", "rte_trans_m@1e999"], False),
                                     ("gone", ["rte_trans_m@3"], True)):
        other = submit(db, {**SPEC, "name": name})
        with sessions() as s:
            experiment = s.get(Experiment, other.experiment.id)
            experiment.spec = {**experiment.spec, "metrics": metrics}  # as an older version stored it
            experiment.cancelled = cancelled
            s.commit()
    run_id = first.to_enqueue[0][0]
    assert execute_run(run_id, sessions, settings(db)) == "done"
    with sessions() as s:
        names = set(s.scalars(select(Metric.name).where(Metric.run_id == run_id)))
    assert "rte_trans_m@4" in names and "rte_trans_m@3" not in names and not any("inf" in n for n in names)


def test_a_window_asked_of_finished_runs_is_added_from_their_trajectories(db):
    """A later spec's new window is computed from the stored trajectories (it was reported done with
    null forever): once, counted once on the leaderboard, and never by recomputing the runs."""
    from service.jobs import add_missing_metrics

    first = submit(db)
    sessions = session_factory(db)
    for run_id, _ in first.to_enqueue:
        assert execute_run(run_id, sessions, settings(db)) == "done"
    later = submit(db, {**SPEC, "name": "later", "metrics": ["ate_trans_m", "rte_trans_m@4"]})
    runs = sorted(rid for rid, _ in first.to_enqueue)
    assert later.to_enqueue == [] and later.missing_metrics == runs
    assert submit(db, {**SPEC, "name": "same"}).missing_metrics == []  # nothing new asked: nothing to add
    assert [add_missing_metrics(rid, sessions) for rid in runs] == ["done", "done"]
    assert [add_missing_metrics(rid, sessions) for rid in runs] == ["skipped", "skipped"]
    assert submit(db, {**SPEC, "name": "again", "metrics": ["rte_trans_m@4"]}).missing_metrics == []

    sequence = open_sequence(SEQ)
    planned = {p.key: p for p in expand(parse_spec(SPEC), 10)}
    with sessions() as s:
        for run_id in runs:
            run = s.get(Run, run_id)
            assert run.attempts == 1
            direct, _ = compute_run(sequence, planned[run.key].definition.run_spec(6))
            expected = evaluate_metrics(direct.trajectory, sequence.ground_truth(), ["4"])["rte_trans_m@4"]
            stored = s.get(Metric, (run_id, "rte_trans_m@4")).value
            assert stored == pytest.approx(expected, rel=1e-12)
        cells = s.scalars(select(LeaderboardCell).where(LeaderboardCell.metric == "rte_trans_m@4")).all()
        assert sorted(c.count for c in cells) == [1, 1]


def test_resubmission_shares_runs_and_requeues_failures(db):
    first = submit(db)
    sessions = session_factory(db)
    with sessions() as s:
        run = s.get(Run, first.to_enqueue[0][0])
        run.state, run.error = RunState.failed, "boom"
        s.commit()
    again = submit(db)
    assert (again.runs, again.already_known) == (2, 2)
    assert [rid for rid, _ in again.to_enqueue] == [first.to_enqueue[0][0]]  # only the failed one goes back
    # the same spec is the same experiment, said so, not a second one listing the same runs
    assert again.repeat and again.experiment.id == first.experiment.id and not first.repeat
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(Run)) == 2
        assert s.get(Run, first.to_enqueue[0][0]).state == RunState.queued
        assert s.scalar(select(func.count()).select_from(Experiment)) == 1
        assert s.scalar(select(func.count()).select_from(ExperimentRun)) == 2
    renamed = submit(db, {**SPEC, "name": "renamed"})
    assert not renamed.repeat and renamed.experiment.id != first.experiment.id
    with sessions() as s:
        crud.cancel_experiment(s, s.get(Experiment, first.experiment.id))
    after_cancel = submit(db)  # a cancelled experiment stays cancelled: the spec starts a new one
    assert not after_cancel.repeat and after_cancel.experiment.id not in (first.experiment.id, renamed.experiment.id)


def test_the_databases_id_ranges_are_queue_id_ranges(postgres_url):
    """crud's SQL for ``queue.id_ranges`` (ids made ranges in PostgreSQL) against the Python one, on ids
    with gaps and interleaved enqueue numbers."""
    from sqlalchemy import create_engine, text

    from service import queue
    from service.crud import _ranges_of

    rng = np.random.default_rng(20)
    ids = np.unique(rng.integers(1, 400, 250))
    pairs = [(int(i), int(e)) for i, e in zip(ids, rng.choice([1, 1, 1, 2, 3], len(ids)))]
    values = ", ".join(f"({i}, {e})" for i, e in pairs)
    engine = create_engine(postgres_url)
    with engine.connect() as connection:
        got = connection.execute(text(_ranges_of(f"SELECT * FROM (VALUES {values}) AS v (id, enqueues)"))).all()
    engine.dispose()
    assert [list(r) for r in got] == queue.id_ranges(pairs) and len(got) > 20


def test_the_same_spec_naming_other_runs_is_a_new_experiment(db):
    """A spec's text equal to a live experiment's, whose runs are not that experiment's any more (a new
    algorithm version, a re-rendered twin: other run keys), starts a new experiment, and only the runs
    that changed are new."""
    first = submit(db)
    sessions = session_factory(db)
    with sessions() as s:
        s.get(Run, first.to_enqueue[0][0]).key = "an earlier version's run"
        s.commit()
    again = submit(db)
    assert not again.repeat and again.experiment.id != first.experiment.id
    assert (again.runs, again.already_known, len(again.to_enqueue)) == (2, 1, 1)
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(ExperimentRun)
                        .where(ExperimentRun.experiment_id == again.experiment.id)) == 2


def test_grid_points_of_one_configuration_are_two_members_of_one_run(db):
    """Two labels for the same settings are one run per sequence, listed under both grid points; the
    second sequence's runs stay apart."""
    spec = {**SPEC, "sequences": [SEQ, "synthetic_short/indoor_handheld_xt32"],
            "grid": {"curv": {"a": {"features.curvature": "nn_eigen"}, "b": {"features.curvature": "nn_eigen"},
                              "c": {"features.curvature": "loam"}}}}
    first = submit(db, spec)
    assert (first.runs, first.already_known, len(first.to_enqueue)) == (4, 0, 4)
    with session_factory(db)() as s:
        members = s.execute(select(ExperimentRun.variant, ExperimentRun.sequence, ExperimentRun.point, Run.sequence,
                                   Run.params).join(Run, Run.id == ExperimentRun.run_id)
                            .where(ExperimentRun.experiment_id == first.experiment.id)).all()
    assert sorted((v, seq) for v, seq, *_ in members) == sorted(
        (f"curv={label}", seq) for label in "abc" for seq in spec["sequences"])
    for variant, sequence, point, run_sequence, params in members:
        assert point == {"curv": variant.removeprefix("curv=")} and run_sequence == sequence
        assert params["features"]["curvature"] == ("loam" if variant == "curv=c" else "nn_eigen")
    again = submit(db, {**spec, "name": "again"})
    assert (again.runs, again.already_known, again.to_enqueue) == (4, 4, [])


def test_a_cancel_racing_a_submission_of_the_same_runs_waits_and_leaves_them_queued(postgres_url):
    """The cancel's "needed elsewhere" check could not see a submission not yet committed, and
    cancelled the newcomer's runs for good. Now a cancel waits for the submissions in flight."""
    upgrade(postgres_url)
    sessions = session_factory(postgres_url)
    first = submit(postgres_url)
    spec = parse_spec({**SPEC, "name": "newcomer"})
    newcomer = sessions()
    later = crud.record_experiment(newcomer, spec, expand(spec, 100))  # in flight: not committed yet
    cancelled = []

    def cancel_first():
        with sessions() as s:
            cancelled.append(crud.cancel_experiment(s, s.get(Experiment, first.experiment.id)))

    cancel = threading.Thread(target=cancel_first)
    cancel.start()
    cancel.join(timeout=1.0)
    assert cancel.is_alive() and cancelled == []  # it waits for the submission
    newcomer.commit()
    newcomer.close()
    cancel.join(timeout=30)
    assert cancelled == [0]
    with sessions() as s:
        assert s.get(Experiment, first.experiment.id).cancelled is True
        assert s.get(Experiment, later.experiment.id).cancelled is False
        assert {s.get(Run, rid).state for rid, _ in first.to_enqueue} == {RunState.queued}


def test_concurrent_submissions_make_one_set_of_runs(postgres_url):
    upgrade(postgres_url)
    barrier = threading.Barrier(4)
    results = []

    def client():
        barrier.wait()
        results.append(submit(postgres_url, {**SPEC, "grid": {"registration.max_iterations": list(range(1, 41))}}))

    threads = [threading.Thread(target=client) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with session_factory(postgres_url)() as s:
        assert s.scalar(select(func.count()).select_from(Run)) == 40
        experiments = s.scalar(select(func.count()).select_from(Experiment))
    # a submission that sees an earlier one committed is that experiment again; racing ones may each make one
    assert 1 <= experiments <= 4 and sum(not r.repeat for r in results) == experiments
    assert len({r.experiment.id for r in results}) == experiments
    assert sorted(len(r.to_enqueue) for r in results)[-1] <= 40
    assert sum(len(r.to_enqueue) for r in results) == 40  # every run is enqueued by exactly one submitter
    # and counted new by that one only: the others call it known (they all said 0 known, racing)
    assert sorted(r.runs - r.already_known for r in results) == sorted(len(r.to_enqueue) for r in results)
    assert all(r.runs == 40 for r in results)


def test_a_run_on_data_without_ground_truth_is_recorded_with_no_metrics(tmp_path):
    """Trajectory and scan table kept, metrics empty: a run without ground truth, not a failure."""
    import shutil
    from pathlib import Path

    from lo_core.config import PipelineConfig
    from lo_core.presets import load_preset
    from lo_core.run import NeedsGroundTruth, RunSpec
    from lo_core.sources.scan_folder import ScanFolderSequence
    from service.jobs import result_record

    data = Path(__file__).parent / "data" / "small_gicp"
    for k, name in enumerate(["target.ply", "source.ply"]):
        shutil.copy(data / name, tmp_path / f"{k:06d}.ply")
    (tmp_path / "times.txt").write_text("0.0\n0.1\n")
    sequence = ScanFolderSequence(tmp_path)
    with pytest.raises(NeedsGroundTruth, match="initialization.method = ground_truth"):
        compute_run(sequence, RunSpec())  # the default configuration's oracle, refused before any work
    config = PipelineConfig.from_overrides(load_preset("odometry"), {"dewarp.method": "none"})
    odometry, metrics = compute_run(sequence, RunSpec(config=config))
    assert metrics is None
    record = result_record(odometry, sequence)
    assert record["metrics"] == {} and record["scans"] == 2 and record["failed_scans"] == 0
    assert len(unpack_arrays(record["trajectory"])["stamps_ns"]) == 2
