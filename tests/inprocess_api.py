"""The API application in this process, on a given database, for tests that need no server process."""

from __future__ import annotations

import os
from contextlib import contextmanager


@contextmanager
def api_app(database_url: str, **settings: str):
    """``(create_app(), a valid token)`` on ``database_url`` (migrated here), with settings given as
    ``LOBENCH_<NAME>=value`` environment variables; the process' settings are restored afterwards."""
    from service.core.config import get_settings
    from service.core.db import session_factory, upgrade
    from service.core.security import create_token
    from service.main import create_app

    upgrade(database_url)
    with session_factory(database_url)() as session:
        token = create_token(session, "tests")[1]
    env = {"LOBENCH_DATABASE_URL": database_url, **{f"LOBENCH_{k.upper()}": v for k, v in settings.items()}}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    get_settings.cache_clear()
    try:
        yield create_app(), token
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        get_settings.cache_clear()
