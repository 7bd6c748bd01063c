"""Security: a token guards every write (random, shown once, stored hashed, revocable), reads too when the
setting says so; clients name sequences from the catalogue only, so no path of theirs reaches the
filesystem; CORS is closed unless origins are configured; no token or database password reaches a log or
an error body, also while the database is down.
"""

from __future__ import annotations

import hashlib
import re
import sys
import uuid
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
from sqlalchemy import text
from sqlalchemy.engine import make_url
from starlette.testclient import TestClient

from service.core.db import session_factory
from service.core.security import create_token, revoke_token
from service.web.routes import router as dashboard_router
from tests.inprocess_api import api_app
from tests.service_processes import (
    api_server,
    free_port,
    lobench,
    process,
    service_env,
    wait_for,
)

SHORT = "synthetic_short/campus_handheld_os1_64"
SPEC = {"name": "security", "sequences": [SHORT], "scans": 5}


@pytest.fixture
def api(postgres_url, redis_url):
    with api_app(postgres_url) as (app, token), TestClient(app, raise_server_exceptions=False) as client:
        yield {"client": client, "db": postgres_url, "token": token,
               "auth": {"Authorization": f"Bearer {token}"}}


def concrete(path: str) -> str:
    return re.sub(r"\{[^}]+\}", "1", path)


def routes(client, writes: bool) -> set[tuple[str, str]]:
    """(method, path) of every operation: the API's from its OpenAPI document, the dashboard's
    (kept out of that document) from its router."""
    document = client.get("/api/v1/openapi.json").json()
    every = {(method.upper(), path) for path, operations in document["paths"].items() for method in operations}
    every |= {(method, route.path) for route in dashboard_router.routes for method in route.methods}
    return {(m, p) for m, p in every if (m not in ("GET", "HEAD")) == writes}


# --------------------------------------------------------------------------- tokens


def test_every_write_endpoint_refuses_a_missing_wrong_malformed_or_revoked_token(api):
    client = api["client"]
    writes = routes(client, writes=True)
    assert {("POST", "/api/v1/experiments"), ("POST", "/api/v1/experiments/{experiment_id}/cancel")} <= writes
    with session_factory(api["db"])() as session:
        row, revoked = create_token(session, "revoked")
        revoke_token(session, row.id)
    token = api["token"]
    refused = [{}, {"Authorization": "Bearer lob_not-a-token"}, {"Authorization": f"Basic {token}"},
               {"Authorization": token}, {"Authorization": f"Bearer {revoked}"}]
    for method, path in sorted(writes):
        for headers in refused:
            response = client.request(method, concrete(path), json=SPEC, headers=headers)
            assert response.status_code == 401, (method, path, headers, response.text)
            assert "lobench token create" in response.json()["message"]
            assert response.headers["www-authenticate"] == "Bearer"
    assert client.post("/api/v1/experiments", json=SPEC, headers=api["auth"]).status_code == 201
    # the OpenAPI document declares the bearer scheme on exactly these operations
    document = client.get("/api/v1/openapi.json").json()
    declared = {(method.upper(), path) for path, operations in document["paths"].items()
                for method, operation in operations.items() if operation.get("security")}
    assert declared == {(m, p) for m, p in writes if p.startswith("/api/")}


def test_reads_need_a_token_when_the_setting_says_so(postgres_url, redis_url):
    with api_app(postgres_url, read_token_required="true") as (app, token), TestClient(app) as client:
        reads = {path for _, path in routes(client, writes=False) if path.startswith("/api/v1/")}
        assert len(reads) >= 9
        for path in sorted(reads):
            answer = client.get(concrete(path))
            if path == "/api/v1/health":  # a liveness probe carries no token
                assert answer.status_code == 200, answer.text
                continue
            assert answer.status_code == 401, (path, answer.text)
            assert client.get(concrete(path), headers={"Authorization": f"Bearer {token}"}).status_code != 401, path


def test_tokens_are_random_shown_once_stored_hashed_and_revocable(postgres_url, redis_url, tmp_path):
    env = service_env(postgres_url, redis_url, tmp_path / "cache")
    created = [lobench("token", "create", name, env=env) for name in ("alice", "bob")]
    assert all(c.returncode == 0 for c in created), [c.stderr for c in created]
    tokens = [c.stdout.strip() for c in created]
    assert tokens[0] != tokens[1] and all(re.fullmatch(r"lob_[A-Za-z0-9_-]{43}", t) for t in tokens), tokens
    assert "cannot be shown again" in created[0].stderr and tokens[0] not in created[0].stderr
    with session_factory(postgres_url)() as session:
        stored = session.execute(text("SELECT * FROM api_tokens ORDER BY id")).mappings().all()
    assert not any(t in repr(stored) for t in tokens)  # no column of any row holds a token
    assert [r["token_hash"] for r in stored] == [hashlib.sha256(t.encode()).hexdigest() for t in tokens]
    listed = lobench("token", "list", env=env).stdout
    assert tokens[0][:10] in listed and not any(t in listed for t in tokens)

    revoked = lobench("token", "revoke", str(stored[0]["id"]), env=env)
    assert revoked.returncode == 0, revoked.stderr
    again = lobench("token", "revoke", str(stored[0]["id"]), env=env)
    assert again.returncode != 0 and f"no active token {stored[0]['id']}" in again.stderr
    with api_app(postgres_url) as (app, _), TestClient(app) as client:
        answers = [client.post("/api/v1/experiments", json=SPEC, headers={"Authorization": f"Bearer {t}"}).status_code
                   for t in tokens]
    assert answers == [401, 201]


# --------------------------------------------------------------------------- the filesystem

_opened: list[str] | None = None
_hooked: list[bool] = []


def _record_opens(event: str, args: tuple) -> None:
    if _opened is not None and event == "open" and isinstance(args[0], (str, bytes, Path)):
        _opened.append(str(args[0]))


@contextmanager
def opened_files():
    """Every file this process opens meanwhile (Python's audit events: open(), os.open, io)."""
    global _opened
    if not _hooked:  # an audit hook cannot be removed: installed once, it records only in here
        sys.addaudithook(_record_opens)
        _hooked.append(True)
    _opened = []
    try:
        yield _opened
    finally:
        _opened = None


def test_no_client_path_reaches_the_filesystem(api, tmp_path, monkeypatch):
    data, outside = tmp_path / "data", tmp_path / "outside"
    (outside / "hilti_2022" / "exp04_construction_upper_level").mkdir(parents=True)
    (outside / "secret.txt").write_text("sentinel")
    data.mkdir()
    monkeypatch.setenv("LOBENCH_DATA", str(data))
    names = ["../../etc/passwd", "/etc/passwd", "synthetic/../../x", "synthetic_short/../../../etc/passwd",
             f"{outside}/secret.txt", "../outside/secret.txt", "hilti_2022/../../outside/hilti_2022",
             "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "..%2f..%2fetc%2fpasswd", "..\\..\\outside\\secret.txt",
             "file:///etc/passwd", "~/secret.txt", "../*", "/etc/*", "synthetic_short/../*"]
    client, auth = api["client"], api["auth"]
    with opened_files() as opened:
        for name in names:
            answer = client.post("/api/v1/experiments", json={**SPEC, "sequences": [SHORT, name]}, headers=auth)
            assert answer.status_code == 422, (name, answer.text)
            body = answer.json()
            assert body["field"] == "sequences.1", (name, body)
            assert "unknown sequence" in body["message"] or "matches no catalogue sequence" in body["message"], body
        for path in ["/static/..%2f..%2fetc%2fpasswd", "/static/%2e%2e%2f%2e%2e%2fpyproject.toml",
                     "/static/....%2f%2f....%2f%2fetc%2fpasswd", "/api/v1/sequences/..%2f..%2fetc%2fpasswd",
                     "/api/v1/runs/..%2f..%2fetc%2fpasswd/trajectory", "/api/v1/runs/1/trajectory?format=../../x"]:
            answer = client.get(path)
            assert answer.status_code in (404, 422) and "sentinel" not in answer.text, (path, answer.text)
            assert "root:" not in answer.text, path
    leaked = [p for p in opened if "passwd" in p or str(outside) in p or p.endswith("pyproject.toml")]
    assert not leaked, leaked


def test_a_public_sequence_missing_its_files_is_named_without_the_servers_folders(api, tmp_path, monkeypatch):
    """The 422 echoed the data folders the server looked in."""
    data = tmp_path / "server-data-root"
    data.mkdir()
    monkeypatch.setenv("LOBENCH_DATA", str(data))
    answer = api["client"].post("/api/v1/experiments", json={**SPEC, "sequences": ["newer_college_2021/quad_medium"]},
                                headers=api["auth"])
    assert answer.status_code == 422, answer.text
    body = answer.json()
    assert body["field"] == "sequences"
    assert body["message"].startswith("newer_college_2021/quad_medium: sequence newer_college_2021/quad_medium is "
                                      "missing ") and "on this server" in body["message"]
    assert str(tmp_path) not in answer.text and "server-data-root" not in answer.text and "/root" not in answer.text


# --------------------------------------------------------------------------- CORS


def test_cors_is_closed_by_default_and_open_only_to_configured_origins(postgres_url, redis_url):
    preflight = {"Origin": "https://dash.example.org", "Access-Control-Request-Method": "POST",
                 "Access-Control-Request-Headers": "authorization,content-type"}
    with api_app(postgres_url) as (app, _), TestClient(app) as client:
        simple = client.get("/api/v1/sequences", headers={"Origin": "https://dash.example.org"})
        assert simple.status_code == 200 and "access-control-allow-origin" not in simple.headers
        assert "access-control-allow-origin" not in client.options("/api/v1/experiments", headers=preflight).headers
    with api_app(postgres_url, cors_origins='["https://dash.example.org"]') as (app, _), TestClient(app) as client:
        allowed = client.options("/api/v1/experiments", headers=preflight)
        assert allowed.status_code == 200
        assert allowed.headers["access-control-allow-origin"] == "https://dash.example.org"
        assert "authorization" in allowed.headers["access-control-allow-headers"].lower()
        elsewhere = client.get("/api/v1/sequences", headers={"Origin": "https://evil.example.net"})
        assert "access-control-allow-origin" not in elsewhere.headers
        refused = client.options("/api/v1/experiments", headers={**preflight, "Origin": "https://evil.example.net"})
        assert refused.status_code == 400 and "access-control-allow-origin" not in refused.headers
        # the API's own refusals reach the allowed page too, so it can show them
        too_large = client.post("/api/v1/experiments", content=b"x" * 2_000_000,
                                headers={"Origin": "https://dash.example.org"})
        assert too_large.status_code == 413
        assert too_large.headers["access-control-allow-origin"] == "https://dash.example.org"


# --------------------------------------------------------------------------- secrets


def test_no_token_or_database_password_in_the_log_or_any_error_body(postgres_url, redis_url, tmp_path):
    password = f"pw-{uuid.uuid4().hex}"  # trust authentication ignores it; the server still holds it
    url = make_url(postgres_url).set(password=password).render_as_string(hide_password=False)
    env = service_env(url, redis_url, tmp_path / "cache", LOBENCH_READ_TOKEN_REQUIRED="true")
    log, answers = tmp_path / "api.log", []
    with api_server(env, log) as base:
        with session_factory(url)() as session:
            token = create_token(session, "logs")[1]
        auth = {"Authorization": f"Bearer {token}"}
        with httpx.Client(base_url=base, timeout=30) as client:
            answers += [
                client.post("/api/v1/experiments", json=SPEC, headers=auth),
                client.post("/api/v1/experiments", json=SPEC, headers={"Authorization": f"Bearer {token}x"}),
                client.post("/api/v1/experiments", json={**SPEC, "sequences": [token]}, headers=auth),
                client.post("/api/v1/experiments", json={**SPEC, "grid": {"registration.epsilon": [7]}}, headers=auth),
                client.get("/api/v1/runs/999", headers=auth),
                client.get("/api/v1/experiments"),
                client.get("/api/v1/experiments", params={"token": token}),  # a token where it does not belong
                client.get("/leaderboard", params={"metric": "ate_trans_m", "token": token}),  # the dashboard's way in
            ]
    assert [a.status_code for a in answers] == [201, 401, 422, 422, 404, 401, 401, 303]
    assert token in answers[2].text  # an unknown sequence is named back, the client's own input: not a leak
    served = log.read_text()
    assert "[redacted]" in served and "/leaderboard?metric=ate_trans_m&token=[redacted]" in served
    assert token not in served and token[len("lob_"):] not in served
    assert password not in served
    for answer in answers[:2] + answers[3:]:
        assert token not in answer.text and password not in answer.text, answer.text

    # the database down: 503s that say so, and neither they nor the log show where it was
    down_port = free_port()
    down_url = f"postgresql+psycopg://postgres:{password}@127.0.0.1:{down_port}/lobench"
    down_env = service_env(down_url, redis_url, tmp_path / "cache")
    port = free_port()
    with process(["serve", "--no-migrate", "--port", str(port)], down_env, tmp_path / "down.log"):
        base = f"http://127.0.0.1:{port}"

        def answering():
            try:
                return httpx.get(f"{base}/api/v1/health", timeout=10)
            except httpx.HTTPError:
                return None

        health = wait_for(answering, 60, "the server without its database to answer")
        down = [health, httpx.get(f"{base}/api/v1/experiments", timeout=30),
                httpx.post(f"{base}/api/v1/experiments", json=SPEC, headers=auth, timeout=30),
                httpx.get(f"{base}/leaderboard", timeout=30)]
    assert health.json() == {"status": "degraded", "database": False, "broker": True}
    assert [a.status_code for a in down] == [503, 503, 503, 503]
    assert down[1].json() == {"message": "the database is unreachable; try again shortly", "field": None}
    served = (tmp_path / "down.log").read_text()
    # the port is the URL's only other distinctive part (client ports in the access log may equal it)
    where_it_was = [password, "postgresql", f"{down_port}/lobench", f"port {down_port}", token]
    for where in [a.text for a in down] + [served]:
        assert not [part for part in where_it_was if part in where], where[-2000:]


def test_a_failed_runs_traceback_and_worker_are_shown_only_with_a_token(api):
    """Tracebacks name server paths, workers name hosts and processes: operators see them, others the message."""
    from service import crud
    from service.ablation import expand, parse_spec
    from service.models import Run

    spec = parse_spec({"name": "leak", "sequences": ["synthetic_short/forest_trail_atv_vlp16"], "scans": 3})
    with session_factory(api["db"])() as session:
        run_id = crud.submit_experiment(session, spec, expand(spec, 10)).to_enqueue[0][0]
        assert crud.claim_run(session, run_id, "build-host-7:4242") is not None
        crud.fail_run(session, run_id, "build-host-7:4242", "ValueError: no scans",
                      'Traceback (most recent call last):\n  File "/srv/secret/lo_core/run.py", line 1')
    client = api["client"]
    anonymous = client.get(f"/api/v1/runs/{run_id}").json()
    assert anonymous["error"] == "ValueError: no scans"
    assert anonymous["traceback"] is None and anonymous["worker"] is None
    operator = client.get(f"/api/v1/runs/{run_id}", headers=api["auth"]).json()
    assert "/srv/secret" in operator["traceback"] and operator["worker"] == "build-host-7:4242"
    assert "build-host-7" not in client.get(f"/runs/{run_id}").text  # the dashboard's page too
    assert "build-host-7" in client.get(f"/runs/{run_id}", headers=api["auth"]).text
    with session_factory(api["db"])() as session:
        assert session.get(Run, run_id).traceback  # kept for operators
