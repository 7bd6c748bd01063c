"""Shared fixtures: simulated sequences rendered once per test session."""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

# Before anything reads the service's settings: this process's Celery client talks to the
# Redis database the tests own, never to a user's queue. Under ``pytest -n N`` (scripts/test.sh)
# each xdist worker owns a Redis database (14 is test_deployment's) and a Numba cache: two
# processes compiling the same kernel into one cache at once can corrupt it.
_XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
_WORKER_INDEX = int(_XDIST_WORKER.removeprefix("gw") or 0)
os.environ["LOBENCH_BROKER_URL"] = f"redis://127.0.0.1:6379/{(15, 13, 12, 11, 10, 9, 8, 7)[_WORKER_INDEX]}"
if _XDIST_WORKER:
    _numba_root = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "lobench", "numba")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(_numba_root, f"tests-{_XDIST_WORKER}")

import pytest  # noqa: E402

from lo_core.catalogue import open_sequence  # noqa: E402
from lo_core.sequence import Sequence  # noqa: E402


SMALL_GICP = Path(__file__).parent / "data" / "small_gicp"


@pytest.fixture(scope="session")
def pair_folder(tmp_path_factory) -> Path:
    """koide3/small_gicp's real 32-beam pair as a folder of scans: target then source, 0.1 s apart,
    so the second scan's pose is ``T_target_source.txt``. Read only: tests write elsewhere."""
    folder = tmp_path_factory.mktemp("small_gicp")
    shutil.copy(SMALL_GICP / "target.ply", folder / "000000.ply")
    shutil.copy(SMALL_GICP / "source.ply", folder / "000001.ply")
    (folder / "times.txt").write_text("0.0\n0.1\n")
    return folder


class RenderedSequence(Sequence):
    """A catalogue sequence whose first scans are rendered once and replayed."""

    def __init__(self, name: str, count: int):
        self.source = open_sequence(name)
        self.name, self.dataset = self.source.name, self.source.dataset
        self.lidar, self.imu_noise, self.imu_T_lidar = self.source.lidar, self.source.imu_noise, self.source.imu_T_lidar
        self._scans = list(self.source.scans(count))

    def scans(self, limit=None):
        return iter(self._scans[:limit])

    def scan_count(self):
        return len(self._scans)

    def ground_truth(self):
        return self.source.ground_truth()

    def imu(self):
        return self.source.imu()

    def digest(self):
        return f"{self.source.digest()}:{len(self._scans)}"


@lru_cache(maxsize=None)
def rendered(name: str, count: int) -> RenderedSequence:
    return RenderedSequence(name, count)



@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Keep the IMU-graph cache of the tests out of the user's ~/.cache."""
    path = tmp_path_factory.mktemp("lobench-cache")
    old = os.environ.get("LOBENCH_CACHE_DIR")
    os.environ["LOBENCH_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("LOBENCH_CACHE_DIR", None)
    else:
        os.environ["LOBENCH_CACHE_DIR"] = old


# --------------------------------------------------------------------------- real services
# PostgreSQL (trust auth) and Redis run on this machine; `.ci/run` starts them if they are down.

POSTGRES_ADMIN = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
REDIS_TEST_URL = os.environ["LOBENCH_BROKER_URL"]


@contextmanager
def scratch_database():
    """A fresh, empty PostgreSQL database (its URL yielded), dropped at the end."""
    import uuid

    import psycopg
    from sqlalchemy.engine import make_url

    from service.core.db import engine_for

    name = f"lobench_test_{uuid.uuid4().hex[:10]}"
    admin = "host=127.0.0.1 port=5432 user=postgres dbname=test"
    with psycopg.connect(admin, autocommit=True) as conn:
        conn.execute(f'CREATE DATABASE "{name}"')
    url = make_url(POSTGRES_ADMIN).set(database=name).render_as_string(hide_password=False)
    try:
        yield url
    finally:
        engine_for(url).dispose()
        with psycopg.connect(admin, autocommit=True) as conn:
            conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


@pytest.fixture
def postgres_url():
    """A fresh, empty PostgreSQL database for one test."""
    with scratch_database() as url:
        yield url


@pytest.fixture
def sqlite_url(tmp_path):
    return f"sqlite:///{tmp_path / 'lobench.db'}"


@pytest.fixture
def redis_url():
    """Redis database 15, emptied before and after the test."""
    import redis

    client = redis.Redis.from_url(REDIS_TEST_URL)
    client.flushdb()
    yield REDIS_TEST_URL
    client.flushdb()


# --------------------------------------------------------------------------- layers

#: A test module's layer, read from what it imports, so it cannot drift from the code: ``browser`` drives
#: Chromium, ``service`` imports the service, the workers or the helpers that start them, ``core`` only
#: lo_core. ``pytest -m core`` runs lo_core's tests alone, ``-m "not browser"`` all but the pages.
LAYERS = ("core", "service", "browser")
_SERVICE_IMPORTS = ("from service", "import service", "from worker", "import worker", "from tests.service_processes",
                    "from tests.faults", "from tests.inprocess_api", "from tests.test_report")


@lru_cache(maxsize=None)
def layer_of(path: Path) -> str:
    text = Path(path).read_text()
    if "playwright" in text:
        return "browser"
    if any(line.lstrip().startswith(_SERVICE_IMPORTS) for line in text.splitlines()):
        return "service"
    return "core"


def pytest_configure(config):
    for layer in LAYERS:
        config.addinivalue_line("markers", f"{layer}: a test of the {layer} layer (tests/conftest.py::layer_of)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        item.add_marker(layer_of(Path(item.fspath)))
