"""The core of bench/load.py: bounded in time and count, every answer but a 200 an error, loopback only."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import httpx
import pytest

from tests.inprocess_api import api_app

spec = importlib.util.spec_from_file_location("bench_load", Path(__file__).resolve().parents[1] / "bench" / "load.py")
load = sys.modules["bench_load"] = importlib.util.module_from_spec(spec)  # dataclasses look their module up
spec.loader.exec_module(load)

PATHS = {"leaderboard": "/api/v1/leaderboard?metric=ate_trans_m", "missing experiment": "/api/v1/experiments/999"}


def test_the_load_core_counts_answers_and_errors_within_its_bounds(postgres_url, redis_url):
    with api_app(postgres_url) as (app, _):
        timed = load.run_load("http://testserver", PATHS, clients=4, seconds=1.5, transport=httpx.ASGITransport(app))
        counted = load.run_load("http://testserver", PATHS, clients=4, seconds=30, max_requests=10,
                                transport=httpx.ASGITransport(app))
    assert 1.4 < timed.seconds < 5 and len(timed.latencies_ms["leaderboard"]) > 10
    assert timed.errors["leaderboard"] == 0 and not timed.latencies_ms["missing experiment"]
    # every client alternates the two paths: the 404s are about half of all requests, each an error
    assert abs(timed.errors["missing experiment"] - timed.requests / 2) <= 4
    assert "missing experiment: 404" in timed.error_samples[0]
    assert counted.requests == 10 and counted.seconds < 10
    # where the cap cuts each client's alternation is up to the scheduler: each of the 4 clients may end
    # one request into its pair, so the two paths differ by at most 2
    (leaderboard, first), (missing, second) = [row[1:3] for row in counted.rows("p")]
    assert (leaderboard, missing) == ("leaderboard", "missing experiment")
    assert first + second == 10 and abs(first - second) <= 2


@pytest.mark.parametrize("url", ["http://10.0.0.8:8000", "http://example.org", "http://192.168.1.2"])
def test_the_load_core_refuses_anything_but_loopback(url):
    with pytest.raises(SystemExit, match="only targets loopback"):
        load.run_load(url, PATHS, clients=1, seconds=1)
