"""Alembic migrations upgrade and downgrade on both databases, and match the ORM models."""

from __future__ import annotations

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from service.core.db import downgrade, engine_for, upgrade
from service.models import Base

TABLES = {"experiments", "runs", "experiment_runs", "metrics", "run_artifacts", "api_tokens"}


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
