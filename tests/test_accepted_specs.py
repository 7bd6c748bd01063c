"""A spec above ``LOBENCH_STORE_INLINE_RUNS``: answered once every grid point is checked, its runs stored
by the scheduler (``lobench.store``), with real API and Celery processes on PostgreSQL and Redis; and
what can go wrong between the answer and the store (a lost message, a cancel, a vanished sequence, two
schedulers)."""

from __future__ import annotations

import json
from datetime import timedelta

import httpx
import pytest
import redis
from sqlalchemy import func, select, text

from service import crud, queue
from service.ablation import expand, parse_spec, prepare_grid
from service.core.config import Settings
from service.core.db import session_factory, upgrade
from service.core.task_names import CONTROL_QUEUE, STORE_TASK
from service.jobs import store_experiment
from service.models import Experiment, ExperimentRun, ExperimentState, Run, utcnow
from service.reconcile import reconcile
from tests.service_processes import api_server, lobench, process, service_env, wait_for

SEQUENCES = ["synthetic_short/forest_trail_atv_vlp16", "synthetic_short/indoor_handheld_xt32"]
#: 4 grid points x 2 sequences; points a and b have one configuration, so 4 distinct runs
SPEC = {"name": "accepted", "sequences": SEQUENCES, "scans": 5,
        "grid": {"registration.epsilon": [0.0, 0.5],
                 "curv": {"a": {"features.curvature": "nn_eigen"}, "b": {"features.curvature": "nn_eigen"}}}}


def store_messages(redis_url: str) -> list[str]:
    """The argsrepr of each ``lobench.store`` message waiting on the control queue."""
    raw = redis.Redis.from_url(redis_url).lrange(CONTROL_QUEUE, 0, -1)
    headers = [json.loads(item)["headers"] for item in raw]
    return [h["argsrepr"] for h in headers if h["task"] == STORE_TASK]


def test_a_large_spec_is_answered_before_its_runs_are_stored_and_the_scheduler_stores_them(postgres_url, redis_url,
                                                                                          tmp_path):
    env = service_env(postgres_url, redis_url, tmp_path / "cache", LOBENCH_STORE_INLINE_RUNS="2")
    with api_server(env, tmp_path / "api.log") as base:
        token = lobench("token", "create", "accepted", env=env).stdout.strip()
        auth = {"Authorization": f"Bearer {token}"}
        answer = httpx.post(f"{base}/api/v1/experiments", json=SPEC, headers=auth, timeout=60)
        assert answer.status_code == 202, answer.text
        accepted = answer.json()
        assert (accepted["runs"], accepted["already_known"], accepted["stored"]) == (8, None, False)
        page = httpx.get(f"{base}/api/v1/experiments/{accepted['id']}", timeout=10).json()
        assert page["state"] == "storing" and page["progress"]["total"] == 0 and page["runs"] == []
        assert store_messages(redis_url) == [f"[{accepted['id']}]"]

        with process(["worker", "--queues", "lobench.control", "--concurrency", "1"], env, tmp_path / "control.log"):
            stored = wait_for(lambda: (lambda p: p if p["state"] == "stored" else None)(
                httpx.get(f"{base}/api/v1/experiments/{accepted['id']}", timeout=10).json()), 120,
                "the scheduler to store the runs")
            # and publish them: a message per distinct run on the runs' queue, which no worker serves here
            ids = {r["run_id"] for r in stored["runs"]}
            wait_for(lambda: queue.broker_run_ids() == ids or None, 60, "the runs to be published")
        assert len(ids) == 4 and stored["progress"] == {**stored["progress"], "queued": 8, "total": 8}
        assert sorted((r["variant"], r["sequence"]) for r in stored["runs"]) == sorted(
            (p.variant, p.sequence.name) for p in expand(parse_spec(SPEC), 100))
        with session_factory(postgres_url)() as s:  # the runs the inline path would have stored
            assert set(s.scalars(select(Run.key))) == {p.key for p in expand(parse_spec(SPEC), 100)}

        again = httpx.post(f"{base}/api/v1/experiments", json=SPEC, headers=auth, timeout=60)
        assert again.status_code == 202, again.text
        assert again.json() == {"id": accepted["id"], "runs": 4, "already_known": 4, "repeat": True, "stored": True}


@pytest.fixture
def accepted(postgres_url, redis_url):
    """(sessions, settings, the id of an accepted experiment whose store message was never sent)."""
    upgrade(postgres_url)
    sessions = session_factory(postgres_url)
    with sessions() as s:
        submission = crud.accept_experiment(s, prepare_grid(parse_spec(SPEC), 100))
    assert not submission.stored and submission.enqueue_ranges == []
    return sessions, Settings(database_url=postgres_url, broker_url=redis_url), submission.experiment.id


def state_of(sessions, experiment_id: int) -> tuple[ExperimentState, str | None, int]:
    with sessions() as s:
        experiment = s.get(Experiment, experiment_id)
        members = s.scalar(select(func.count()).select_from(ExperimentRun)
                           .where(ExperimentRun.experiment_id == experiment_id))
        return experiment.state, experiment.error, members


def test_a_lost_store_message_is_sent_again_by_the_reconciler(accepted, redis_url):
    sessions, settings, experiment_id = accepted
    assert reconcile(sessions, settings)["resent_unstored"] == 0  # young: its message may be on its way
    with sessions() as s:
        s.get(Experiment, experiment_id).created_at = utcnow() - timedelta(minutes=5)
        s.commit()
    assert reconcile(sessions, settings)["resent_unstored"] == 1
    assert store_messages(redis_url) == [f"[{experiment_id}]"]
    assert store_experiment(experiment_id, sessions) == "stored 4 runs (0 known)"
    assert state_of(sessions, experiment_id) == (ExperimentState.stored, None, 8)
    assert queue.broker_run_ids() == set(range(1, 5))
    assert reconcile(sessions, settings)["resent_unstored"] == 0
    assert store_experiment(experiment_id, sessions) == "nothing to store"  # a duplicate message changes nothing


def test_an_experiment_being_stored_is_left_to_its_scheduler(accepted):
    sessions, settings, experiment_id = accepted
    with sessions() as s:
        s.get(Experiment, experiment_id).created_at = utcnow() - timedelta(minutes=5)
        s.commit()
    with sessions() as holder:  # another scheduler's store in progress: it holds the row
        holder.execute(text("SELECT id FROM experiments WHERE id = :id FOR UPDATE"), {"id": experiment_id})
        assert store_experiment(experiment_id, sessions) == "nothing to store"
        assert reconcile(sessions, settings)["resent_unstored"] == 0
    assert store_experiment(experiment_id, sessions) == "stored 4 runs (0 known)"


def test_an_experiment_cancelled_before_its_runs_are_stored_gets_none(accepted):
    sessions, _, experiment_id = accepted
    with sessions() as s:
        crud.cancel_experiment(s, s.get(Experiment, experiment_id))
    assert store_experiment(experiment_id, sessions) == "nothing to store"
    assert state_of(sessions, experiment_id) == (ExperimentState.stored, None, 0)
    with sessions() as s:
        assert s.get(Experiment, experiment_id).cancelled and s.scalar(select(func.count()).select_from(Run)) == 0
    assert queue.broker_run_ids() == set()


def test_a_spec_that_no_longer_expands_when_stored_fails_its_experiment_and_stores_nothing(accepted):
    sessions, _, experiment_id = accepted
    with sessions() as s:  # as if a dataset's files were removed between the answer and the store
        experiment = s.get(Experiment, experiment_id)
        experiment.spec = {**experiment.spec, "sequences": ["synthetic_short/no_such_twin"]}
        s.commit()
    assert store_experiment(experiment_id, sessions) == "nothing to store"
    state, error, members = state_of(sessions, experiment_id)
    assert (state, members) == (ExperimentState.failed, 0) and "synthetic_short/no_such_twin" in error
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(Run)) == 0


def test_the_dashboard_shows_an_experiment_storing_its_runs(postgres_url, redis_url):
    from starlette.testclient import TestClient

    from tests.inprocess_api import api_app

    with api_app(postgres_url, store_inline_runs="0") as (app, token), TestClient(app) as client:
        answer = client.post("/api/v1/experiments", json=SPEC, headers={"Authorization": f"Bearer {token}"})
        assert answer.status_code == 202, answer.text
        for page in (f"/experiments/{answer.json()['id']}", "/"):
            response = client.get(page)
            assert response.status_code == 200 and "storing its runs" in response.text, page


@pytest.mark.parametrize("database", ["sqlite", "postgresql"])
def test_an_accepted_spec_submitted_again_is_its_experiment_with_its_failed_runs_queued_again(database, request,
                                                                                             redis_url):
    url = request.getfixturevalue("sqlite_url" if database == "sqlite" else "postgres_url")
    upgrade(url)
    sessions = session_factory(url)
    with sessions() as s:
        first = crud.accept_experiment(s, prepare_grid(parse_spec(SPEC), 100))
    with sessions() as s:  # submitted again before the scheduler stored it: the same experiment, still storing
        early = crud.accept_experiment(s, prepare_grid(parse_spec(SPEC), 100))
    assert (early.experiment.id, early.repeat, early.stored, early.already_known) == (first.experiment.id, True,
                                                                                      False, None)
    with sessions() as s:
        stored = crud.store_accepted(s, first.experiment.id, 100)
    assert (stored.runs, stored.already_known, len(stored.to_enqueue)) == (4, 0, 4)
    failed = stored.to_enqueue[1][0]
    with sessions() as s:
        s.execute(text("UPDATE runs SET state = 'failed', error = 'boom' WHERE id = :id"), {"id": failed})
        s.commit()
    with sessions() as s:
        again = crud.accept_experiment(s, prepare_grid(parse_spec(SPEC), 100))
    assert (again.experiment.id, again.repeat, again.stored, again.runs, again.already_known) == (
        first.experiment.id, True, True, 4, 4)
    assert again.to_enqueue == [(failed, 2)]
    with sessions() as s:
        assert (s.get(Run, failed).state.value, s.get(Run, failed).error) == ("queued", None)


#: grids the database expands itself: axes of one field, labelled axes setting fields of several sections,
#: two axes setting one section, labels that are not ASCII, no axes at all, scans shorter than a sequence
GRIDS = [
    {},
    {"registration.epsilon": [0.0, -0.0, 0.3], "features.max_planar": [10, 50]},
    {"dewarp": {"none": {"dewarp.method": "none"}, "ïmu ✓": {"dewarp.method": "imu", "registration.epsilon": 0.5}},
     "registration.max_iterations": [5, 9], "registration.robust_scale": [0.1, 0.2]},
    {"curv": {"a": {"features.curvature": "nn_eigen"}, "b": {"features.curvature": "nn_eigen"}},
     "initialization.method": ["identity", "constant_velocity"], "preprocess.occlusion_threshold": [0.5, 0.9]},
]


@pytest.mark.parametrize("grid_axes", GRIDS, ids=["no-axes", "fields", "labelled", "shared-configurations"])
def test_the_database_expands_a_grid_into_the_runs_expanding_it_in_python_gives(grid_axes, postgres_url):
    """Every column of every planned run, keys and configuration JSON to the byte (the grid point's JSON as
    JSON), made by one SQL statement from the grid's section parts (``crud._generate_incoming``), equals
    what streaming the runs expanded in Python gives (``crud._copy_incoming``)."""
    upgrade(postgres_url)
    spec = parse_spec({"name": "g", "sequences": SEQUENCES, "scans": 100, "grid": grid_axes})
    grid = prepare_grid(spec, 1000)
    assert grid.section_parts is not None
    columns = ("key, variant, point::jsonb, sequence, pipeline, params::text, config_key, dataset, sequence_digest, "
               "scans, sequence_scans")
    with session_factory(postgres_url)() as s:
        cursor = s.connection().connection.driver_connection.cursor()
        crud._copy_incoming(cursor, grid.runs())
        cursor.execute("ALTER TABLE incoming RENAME TO streamed")
        crud._generate_incoming(cursor, grid)
        for one, other in (("incoming", "streamed"), ("streamed", "incoming")):
            cursor.execute(f"SELECT {columns} FROM {one} EXCEPT ALL SELECT {columns} FROM {other}")
            assert cursor.fetchall() == []
        cursor.execute("SELECT count(*), count(DISTINCT key), min(scans) FROM incoming")
        assert cursor.fetchone() == (grid.run_count, len({p.key for p in grid.runs()}), 100)
        s.rollback()


def test_a_grid_that_cannot_be_split_by_sections_is_stored_by_streaming_its_runs():
    """A ``pipeline`` axis: its points are built one by one, and stored by COPY, as before."""
    grid = prepare_grid(parse_spec({"name": "p", "sequences": SEQUENCES[:1], "scans": 5,
                                    "grid": {"method": {"lo": {"pipeline": "lo_core"},
                                                        "kiss": {"pipeline": "kiss_icp"}}}}), 10)
    assert grid.section_parts is None


def test_an_experiments_runs_are_listed_a_page_at_a_time(postgres_url, redis_url):
    """GET /experiments/{id} listed every run in one answer (about 12 s for 100,000)."""
    from starlette.testclient import TestClient

    from tests.inprocess_api import api_app

    with api_app(postgres_url) as (app, token), TestClient(app) as client:
        created = client.post("/api/v1/experiments", json=SPEC, headers={"Authorization": f"Bearer {token}"}).json()
        page = f"/api/v1/experiments/{created['id']}"
        whole = client.get(page).json()
        assert whole["progress"]["total"] == len(whole["runs"]) == 8
        pages = [client.get(page, params={"runs_limit": 3, "runs_offset": offset}).json()["runs"]
                 for offset in (0, 3, 6)]
        assert [len(p) for p in pages] == [3, 3, 2] and sum(pages, []) == whole["runs"]
        assert client.get(page, params={"runs_limit": 10_001}).status_code == 422
