"""Alembic migrations upgrade and downgrade on both databases, and match the ORM models."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from service.core.db import downgrade, engine_for, upgrade
from service.models import Base

TABLES = {"experiments", "runs", "experiment_runs", "metrics", "run_artifacts", "api_tokens", "leaderboard_cells",
          "leaderboard_runs", "results_version"}


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request):
    return request.getfixturevalue("sqlite_url" if request.param == "sqlite" else "postgres_url")


def tables(url: str) -> set[str]:
    return set(inspect(engine_for(url)).get_table_names()) - {"alembic_version"}


def test_upgrade_downgrade_upgrade(database_url):
    upgrade(database_url)
    assert tables(database_url) == TABLES
    downgrade(database_url, "base")
    assert tables(database_url) == set()
    upgrade(database_url)  # a second upgrade after a downgrade: nothing left behind (e.g. PostgreSQL enum types)
    assert tables(database_url) == TABLES


def test_migrations_match_the_models(database_url):
    upgrade(database_url)
    with engine_for(database_url).connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diff == []


def test_leaderboard_cells_are_backfilled_from_existing_results(sqlite_url):
    from sqlalchemy import text

    upgrade(sqlite_url, "0001")
    with engine_for(sqlite_url).begin() as c:
        c.execute(text(
            "INSERT INTO runs (id, key, pipeline, params, config_key, sequence, dataset, sequence_digest, scans, "
            "algorithm_version, state, attempts, enqueues, created_at, scans_done) VALUES "
            "(1, 'k1', 'lo_core', '{}', 'c', 's1', 'd', 'x', 5, 'v', 'done', 1, 1, '2026-01-01', 5), "
            "(2, 'k2', 'lo_core', '{}', 'c', 's2', 'd', 'x', 5, 'v', 'done', 1, 1, '2026-01-01', 5), "
            "(3, 'k3', 'lo_core', '{}', 'c', 's3', 'd', 'x', 5, 'v', 'failed', 1, 1, '2026-01-01', 5)"))
        c.execute(text("INSERT INTO metrics (run_id, name, value) VALUES (1, 'm', 1.0), (2, 'm', 3.0), (3, 'm', 9.0)"))
    upgrade(sqlite_url, "0002")
    with engine_for(sqlite_url).connect() as c:
        assert c.execute(text("SELECT metric, config_key, dataset, total, count FROM leaderboard_cells")).all() == [
            ("m", "c", "d", 4.0, 2)]


def test_experiments_stored_before_the_digest_get_it_and_are_found_again(sqlite_url):
    """Migration 0004: an experiment from before is found by the same spec submitted now."""
    import json

    from sqlalchemy import text

    from service import crud
    from service.ablation import expand, parse_spec
    from service.core.db import session_factory

    spec = parse_spec({"name": "old", "sequences": ["synthetic_short/forest_trail_atv_vlp16"], "scans": 4})
    stored = spec.model_dump(mode="json")
    upgrade(sqlite_url, "0003")
    with engine_for(sqlite_url).begin() as c:
        c.execute(text("INSERT INTO experiments (id, name, spec, created_at, cancelled) VALUES (7, 'old', :spec, "
                       "'2026-01-01', 0)"), {"spec": json.dumps(stored)})
    upgrade(sqlite_url)
    with engine_for(sqlite_url).connect() as c:
        assert c.execute(text("SELECT spec_digest FROM experiments WHERE id = 7")).scalar_one() == crud.spec_digest(stored)
    with session_factory(sqlite_url)() as s:  # it has no runs yet, so the same spec now names other runs
        assert crud.submit_experiment(s, spec, expand(spec, 10)).experiment.id != 7


def test_leaderboard_cells_are_regrouped_by_the_dataset_each_twin_stands_for(sqlite_url):
    """Migration 0005: cells that pooled every twin as synthetic_short are rebuilt per twin."""
    from sqlalchemy import text

    upgrade(sqlite_url, "0004")
    with engine_for(sqlite_url).begin() as c:
        c.execute(text(
            "INSERT INTO runs (id, key, pipeline, params, config_key, sequence, dataset, sequence_digest, scans, "
            "algorithm_version, state, attempts, enqueues, created_at, scans_done) VALUES "
            "(1, 'k1', 'lo_core', '{}', 'c', 'synthetic_short/campus_handheld_os1_64', 'synthetic_short', 'x', 5, "
            "'v', 'done', 1, 1, '2026-01-01', 5), "
            "(2, 'k2', 'lo_core', '{}', 'c', 'synthetic/campus_handheld_os1_64/2', 'synthetic', 'x', 5, "
            "'v', 'done', 1, 1, '2026-01-01', 5), "
            "(3, 'k3', 'lo_core', '{}', 'c', 'synthetic_short/forest_trail_atv_vlp16', 'synthetic_short', 'x', 5, "
            "'v', 'done', 1, 1, '2026-01-01', 5)"))
        c.execute(text("INSERT INTO metrics (run_id, name, value) VALUES (1, 'm', 1.0), (2, 'm', 3.0), (3, 'm', 9.0)"))
        c.execute(text("INSERT INTO leaderboard_cells VALUES ('m', 'c', 'synthetic_short', 'lo_core', 10.0, 2), "
                       "('m', 'c', 'synthetic', 'lo_core', 3.0, 1)"))
    upgrade(sqlite_url, "0005")
    with engine_for(sqlite_url).connect() as c:
        assert c.execute(text("SELECT metric, config_key, dataset, total, count FROM leaderboard_cells "
                              "ORDER BY dataset")).all() == [
            ("m", "c", "botanic_garden twin", 9.0, 1), ("m", "c", "newer_college_2020 twin", 4.0, 2)]
    downgrade(sqlite_url, "0004")
    with engine_for(sqlite_url).connect() as c:
        assert c.execute(text("SELECT dataset, total, count FROM leaderboard_cells ORDER BY dataset")).all() == [
            ("synthetic", 3.0, 1), ("synthetic_short", 10.0, 2)]



@pytest.mark.parametrize("dialect", ["sqlite", "postgresql"])
def test_cells_are_rekeyed_by_scan_limit_and_count_each_sequence_once(dialect, request):
    """Migration 0006: whole-sequence runs of sequences of different lengths share a cell (key 0), a run
    limited below its sequence's length keeps its limit, and of two runs of one configuration on one
    sequence only the later counts; the runs' metrics survive the new column."""
    from sqlalchemy import text

    from service.models import sequence_hash

    url = request.getfixturevalue("sqlite_url" if dialect == "sqlite" else "postgres_url")
    upgrade(url, "0005")
    rows = [  # id, sequence, digest, scans, finished, metric value
        (1, "real/a", "da", 100, "2026-01-01", 1.0), (2, "real/b", "db", 300, "2026-01-01", 3.0),
        (3, "real/b", "db", 50, "2026-01-01", 5.0),  # the first 50 scans of b (b is 300 long)
        (4, "real/a", "da2", 100, "2026-01-02", 7.0),  # a again, re-rendered and later: replaces run 1
    ]
    with engine_for(url).begin() as c:
        for run_id, sequence, digest, scans, finished, _ in rows:
            c.execute(text(
                "INSERT INTO runs (id, key, pipeline, params, config_key, sequence, dataset, sequence_digest, "
                "scans, algorithm_version, state, attempts, enqueues, created_at, finished_at, scans_done) VALUES "
                "(:id, :key, 'lo_core', '{}', 'c', :seq, 'real', :digest, :scans, 'v', 'done', 1, 1, "
                "'2026-01-01', :finished, :scans)"),
                {"id": run_id, "key": f"k{run_id}", "seq": sequence, "digest": digest, "scans": scans,
                 "finished": finished})
            c.execute(text("INSERT INTO metrics (run_id, name, value) VALUES (:id, 'm', :v)"),
                      {"id": run_id, "v": rows[run_id - 1][5]})
    upgrade(url)
    with engine_for(url).connect() as c:
        assert c.execute(text("SELECT id, sequence_scans FROM runs ORDER BY id")).all() == [
            (1, 100), (2, 300), (3, 300), (4, 100)]
        assert c.execute(text("SELECT scan_limit, sequence, run_id FROM leaderboard_runs "
                              "ORDER BY scan_limit, sequence")).all() == [(0, "real/a", 4), (0, "real/b", 2),
                                                                            (50, "real/b", 3)]
        assert c.execute(text("SELECT scan_limit, total, count FROM leaderboard_cells ORDER BY scan_limit")).all() == [
            (0, 10.0, 2), (50, 5.0, 1)]
        assert c.execute(text("SELECT sequence_set FROM leaderboard_cells WHERE scan_limit = 0")).scalar_one() == (
            sequence_hash("real/a") ^ sequence_hash("real/b"))
        assert c.execute(text("SELECT count(*) FROM metrics")).scalar_one() == 4
    downgrade(url, "0005")
    with engine_for(url).connect() as c:
        assert c.execute(text("SELECT scans, total, count FROM leaderboard_cells ORDER BY scans")).all() == [
            (50, 5.0, 1), (100, 8.0, 2), (300, 3.0, 1)]
        assert c.execute(text("SELECT count(*) FROM metrics")).scalar_one() == 4


def test_members_lose_their_per_row_foreign_key_checks_and_keep_their_rows(database_url):
    """Migration 0007 drops experiment_runs' two foreign keys (and only those), keeping every member;
    its downgrade puts them back."""
    from sqlalchemy import text

    upgrade(database_url, "0006")
    with engine_for(database_url).begin() as c:
        c.execute(text("INSERT INTO experiments (id, name, spec, created_at, cancelled) VALUES "
                       "(3, 'e', '{}', '2026-01-01', false)"))
        c.execute(text("INSERT INTO runs (id, key, pipeline, params, config_key, sequence, dataset, sequence_digest, "
                       "scans, sequence_scans, algorithm_version, state, attempts, enqueues, scans_done, created_at) "
                       "VALUES (5, 'k', 'lo_core', '{}', 'c', 's', 'd', 'g', 4, 4, 'v', 'queued', 0, 1, 0, '2026-01-01')"))
        c.execute(text("INSERT INTO experiment_runs VALUES (3, 'base', 's', '{}', 5)"))

    def foreign_keys() -> set[tuple[str, str]]:
        found = inspect(engine_for(database_url)).get_foreign_keys("experiment_runs")
        return {(fk["constrained_columns"][0], fk["referred_table"]) for fk in found}

    def members() -> list[tuple]:
        with engine_for(database_url).connect() as c:
            return [tuple(r) for r in c.execute(text("SELECT experiment_id, variant, sequence, run_id "
                                                     "FROM experiment_runs"))]

    assert foreign_keys() == {("experiment_id", "experiments"), ("run_id", "runs")}
    upgrade(database_url)
    engine_for.cache_clear()  # a fresh inspector: SQLite's table was rebuilt
    assert foreign_keys() == set() and members() == [(3, "base", "s", 5)]
    assert inspect(engine_for(database_url)).get_indexes("experiment_runs")[0]["column_names"] == ["run_id"]
    downgrade(database_url, "0006")
    engine_for.cache_clear()
    assert foreign_keys() == {("experiment_id", "experiments"), ("run_id", "runs")}
    assert members() == [(3, "base", "s", 5)]
