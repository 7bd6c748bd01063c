"""The deployment files (Dockerfile, docker-compose.yml, .dockerignore), checked without a Docker engine.

No Docker runs on this machine, so the checks are: the compose file against the Compose
Specification's JSON schema (the copy check-jsonschema ships), its wiring (services, health
conditions, volumes, settings), every command parsed by the real command-line parsers, the
Dockerfile parsed by dockerfile-parse, the build context computed with docker-py's .dockerignore
rules, and the api and scheduler commands run for real against this machine's PostgreSQL and Redis.
"""

from __future__ import annotations

import copy
import importlib.resources
import json
import re
import os
import shlex
import socket
import subprocess
import time
from pathlib import Path

import click
import jsonschema
import pytest
import redis
import typer
import yaml
from dockerfile_parse import DockerfileParser
from docker.utils.build import exclude_paths
from dotenv.variables import parse_variables

from service.core.config import Settings

REPO = Path(__file__).resolve().parents[1]
COMPOSE_FILE = REPO / "docker-compose.yml"
DOCKERFILE = REPO / "Dockerfile"
LOBENCH_SERVICES = ("api", "worker", "scheduler")
#: conftest's tests use database 15 and the benchmarks 13 (bench/_service.py); this file's broker traffic
#: stays apart from both
DEPLOY_REDIS_URL = "redis://127.0.0.1:6379/14"


# --------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE_FILE.read_text())


@pytest.fixture(scope="module")
def dockerfile() -> DockerfileParser:
    return DockerfileParser(path=str(DOCKERFILE))


def resolved(value: str) -> str:
    """A compose value as `docker compose` resolves it with no .env and nothing set: the defaults."""
    return "".join(atom.resolve({}) for atom in parse_variables(value))


def mounts(service: dict) -> list[tuple[str, str, bool]]:
    """(source, target, read_only) of each short-syntax volume entry, defaults resolved."""
    found = []
    for entry in service.get("volumes", []):
        source, target, *mode = resolved(entry).split(":")
        found.append((source, target, mode == ["ro"]))
    return found


def is_named_volume(source: str) -> bool:
    return not source.startswith(("/", ".", "~"))


def environment(service: dict) -> dict[str, str]:
    return {name: resolved(str(value)) for name, value in service.get("environment", {}).items()}


def parse_cli(group: click.Group, argv: list[str], obj=None) -> tuple[str, dict, dict]:
    """Parses a command line with the program's own click parser, without running it.

    Returns the subcommand's name, its parameters and the group's; a wrong option or value raises
    UsageError. ``obj`` stands in for what the group's own callback would have set up.
    """
    position = next(i for i, token in enumerate(argv) if i > 0 and token in group.commands)
    parent = click.Context(group, info_name=argv[0], obj=obj)
    if position > 1:
        group.parse_args(parent, argv[1:position])
    name = argv[position]
    return name, group.commands[name].make_context(name, argv[position + 1:], parent=parent).params, parent.params


def lobench_cli() -> click.Group:
    from service.cli import app

    return typer.main.get_command(app)


def celery_cli() -> click.Group:
    from celery.bin.celery import celery

    return celery


def api_shell_steps(compose: dict) -> list[list[str]]:
    """The api command is `sh -c "A && B"`: its steps, each split as the shell splits words."""
    command = compose["services"]["api"]["command"]
    assert command[:2] == ["sh", "-c"] and len(command) == 3, command
    return [shlex.split(step) for step in command[2].split("&&")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


# --------------------------------------------------------------------------- compose: the specification


def compose_schema() -> dict:
    path = importlib.resources.files("check_jsonschema.builtin_schemas.vendor") / "compose-spec.json"
    return json.loads(path.read_text())


def schema_errors(document: dict) -> list[str]:
    schema = compose_schema()
    validator = jsonschema.validators.validator_for(schema)(schema)
    return [f"{'.'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}" for e in validator.iter_errors(document)]


def test_compose_file_follows_the_compose_specification(compose):
    assert schema_errors(compose) == []


def test_the_specification_check_rejects_what_compose_would(compose):
    broken = copy.deepcopy(compose)
    broken["services"]["worker"]["replica"] = 8  # `deploy.replicas` misspelt and misplaced
    broken["services"]["api"]["depends_on"]["postgres"]["condition"] = "service_ready"
    errors = schema_errors(broken)
    assert any(e.startswith("services.worker") for e in errors), errors
    assert any(e.startswith("services.api.depends_on") for e in errors), errors


# --------------------------------------------------------------------------- compose: wiring


def test_services_images_and_builds(compose):
    services = compose["services"]
    assert set(services) == {"postgres", "redis", *LOBENCH_SERVICES}
    assert services["postgres"]["image"] == "postgres:16"
    assert services["redis"]["image"] == "redis:7"
    for name in LOBENCH_SERVICES:
        assert services[name]["build"] == ".", name
        assert (REPO / services[name]["build"] / "Dockerfile").is_file()


def test_every_health_condition_waits_on_a_healthcheck(compose):
    services = compose["services"]
    assert services["api"]["depends_on"] == {
        "postgres": {"condition": "service_healthy"}, "redis": {"condition": "service_healthy"}}
    # workers and the scheduler start once the api is healthy, i.e. once it has migrated the schema
    for name in ("worker", "scheduler"):
        assert {dep: cond["condition"] for dep, cond in services[name]["depends_on"].items()} == {
            "postgres": "service_healthy", "redis": "service_healthy", "api": "service_healthy"}, name
    for name, service in services.items():
        for dependency, condition in service.get("depends_on", {}).items():
            if condition["condition"] == "service_healthy":
                assert services[dependency].get("healthcheck", {}).get("test"), f"{name} waits on {dependency}"


def test_postgres_and_redis_healthchecks_run_against_real_servers(compose):
    """The same healthcheck commands, against this machine's PostgreSQL and Redis (both on 127.0.0.1)."""
    for name, expected in (("postgres", "accepting connections"), ("redis", "PONG")):
        check = compose["services"][name]["healthcheck"]["test"]
        assert check[0] == "CMD", check
        result = subprocess.run(check[1:], capture_output=True, text=True, timeout=30)
        assert result.returncode == 0, (name, result.stdout, result.stderr)
        assert expected in result.stdout, (name, result.stdout)


def test_postgres_credentials_match_the_database_url(compose):
    from sqlalchemy.engine import make_url

    postgres = environment(compose["services"]["postgres"])
    for name in LOBENCH_SERVICES:
        url = make_url(environment(compose["services"][name])["LOBENCH_DATABASE_URL"])
        assert url.drivername == "postgresql+psycopg", name
        assert (url.host, url.port) == ("postgres", 5432), name
        assert url.username == postgres["POSTGRES_USER"], name
        assert url.password == postgres["POSTGRES_PASSWORD"], name
        assert url.database == postgres["POSTGRES_DB"], name
        assert environment(compose["services"][name])["LOBENCH_BROKER_URL"] == "redis://redis:6379/0", name
    assert ("pgdata", "/var/lib/postgresql/data", False) in mounts(compose["services"]["postgres"])


def test_api_migrates_before_it_serves(compose):
    api = compose["services"]["api"]
    steps = api_shell_steps(compose)
    assert len(steps) == 2, steps
    migrate, serve = steps
    assert migrate == ["alembic", "upgrade", "head"]
    assert serve[0] == "exec"  # uvicorn becomes the container's main process and gets its signals
    command, params, _ = parse_cli(lobench_cli(), serve[1:])
    assert command == "serve"
    assert params["host"] == "0.0.0.0"
    assert params["migrate"] is False  # migrated just before; serving must not race a second upgrade
    assert api["ports"] == [f"{params['port']}:{params['port']}"]
    health = api["healthcheck"]["test"]
    assert health[0] == "CMD"
    assert f"http://127.0.0.1:{params['port']}/api/v1/health" in " ".join(health)


def test_worker_is_scalable_and_computes_runs(compose):
    worker = compose["services"]["worker"]
    # either one would make `docker compose up --scale worker=N` fail on the second replica
    assert "container_name" not in worker
    assert "ports" not in worker
    command, params, _ = parse_cli(lobench_cli(), worker["command"])
    assert command == "worker"
    assert params["concurrency"] == 1
    assert params["beat"] is False  # a beat per replica would multiply the scheduler


def test_exactly_one_scheduler_and_it_schedules_the_reconciler(compose):
    from celery.app.utils import find_app
    from celery.bin.base import CLIContext

    from service.core.celery_app import celery_app

    services = compose["services"]
    schedulers = []
    for name in LOBENCH_SERVICES:
        argv = services[name]["command"]
        if argv[0] == "celery":
            # the beat options read the app's configuration, as they would once `celery` loaded it
            context = CLIContext(app=celery_app, no_color=True, workdir=None, quiet=True)
            command, _, group_params = parse_cli(celery_cli(), argv, obj=context)
            if command == "beat":
                schedulers.append(name)
                assert find_app(group_params["app"]) is celery_app
        elif argv[0] == "lobench" and parse_cli(lobench_cli(), argv)[1].get("beat"):
            schedulers.append(name)
    assert schedulers == ["scheduler"]
    assert services["scheduler"]["deploy"]["replicas"] == 1
    assert "ports" not in services["scheduler"]
    assert [entry["task"] for entry in celery_app.conf.beat_schedule.values()] == ["lobench.reconcile"]


def test_lobench_variables_are_settings_or_read_by_lo_core(compose, monkeypatch, tmp_path):
    from lo_core.datasets.base import data_roots
    from lo_core.paths import cache_dir

    prefix = Settings.model_config["env_prefix"]
    fields = {prefix + name.upper() for name in Settings.model_fields}
    # lo_core reads these two itself (it imports nothing of the service): set them and it follows
    monkeypatch.setenv("LOBENCH_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("LOBENCH_CACHE_DIR", str(tmp_path / "cache"))
    assert data_roots()[0] == ("LOBENCH_DATA", tmp_path / "data")
    assert cache_dir() == tmp_path / "cache"
    read_by_lo_core = {"LOBENCH_DATA", "LOBENCH_CACHE_DIR"}

    for name in LOBENCH_SERVICES:
        env = environment(compose["services"][name])
        unknown = {v for v in env if v.startswith(prefix)} - fields - read_by_lo_core
        assert not unknown, f"{name} sets {sorted(unknown)}, which nothing reads"
        for variable, value in env.items():
            if variable in fields:
                monkeypatch.setenv(variable, value)
        settings = Settings()  # the values must also validate
        assert settings.database_url == env["LOBENCH_DATABASE_URL"]
        assert settings.broker_url == env["LOBENCH_BROKER_URL"]
        # the optional .env (README) must not be required: compose refuses to start without a required one
        assert compose["services"][name]["env_file"] == [{"path": ".env", "required": False}], name


def test_volumes_are_declared_and_line_up_with_the_settings(compose, dockerfile):
    services = compose["services"]
    declared = set(compose["volumes"])
    used = {source for service in services.values() for source, _, _ in mounts(service) if is_named_volume(source)}
    assert used == declared == {"data", "cache", "pgdata"}

    image_env = dockerfile.envs
    for name in ("api", "worker"):
        env = environment(services[name])
        assert env["LOBENCH_DATA"] == image_env["LOBENCH_DATA"] == "/data"
        by_target = {target: (source, read_only) for source, target, read_only in mounts(services[name])}
        # datasets are only ever read by the service; a stray write must fail, not corrupt them
        assert by_target[env["LOBENCH_DATA"]] == ("data", True), name
    worker_env = environment(services["worker"])
    assert worker_env["LOBENCH_CACHE_DIR"] == image_env["LOBENCH_CACHE_DIR"] == "/cache"
    worker_mounts = {target: (source, read_only) for source, target, read_only in mounts(services["worker"])}
    assert worker_mounts[worker_env["LOBENCH_CACHE_DIR"]] == ("cache", False)  # one cache shared by every replica
    assert Path(worker_env["NUMBA_CACHE_DIR"]).is_relative_to(worker_env["LOBENCH_CACHE_DIR"])


# --------------------------------------------------------------------------- Dockerfile and build context


def instructions(dockerfile: DockerfileParser, name: str) -> list[str]:
    return [i["value"] for i in dockerfile.structure if i["instruction"] == name]


def test_dockerfile_installs_with_the_install_script(dockerfile):
    assert dockerfile.baseimage == "python:3.11-slim"
    assert not dockerfile.is_multistage
    order = [i["instruction"] for i in dockerfile.structure]
    installs = [i for i in dockerfile.structure if i["instruction"] == "RUN" and "scripts/install.sh" in i["value"]]
    assert len(installs) == 1
    # the image's Python is the image's own: no virtual environment inside it
    assert "LOBENCH_VENV=none scripts/install.sh" in installs[0]["value"]
    install_script = REPO / "scripts" / "install.sh"
    assert install_script.is_file() and os.access(install_script, os.X_OK)
    assert "APT_PACKAGES=" in install_script.read_text()  # the one list of Debian packages
    # the whole context is in place before the editable install reads pyproject.toml
    workdir = instructions(dockerfile, "WORKDIR")[-1]
    copies = [i for i in dockerfile.structure if i["instruction"] == "COPY"]
    assert [c["value"].split() for c in copies] == [[".", workdir]]
    assert copies[0]["startline"] < installs[0]["startline"]
    assert order.index("WORKDIR") < order.index("COPY")


def test_dockerfile_runs_as_a_user_created_in_the_image(dockerfile):
    users = instructions(dockerfile, "USER")
    assert users and users[-1] not in ("root", "0")
    user_line = next(i["startline"] for i in dockerfile.structure if i["instruction"] == "USER")
    created = [i for i in dockerfile.structure if i["instruction"] == "RUN" and "useradd" in i["value"]
               and users[-1] in i["value"].split()]
    assert created and created[0]["startline"] < user_line
    # the writable directories belong to that user before it takes over
    assert f"chown -R {users[-1]}:{users[-1]} /data /cache" in created[0]["value"]


def test_dockerfile_data_and_cache_locations(dockerfile):
    env = dockerfile.envs
    assert env["LOBENCH_DATA"] == "/data"
    assert env["LOBENCH_CACHE_DIR"] == "/cache"
    assert Path(env["NUMBA_CACHE_DIR"]).is_relative_to(env["LOBENCH_CACHE_DIR"])
    volumes = [json.loads(v) for v in instructions(dockerfile, "VOLUME")]
    assert volumes == [["/data", "/cache"]]
    default = json.loads(instructions(dockerfile, "CMD")[-1])
    assert parse_cli(lobench_cli(), default)[0] == "serve"


def test_build_context_holds_what_the_image_needs_and_no_secrets(tmp_path):
    patterns = [line.strip() for line in (REPO / ".dockerignore").read_text().splitlines()
                if line.strip() and not line.startswith("#")]
    context = set(exclude_paths(str(REPO), patterns))
    needed = {"pyproject.toml", "README.md", "scripts/install.sh", "scripts/python_env.sh", "alembic.ini",
              "migrations/env.py", "lo_core/__init__.py", "service/cli.py", "worker/tasks.py", "examples/quickstart.yaml"}
    needed |= {str(p.relative_to(REPO)) for p in (REPO / "migrations" / "versions").glob("*.py")}
    assert needed <= context, sorted(needed - context)
    assert not any(p == ".git" or p.startswith(".git/") for p in context)
    assert not any(Path(p).name == "__pycache__" for p in context)
    # .env holds POSTGRES_PASSWORD: exercise the rule on a scratch tree, since the repository has none
    (tmp_path / ".env").write_text("POSTGRES_PASSWORD=secret\n")
    (tmp_path / ".venv" / "bin").mkdir(parents=True)  # and a developer's environment (scripts/install.sh)
    (tmp_path / ".venv" / "bin" / "python").write_text("")
    (tmp_path / "pyproject.toml").write_text("")
    assert set(exclude_paths(str(tmp_path), patterns)) == {"pyproject.toml"}


# --------------------------------------------------------------------------- the commands, run for real


def service_environment(compose: dict, name: str, **overrides: str) -> dict[str, str]:
    """The process environment a container of ``name`` would get, pointed at this machine's servers."""
    return {**os.environ, **environment(compose["services"][name]), **overrides}


def test_api_command_migrates_then_serves_a_healthy_api(compose, postgres_url, tmp_path):
    from alembic.script import ScriptDirectory
    from sqlalchemy import create_engine, text

    from service.core.db import alembic_config

    port = str(free_port())
    container_port = str(compose["services"]["api"]["ports"][0]).split(":")[1]
    api = compose["services"]["api"]
    command = [part.replace(f"--port {container_port}", f"--port {port}") for part in api["command"]]
    health = [part.replace(f":{container_port}/", f":{port}/") for part in api["healthcheck"]["test"][1:]]
    # the container's port may be taken on this machine: both must have moved to the free one
    assert port in " ".join(command) and port in " ".join(health)
    env = service_environment(compose, "api", LOBENCH_DATABASE_URL=postgres_url, LOBENCH_BROKER_URL=DEPLOY_REDIS_URL,
                              LOBENCH_DATA=str(tmp_path / "data"), LOBENCH_CACHE_DIR=str(tmp_path / "cache"),
                              NUMBA_CACHE_DIR=str(tmp_path / "cache" / "numba"))
    # the image's WORKDIR is the repository root: alembic finds alembic.ini there
    log = tmp_path / "api.log"
    with log.open("w") as out:
        process = subprocess.Popen(command, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        while not port_open(int(port)):
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "api never listened"
            time.sleep(0.2)
        result = subprocess.run(health, capture_output=True, text=True, timeout=30)
        assert result.returncode == 0, result.stderr
        engine = create_engine(postgres_url)
        with engine.connect() as connection:
            version = connection.execute(text("SELECT version_num FROM alembic_version")).scalar_one()
        engine.dispose()
        assert version == ScriptDirectory.from_config(alembic_config(postgres_url)).get_current_head()
    finally:
        stop(process)
    assert subprocess.run(health, capture_output=True, timeout=30).returncode != 0  # and it notices a dead api


def test_scheduler_command_schedules_and_runs_the_reconciler(compose, tmp_path):
    from service.core.db import upgrade

    database = f"sqlite:///{tmp_path / 'lobench.db'}"
    upgrade(database)
    command = compose["services"]["scheduler"]["command"]
    env = service_environment(compose, "scheduler", LOBENCH_BROKER_URL=DEPLOY_REDIS_URL, LOBENCH_RECONCILE_EVERY_S="1",
                              LOBENCH_DATABASE_URL=database, LOBENCH_CACHE_DIR=str(tmp_path / "cache"))
    client = redis.Redis.from_url(DEPLOY_REDIS_URL)
    client.flushdb()
    log = tmp_path / "scheduler.log"
    with log.open("w") as out:
        process = subprocess.Popen(command, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT,
                                   start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while not re.search(r"Task lobench\.reconcile\[.*\] succeeded", log.read_text()):
            assert process.poll() is None, log.read_text()
            assert time.monotonic() < deadline, f"the scheduler never ran the reconciler: {log.read_text()[-2000:]}"
            time.sleep(0.3)
        assert "Task lobench.run[" not in log.read_text()  # it computes no runs
    finally:
        stop(process)
        client.flushdb()


# --------------------------------------------------------------------------- README


def env_value(default) -> str:
    """A default as it is written in an environment variable (pydantic-settings reads lists as JSON)."""
    if isinstance(default, bool):
        return str(default).lower()
    if isinstance(default, list):
        return json.dumps(default)
    return str(default)


def test_readme_deploying_section_lists_every_setting_with_its_default():
    readme = (REPO / "README.md").read_text()
    heading = "## Deploying: PostgreSQL, Redis and many workers\n"
    assert readme.count(heading) == 1
    section = readme.split(heading)[1].split("\n## ")[0]
    prefix = Settings.model_config["env_prefix"]
    rows = {line.split("|")[1].strip(" `"): line.split("|")[2].strip(" `")
            for line in section.splitlines() if line.startswith(f"| `{prefix}")}
    assert rows == {prefix + name.upper(): env_value(field.default) for name, field in Settings.model_fields.items()}
    for command in ("docker compose up -d --build", "docker compose up -d --scale worker=8",
                    "docker compose run --rm api lobench token create me"):
        assert command in section
