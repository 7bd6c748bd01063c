"""Bad input over HTTP: what JSON or PostgreSQL cannot carry, shapes and sizes past the limits, bodies that
are not specs. Each is a 4xx JSON answer naming the field, and nothing is written.

(Spec rules themselves, field by field, are in test_ablation_spec.py; these are what only the HTTP
boundary sees: raw bytes, JSON's own limits, the database's, and the configured sizes.)
"""

from __future__ import annotations

import json

import pytest
from sqlalchemy import func, select
from starlette.testclient import TestClient

from service.ablation import MAX_DEPTH
from service.core.db import session_factory
from service.models import Experiment, Run
from tests.inprocess_api import api_app

SHORT = "synthetic_short/campus_handheld_os1_64"
MAX_RUNS = 20
MAX_REQUEST_BYTES = 64_000


def spec_json(**fields) -> str:
    return json.dumps({"name": "bad", "sequences": [SHORT], "scans": 5, **fields})


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


# (id, raw body, status, field, words in the message)
CASES = [
    # JSON has no NaN or Infinity, yet Python's parser takes them (and turns 1e999 into infinity)
    ("nan-in-grid", spec_json(grid={"registration.epsilon": [0.1, "NAN"]}).replace('"NAN"', "NaN"), 422,
     "grid.registration.epsilon.1", "finite number"),
    ("infinity-in-grid", spec_json(grid={"registration.max_correspondence_distance": ["INF"]}).replace('"INF"', "Infinity"),
     422, "grid.registration.max_correspondence_distance.0", "finite number"),
    ("1e999-in-base", spec_json(base={"registration": {"robust_scale": "BIG"}}).replace('"BIG"', "1e999"), 422,
     "base.registration.robust_scale", "finite number"),
    ("minus-infinity-as-scans", spec_json(scans="X").replace('"X"', "-Infinity"), 422, "scans", "finite number"),
    # PostgreSQL text cannot hold NUL
    ("nul-in-name", spec_json(name="a\u0000b"), 422, "name", "NUL"),
    ("nul-in-variant-label", spec_json(grid={"method": {"a\u0000": {"dewarp.method": "imu"}}}), 422,
     "grid.method.a\\0", "NUL"),
    ("nul-in-description", spec_json(description="\u0000"), 422, "description", "NUL"),
    # wrong types and shapes
    ("name-a-number", spec_json(name=5), 422, "name", "valid string"),
    ("sequences-a-string", spec_json(sequences=SHORT), 422, "sequences", "valid list"),
    ("grid-a-list", spec_json(grid=["dewarp.method"]), 422, "grid", "valid dictionary"),
    ("scans-a-word", spec_json(scans="ten"), 422, "scans", "integer"),
    ("scans-400-digits", spec_json(scans=10**400), 422, "scans", "less than or equal to 1000000"),
    ("metrics-a-string", spec_json(metrics="ate_trans_m"), 422, "metrics", "valid list"),
    # huge
    ("13-axes", spec_json(grid={f"axis{i}": {"a": {"dewarp.method": "none"}} for i in range(13)}), 422, "grid",
     "at most 12"),
    ("axis-of-1001-values", spec_json(grid={"registration.max_iterations": list(range(1, 1002))}), 422,
     "grid.registration.max_iterations", "at most 1000"),
    ("1001-sequences", spec_json(sequences=[SHORT] * 1001), 422, "sequences", "at most 1000"),
    ("description-of-5001", spec_json(description="x" * 5001), 422, "description", "at most 5000"),
    ("past-the-configured-run-limit", spec_json(sequences=["synthetic_short/*"], grid={"dewarp.method": ["none", "imu", "constant_velocity"]}),
     422, "grid", f"more than the limit of {MAX_RUNS}"),
    # nested past what any spec needs: the configuration code that reads it recurses
    ("deeply-nested-lists", spec_json(base={"x": "DEEP"}).replace('"DEEP"', nested(900)), 422,
     "base.x" + ".0" * (MAX_DEPTH - 1), f"nested more than {MAX_DEPTH} levels deep"),
    ("deeply-nested-mappings", spec_json(base={"x": "DEEP"}).replace('"DEEP"', '{"d": ' * 500 + "1" + "}" * 500),
     422, "base.x" + ".d" * (MAX_DEPTH - 1), f"nested more than {MAX_DEPTH} levels deep"),
    # what the database cannot hold, or two grid points it would store under one label
    # runs are stored as the grid is expanded: the first point's are already sent when the second fails
    ("a-later-grid-point-invalid", spec_json(grid={"registration.plane_fit": ["pca", "algebraic"]}), 422,
     "registration", "plane_fit 'algebraic' fits around source points"),
    ("variant-label-of-600", spec_json(grid={"features.curvature": {"x" * 600: "loam"}}), 422, "grid",
     "more than 500"),
    ("two-points-one-label", spec_json(grid={
        "a": {"x,b=y": {"registration.epsilon": 0.1}, "x": {"registration.epsilon": 0.2}},
        "b": {"z": {"registration.max_iterations": 3}, "y,b=z": {"registration.max_iterations": 4}}}), 422, "grid",
     "two grid points are labelled 'a=x,b=y,b=z'"),
    # not a spec at all
    ("nested-past-the-parser", '{"name": "bad", "base": ' + nested(30_000) + "}", 422, "body", "nested too deeply"),
    ("not-json", "name: bad", 422, "body", "not valid JSON: Expecting value (line 1, column 1)"),
    ("invalid-utf8", b'{"name": "\xff\xfe"}', 422, "body", "not UTF-8"),
    ("empty", b"", 422, "body", "a spec is required"),
    ("a-list", "[1, 2]", 422, "body", "a spec is a mapping of its fields"),
    ("null", "null", 422, "body", "not NoneType"),
    # JSON's parser keeps the last of two equal keys: half of what was written would run
    ("a-key-twice", '{"name": "bad", "sequences": ["%s"], "grid": {"dewarp.method": ["imu"]}, '
                    '"grid": {"features.curvature": ["loam"]}}' % SHORT, 422, "body", "the key 'grid' appears twice"),
]


@pytest.fixture
def api(postgres_url, redis_url):
    with api_app(postgres_url, max_runs=str(MAX_RUNS), max_request_bytes=str(MAX_REQUEST_BYTES)) as (app, token), \
            TestClient(app, raise_server_exceptions=False) as client:
        yield {"client": client, "db": postgres_url,
               "auth": {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}}


def count(db, model) -> int:
    with session_factory(db)() as session:
        return session.scalar(select(func.count()).select_from(model))


def wrongly_answered(api) -> list[str]:
    """The CASES not refused as they should be."""
    wrong = []
    for name, raw, status, field, words in CASES:
        assert len(raw) <= MAX_REQUEST_BYTES, name  # refused for what it holds, not for its size
        response = api["client"].post("/api/v1/experiments", content=raw, headers=api["auth"])
        body = response.json() if response.headers.get("content-type") == "application/json" else {}
        if (response.status_code, body.get("field")) != (status, field) or words not in body.get("message", ""):
            wrong.append(f"{name}: {response.status_code} {response.text[:200]}")
    return wrong


def test_every_bad_body_is_a_4xx_naming_its_field_and_writes_nothing(api):
    wrong = wrongly_answered(api)
    assert not wrong, "\n".join(wrong)
    assert count(api["db"], Experiment) == 0 and count(api["db"], Run) == 0


def test_a_spec_the_scheduler_would_store_is_refused_alike_before_it_is_accepted(postgres_url, redis_url):
    """Above LOBENCH_STORE_INLINE_RUNS the answer comes once the grid is checked (``Grid.check``), before any
    run is stored: every bad body gets the same answer, and no experiment is accepted."""
    with api_app(postgres_url, max_runs=str(MAX_RUNS), max_request_bytes=str(MAX_REQUEST_BYTES),
                 store_inline_runs="0") as (app, token), TestClient(app, raise_server_exceptions=False) as client:
        api = {"client": client, "auth": {"Authorization": f"Bearer {token}", "Content-Type": "application/json"}}
        wrong = wrongly_answered(api)
        assert not wrong, "\n".join(wrong)
        assert count(postgres_url, Experiment) == 0
        accepted = client.post("/api/v1/experiments", content=spec_json(grid={"registration.epsilon": [0.0, 0.5]}),
                               headers=api["auth"])
        assert accepted.status_code == 202, accepted.text
        assert accepted.json()["stored"] is False and count(postgres_url, Run) == 0


def test_a_valid_spec_still_goes_through(api):
    # the cases above are refused for their faults, not because the endpoint refuses everything
    response = api["client"].post("/api/v1/experiments", content=spec_json(grid={"registration.epsilon": [0.0, 0.5]}),
                                  headers=api["auth"])
    assert response.status_code == 201, response.text
    assert count(api["db"], Run) == 2


def test_a_yaml_body_is_read_as_lobench_run_reads_a_spec_file(api):
    """It gave an opaque JSON decode error; a repeated key is refused in YAML as in JSON."""
    headers = {**api["auth"], "Content-Type": "application/yaml"}
    text = f"name: yaml\nsequences: [{SHORT}]\nscans: 5\ngrid:\n  registration.epsilon: [0.0, 0.5]\n"
    twice = api["client"].post("/api/v1/experiments", content=text + "scans: 6\n", headers=headers)
    assert twice.status_code == 422, twice.text
    assert twice.json() == {"field": "body", "message": "line 6: the key 'scans' appears twice in one mapping"}
    assert count(api["db"], Run) == 0
    response = api["client"].post("/api/v1/experiments", content=text, headers=headers)
    assert response.status_code == 201, response.text
    assert count(api["db"], Run) == 2


def test_nul_in_the_address_is_refused_before_the_database(api):
    client = api["client"]
    for path, field in [("/api/v1/leaderboard?dataset=a%00b", "query.dataset"),
                        ("/api/v1/experiments/1/ablation?metric=ate_trans_m%00", "query.metric"),
                        ("/leaderboard?dataset=%00", "query.dataset")]:  # the dashboard goes through it too
        response = client.get(path)
        assert (response.status_code, response.json()) == (422, {"message": "NUL characters are not accepted",
                                                                 "field": field}), path


@pytest.mark.parametrize("path", ["/api/v1/experiments/2147483648", "/api/v1/runs/2147483648/scans",
                                  "/api/v1/experiments?offset=100000000000000000000",
                                  "/api/v1/leaderboard?offset=9223372036854775808",
                                  # the dashboard's pages too
                                  "/experiments/2147483648", "/runs/99999999999",
                                  "/leaderboard?offset=100000000000000000000", "/?offset=100000000000000000000"])
def test_numbers_past_the_columns_are_a_422_not_a_database_error(api, path):
    response = api["client"].get(path)
    assert response.status_code == 422, response.text
    assert "less than or equal to 2147483647" in response.json()["message"]


def test_bodies_past_the_configured_size_are_refused_before_they_are_read(api):
    client, auth = api["client"], api["auth"]
    small = spec_json(description="x" * 100)
    assert client.post("/api/v1/experiments", content=small, headers=auth).status_code == 201
    big = spec_json(description="x" * MAX_REQUEST_BYTES)
    declared = client.post("/api/v1/experiments", content=big, headers=auth)
    assert declared.status_code == 413 and declared.json()["message"] == f"request body larger than {MAX_REQUEST_BYTES} bytes"
    # without a Content-Length (chunked) it is cut off while streaming in
    streamed = client.post("/api/v1/experiments", content=(big[i:i + 4096].encode() for i in range(0, len(big), 4096)),
                           headers=auth)
    assert streamed.status_code == 413, streamed.text
    # before anything else: no token is looked at for it
    assert client.post("/api/v1/experiments", content=big, headers={"Content-Type": "application/json"}).status_code == 413
    assert count(api["db"], Experiment) == 1


def test_a_spec_object_with_many_keys_is_read_in_one_pass():
    """A body under the size limit can hold ~100,000 keys in one object; the repeated-key check once
    counted each key against all the others (60,000 keys: a minute of the API's CPU)."""
    from service.spec_text import SpecTextError, load_json

    many = {f"k{i}": i for i in range(100_000)}
    assert load_json(json.dumps(many)) == many
    twice = json.dumps(many)[:-1] + ', "k99999": 0, "k5": 1}'
    with pytest.raises(SpecTextError, match="the key 'k5' appears twice in one object"):
        load_json(twice)
