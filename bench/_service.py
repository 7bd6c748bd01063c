"""What the service benchmarks share: a throw-away PostgreSQL database, one Redis db, the real API in a
subprocess, a token, and the table printing. Not a benchmark itself (imported by ``service_submit.py``,
``leaderboard.py`` and ``workers_scaling.py``, which run as ``python bench/<script>.py``)."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
POSTGRES_ADMIN = "postgresql://postgres@127.0.0.1:5432/test"
REDIS_HOST = "redis://127.0.0.1:6379"
#: the Redis db the benchmarks may flush; nothing else uses it
BENCH_REDIS_DB = 13


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_average() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


@contextlib.contextmanager
def postgres_database(prefix: str = "lobench_bench") -> Iterator[str]:
    """A new, empty PostgreSQL database (SQLAlchemy URL), dropped afterwards even if connections linger."""
    import psycopg

    name = f"{prefix}_{uuid.uuid4().hex[:8]}"
    with psycopg.connect(POSTGRES_ADMIN, autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg://postgres@127.0.0.1:5432/{name}"
    finally:
        from service.core.db import engine_for

        engine_for.cache_clear()  # engines of this process would otherwise keep connections open
        with psycopg.connect(POSTGRES_ADMIN, autocommit=True) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def dispose_engine(url: str) -> None:
    from service.core.db import engine_for

    engine_for(url).dispose()


@contextlib.contextmanager
def redis_db(db: int = BENCH_REDIS_DB) -> Iterator[str]:
    """The benchmarks' own Redis db, flushed before and after (only that db)."""
    import redis

    url = f"{REDIS_HOST}/{db}"
    client = redis.Redis.from_url(url)
    client.flushdb()
    try:
        yield url
    finally:
        client.flushdb()
        client.close()


def service_env(database_url: str, broker_url: str, **extra: str) -> dict[str, str]:
    env = dict(os.environ, LOBENCH_DATABASE_URL=database_url, LOBENCH_BROKER_URL=broker_url,
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.update(extra)
    return env


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def api_server(env: dict[str, str], log_path: Path, timeout_s: float = 90.0, *serve_args: str) -> Iterator[str]:
    """``lobench serve`` (migrates first; ``serve_args`` added, e.g. ``--workers 2``) in a subprocess; yields
    its base URL once /health answers ok."""
    import httpx

    port = free_port()
    with open(log_path, "wb") as log_file:
        server = subprocess.Popen(["lobench", "serve", "--port", str(port), *serve_args], env=env, cwd=REPO,
                                  stdout=log_file, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                if server.poll() is not None:
                    raise RuntimeError(f"lobench serve exited with {server.returncode}; see {log_path}")
                try:
                    if httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError(f"lobench serve not healthy after {timeout_s:.0f} s; see {log_path}")
                time.sleep(0.2)
            yield url
        finally:
            stop(server)


@contextlib.contextmanager
def scheduler(env: dict[str, str], log_path: Path) -> Iterator[subprocess.Popen]:
    """A worker on the control queue only (``lobench worker --queues lobench.control``): it stores accepted
    specs' runs and publishes the submissions' runs onto the runs' queue."""
    with open(log_path, "wb") as log_file:
        worker = subprocess.Popen(["lobench", "worker", "--queues", "lobench.control", "--concurrency", "1"],
                                  env=env, cwd=REPO, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            yield worker
        finally:
            stop(worker)


def stop(process: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGTERM (uvicorn and Celery shut down cleanly on it), SIGKILL if it does not exit in time."""
    if process.poll() is not None:
        return
    process.terminate()
    try:
        process.wait(timeout_s)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def token_for(database_url: str) -> str:
    from service.core.db import session_factory
    from service.core.security import create_token

    with session_factory(database_url)() as session:
        return create_token(session, "benchmark")[1]


def submit_spec(client, url: str, token: str, body: dict) -> tuple[float, dict]:
    """POST /experiments; (seconds to the answer, the answer): 201 stored, or 202 accepted, its runs stored
    by the scheduler."""
    start = time.perf_counter()
    response = client.post(f"{url}/api/v1/experiments", json=body, headers={"Authorization": f"Bearer {token}"})
    elapsed = time.perf_counter() - start
    if response.status_code not in (201, 202):
        raise RuntimeError(f"submission refused ({response.status_code}): {response.text}")
    return elapsed, response.json()


def queue_length(broker_url: str) -> int:
    """Messages waiting in the lobench queue of that Redis db."""
    import redis

    from service.core.task_names import QUEUE

    client = redis.Redis.from_url(broker_url)
    try:
        return int(client.llen(QUEUE))
    finally:
        client.close()


_TICK = os.sysconf("SC_CLK_TCK")


def process_tree_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, with reaped children) of ``pid`` and every living descendant."""
    parents: dict[int, list[int]] = {}
    stats: dict[int, list[str]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                # the command name is in parentheses and may hold spaces: split after its closing one
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            stats[int(entry.name)] = fields
            parents.setdefault(int(fields[1]), []).append(int(entry.name))
    total, todo = 0.0, [pid]
    while todo:
        current = todo.pop()
        if current in stats:
            utime, stime, cutime, cstime = map(int, stats[current][11:15])
            total += (utime + stime + cutime + cstime) / _TICK
        todo.extend(parents.get(current, []))
    return total


def machine_busy_s() -> float:
    """CPU seconds the whole machine has spent busy (all cores, all processes) since boot."""
    values = list(map(int, Path("/proc/stat").read_text().splitlines()[0].split()[1:]))
    idle = values[3] + values[4]  # idle + iowait
    return (sum(values[:8]) - idle) / _TICK


def table(headers: list[str], rows: list[list]) -> str:
    """A markdown table (paste-able into docs/benchmarks.md), numbers right-aligned."""
    cells = [[str(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(headers)]
    line = lambda row: "| " + " | ".join(c.ljust(w) for c, w in zip(row, widths)) + " |"
    return "\n".join([line(headers), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, cells)])


def verdict(claim: str, holds: bool, measured: str) -> int:
    """Print the claim's verdict with what was measured; the script's exit code (1 when it fails)."""
    print(f"\nclaim '{claim}': {'HOLDS' if holds else 'FAILS'} ({measured})")
    return 0 if holds else 1
