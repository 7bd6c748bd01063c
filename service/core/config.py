"""The service's one settings class: every knob, read from ``LOBENCH_*`` environment variables."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from lo_core.registry import SCAN_TIMEOUT_S

DEFAULT_HOME = Path("lobench-results")


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="LOBENCH_", extra="ignore")

    #: SQLite for one machine, PostgreSQL (postgresql+psycopg://...) when workers scale out
    database_url: str = f"sqlite:///{DEFAULT_HOME / 'lobench.db'}"
    broker_url: str = "redis://127.0.0.1:6379/0"
    #: a spec expanding to more runs than this is refused
    max_runs: int = Field(100_000, ge=1)
    #: a spec of up to this many runs is stored before the API answers; a larger one is answered once every
    #: grid point is checked, and the scheduler stores its runs (its experiment ``storing`` meanwhile)
    store_inline_runs: int = Field(2_000, ge=0)
    #: seconds between a running job's heartbeats
    heartbeat_s: float = Field(5.0, gt=0)
    #: a running run whose heartbeat is older than this is presumed lost
    heartbeat_timeout_s: float = Field(120.0, gt=0)
    #: a pipeline in a process of its own (evalio's compiled ones) that spends longer on one scan is
    #: stopped and its run failed. Heartbeats come from a thread of their own, so a hung scan would
    #: otherwise beat forever; the slowest honest scans seen are ~10 s (kiss-icp on the handheld twins)
    scan_timeout_s: float = Field(SCAN_TIMEOUT_S, gt=0)
    #: attempts before a repeatedly lost run is marked failed
    max_attempts: int = Field(3, ge=1)
    #: Redis redelivers an unacknowledged task after this; must exceed the longest run
    visibility_timeout_s: int = Field(6 * 3600, ge=60)
    #: seconds between reconciler passes
    reconcile_every_s: float = Field(30.0, gt=0)
    #: a queued run younger than this may still be on its way to the broker: not resent yet
    enqueue_grace_s: float = Field(60.0, gt=0)
    #: numba threads per run
    threads: int = Field(1, ge=1)
    #: reads need a token too (writes always do)
    read_token_required: bool = False
    cors_origins: list[str] = []
    #: request bodies above this are refused with 413 before they are parsed
    max_request_bytes: int = Field(1_000_000, ge=1024)
    #: processes `lobench serve` answers with (uvicorn workers); each keeps its own caches, checked
    #: against the database's results version at every request
    api_workers: int = Field(1, ge=1)


@lru_cache
def get_settings() -> Settings:
    return Settings()
