"""The ``lobench`` console command: lo_core's commands plus the service's (run, serve, worker, submit, token, db)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from lo_core.cli import app, fail


def load_spec_file(path: Path):
    from service.ablation import SpecError, parse_spec
    from service.spec_text import SpecTextError, load_yaml

    try:
        text = path.read_text()
    except OSError as e:
        fail(f"{path}: {e.strerror}")
    try:
        return parse_spec(load_yaml(text))  # JSON is YAML too
    except (SpecError, SpecTextError) as e:
        fail(f"{path}: {e}")


@app.command()
def run(
    spec_file: Path = typer.Argument(..., help="Ablation spec (YAML or JSON), e.g. examples/quickstart.yaml."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, help="Runs computed at once (local processes)."),
    database: str = typer.Option(None, "--database", envvar="LOBENCH_DATABASE_URL",
                                 help="SQLAlchemy URL of the results database [default: sqlite:///lobench-results/lobench.db]."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Run an ablation spec on this machine, with no servers, into a local database.

    Runs already in the database are not computed again, so an interrupted run resumes.
    At the end the ablation table and the leaderboard are printed.
    """
    from service.ablation import SpecError, expand
    from service.core.config import Settings
    from service.local_runner import run_spec_locally

    spec = load_spec_file(spec_file)
    settings = Settings(**({"database_url": database} if database else {}))
    try:
        expand(spec, settings.max_runs)  # refuse a bad spec before touching the database
        result = run_spec_locally(spec, settings, workers=workers, show_progress=not quiet)
    except SpecError as e:
        fail(f"{spec_file}: {e}")
    console = Console()
    again = ", the same spec as before" if result.repeat else ""
    console.print(f"experiment {result.experiment_id}{again}: {result.runs} runs "
                  f"({result.already_known} already known) -> {json.dumps(result.states)}")
    from service.analysis import ablation, leaderboard
    from service.core.db import session_factory
    from service.models import Experiment

    with session_factory(settings.database_url)() as session:
        experiment = session.get(Experiment, result.experiment_id)
        print_ablation(console, ablation(session, experiment))
        print_leaderboard(console, leaderboard(session, spec.primary_metric, limit=20))
    if result.states.get("failed"):
        raise typer.Exit(1)


def _fmt(x, digits=3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def print_ablation(console: Console, table_data: dict) -> None:
    table = Table(title=f"percent change in {table_data['metric']} against the baseline (negative = better)")
    for col in ("dataset", "variant", "sequences", "median %", "95% interval", "improved", "worsened"):
        table.add_column(col)
    for s in table_data["summary"]:
        low, high = s["interval_95"]
        table.add_row(s["dataset"], s["variant"], str(s["sequences"]), _fmt(s["median_change"], 1),
                      f"[{_fmt(low, 1)}, {_fmt(high, 1)}]", str(s["improved"]), str(s["worsened"]))
    console.print(table)
    per_sequence = Table(title=f"{table_data['metric']} per sequence")
    for col in ("sequence", "variant", "state", "value", "change %"):
        per_sequence.add_column(col)
    for e in table_data["entries"]:
        per_sequence.add_row(e["sequence"], e["variant"], e["state"], _fmt(e["value"]), _fmt(e["percent_change"], 1))
    console.print(per_sequence)


def print_leaderboard(console: Console, board: dict) -> None:
    from service.analysis import scan_limit_label

    over = f", {scan_limit_label(board['scans'])}" if board.get("scans") is not None else ""
    table = Table(title=f"leaderboard: mean {board['metric']} per dataset (rank){over}")
    table.add_column("#")
    table.add_column("configuration")
    for ds in board["datasets"]:
        table.add_column(ds)
    for e in board["entries"]:
        cells = [f"{_fmt(e['datasets'][ds]['mean'])} ({e['datasets'][ds]['rank']})" if ds in e["datasets"] else "-"
                 for ds in board["datasets"]]
        table.add_row(str(e["position"]), e["label"], *cells)
    console.print(table)


@app.command()
def serve(
    host: str = typer.Option("127.0.0.1", help="Address to listen on (0.0.0.0 in a container)."),
    port: int = typer.Option(8000, help="Port."),
    migrate: bool = typer.Option(True, "--migrate/--no-migrate", help="Upgrade the database schema first."),
    workers: int = typer.Option(None, "--workers", min=1,
                                help="Processes answering requests (default: LOBENCH_API_WORKERS, 1)."),
) -> None:
    """Serve the HTTP API (OpenAPI docs at /docs). Settings come from LOBENCH_* variables."""
    import uvicorn

    from service.core.config import get_settings
    from service.core.db import upgrade

    if migrate:
        upgrade()
    # a worker answers its supervisor's pings only between imports: loading lo_core's kernels on a busy
    # machine or a cold Numba cache can hold it longer than uvicorn's 5 s, and it is killed and restarted
    # for ever
    uvicorn.run("service.main:app", host=host, port=port, log_level="info",
                workers=workers or get_settings().api_workers, timeout_worker_healthcheck=120)


@app.command()
def worker(
    concurrency: int = typer.Option(1, "--concurrency", "-c", min=1, help="Runs computed at once by this worker."),
    beat: bool = typer.Option(False, "--beat", help="Also run the reconciler's schedule (run exactly one of these)."),
    queues: str = typer.Option("lobench", "--queues", "-Q",
                               help="Comma-separated queues: 'lobench' (runs), 'lobench.control' (the reconciler)."),
    loglevel: str = typer.Option("INFO", help="Celery log level."),
) -> None:
    """Start a Celery worker that computes runs from the queue (broker: LOBENCH_BROKER_URL).

    The scheduler is one `lobench worker --beat --queues lobench.control`: it schedules the
    reconciler and runs it, never waiting behind queued runs.
    """
    from service.core.celery_app import celery_app

    argv = ["worker", f"--concurrency={concurrency}", f"--loglevel={loglevel}", "-Q", queues, "--without-gossip",
            "--without-mingle", "--schedule", str(_beat_schedule_file())]
    if beat:
        argv.append("--beat")
    celery_app.worker_main(argv)


def _beat_schedule_file() -> Path:
    from lo_core.paths import cache_dir

    cache_dir().mkdir(parents=True, exist_ok=True)
    return cache_dir() / "celerybeat-schedule"


#: seconds ``submit --wait`` waits for a first run to start before it says no worker seems to be there
WORKER_HINT_S = 10.0


@app.command()
def submit(
    spec_file: Path = typer.Argument(..., help="Ablation spec (YAML or JSON)."),
    url: str = typer.Option(..., "--url", envvar="LOBENCH_URL", help="Base URL of the service, e.g. http://127.0.0.1:8000."),
    token: str = typer.Option(..., "--token", envvar="LOBENCH_TOKEN", help="API token (lobench token create)."),
    wait: bool = typer.Option(False, "--wait", help="Follow progress until every run has finished."),
) -> None:
    """Submit an ablation spec to a running service."""
    import time

    import httpx

    spec = load_spec_file(spec_file)
    base = url.rstrip("/") + "/api/v1"
    headers = {"Authorization": f"Bearer {token}"}
    try:
        response = httpx.post(f"{base}/experiments", json=spec.model_dump(mode="json"), headers=headers, timeout=60)
    except httpx.HTTPError as e:
        fail(f"{url}: {e}")
    if response.status_code not in (201, 202):
        body = response.json() if response.headers.get("content-type", "").startswith("application/json") else {}
        fail(f"{url} refused the spec ({response.status_code}): {body.get('field') or ''} {body.get('message', response.text)}")
    created = response.json()
    again = ", the same spec as before" if created.get("repeat") else ""
    if created.get("stored", True):
        typer.echo(f"experiment {created['id']}{again}: {created['runs']} runs ({created['already_known']} already known)")
    else:
        typer.echo(f"experiment {created['id']}{again}: {created['runs']} runs checked and accepted; the scheduler is "
                   "storing them")
    if not wait:
        return
    from rich.progress import Progress

    experiment = f"{base}/experiments/{created['id']}"
    started, hinted = time.monotonic(), False
    with Progress() as progress:
        task = progress.add_task(f"experiment {created['id']}", total=created["runs"])
        while True:
            body = httpx.get(experiment, headers=headers, timeout=30).json()
            if body.get("state") == "failed":
                fail(f"experiment {created['id']}: its runs could not be stored: {body.get('error')}")
            state = body["progress"]
            finished = state["done"] + state["failed"] + state["cancelled"]
            progress.update(task, completed=finished, total=state["total"] or created["runs"])
            if finished >= state["total"] and body.get("state", "stored") == "stored":
                break
            if not hinted and state["running"] == 0 and finished == 0 and time.monotonic() - started > WORKER_HINT_S:
                progress.console.print(f"no worker has started a run in {WORKER_HINT_S:g} s: are they running on "
                                       "the service's broker? Runs are computed by 'lobench worker' and put on "
                                       "its queue by the scheduler, 'lobench worker --beat --queues "
                                       "lobench.control' (both read LOBENCH_BROKER_URL and LOBENCH_DATABASE_URL)")
                hinted = True
            time.sleep(2)
    console = Console()
    console.print(f"experiment {created['id']}: {state['done']} done, {state['failed']} failed, "
                  f"{state['cancelled']} cancelled of {state['total']}")
    if state["done"]:
        print_ablation(console, httpx.get(f"{experiment}/ablation", headers=headers, timeout=60).json())
    console.print(f"dashboard: {url.rstrip('/')}/experiments/{created['id']}")
    if state["failed"]:
        raise typer.Exit(1)


@app.command()
def report(
    experiment: str = typer.Argument(..., help="An experiment id in the database, or a spec file (YAML/JSON), "
                                               "which is then run locally first."),
    out: Path = typer.Option(..., "--out", "-o", help="Directory to write the figures, report.html and summary.md to."),
    metric: str = typer.Option(None, "--metric", help="Metric to compare, e.g. rte_trans_m@10s (default: the spec's first)."),
    database: str = typer.Option(None, "--database", envvar="LOBENCH_DATABASE_URL",
                                 help="SQLAlchemy URL of the results database (default: sqlite:///lobench-results/lobench.db)."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, help="Runs computed at once, when EXPERIMENT is a spec."),
    force: bool = typer.Option(False, "--force", help="Replace DIR if it exists."),
) -> None:
    """Write an experiment's figures as the paper draws them (PNG and SVG), a self-contained
    HTML page and a Markdown summary table.
    """
    from lo_core.metrics import parse_metric
    from service.ablation import SpecError, expand
    from service.core.config import Settings
    from service.local_runner import run_spec_locally
    from service.report import ReportError, check_out, collect_from, write_report

    settings = Settings(**({"database_url": database} if database else {}))
    if metric is not None:
        try:
            parse_metric(metric)
        except ValueError as e:
            fail(f"--metric: {e}")
    try:
        check_out(out, force)
    except ReportError as e:
        fail(str(e))
    spec_file = Path(experiment)
    if spec_file.is_file():
        from service.ablation import parse_spec

        spec = load_spec_file(spec_file)
        if metric is not None and metric not in spec.metrics:
            spec = parse_spec({**spec.model_dump(mode="json"), "metrics": [*spec.metrics, metric]})
        try:
            expand(spec, settings.max_runs)
        except SpecError as e:
            fail(f"{spec_file}: {e}")
        experiment_id = run_spec_locally(spec, settings, workers=workers).experiment_id
    elif experiment.isdigit():
        experiment_id = int(experiment)
    else:
        fail(f"{experiment}: neither an experiment id nor a spec file")
    try:
        files = write_report(collect_from(settings.database_url, experiment_id, metric), out, replace=force)
    except ReportError as e:
        fail(str(e))
    typer.echo(f"experiment {experiment_id}: {', '.join(p.name for p in files)} in {out}")


@app.command()
def reproduce(
    sequences: list[str] = typer.Option(None, "--sequences", help="Catalogue names or globs, repeatable "
                                        "(default: the specs' own, synthetic/*)."),
    scans: int = typer.Option(None, "--scans", min=1, help="At most this many scans per sequence (default: 150, "
                              "the first 15 s; the paper's specs say 3000)."),
    workers: int = typer.Option(1, "--workers", "-w", min=1, help="Runs computed at once (local processes)."),
    metric: str = typer.Option(None, "--metric", help="Metric the claims are judged on (default: rte_trans_m@10s)."),
    database: str = typer.Option(None, "--database", envvar="LOBENCH_DATABASE_URL",
                                 help="SQLAlchemy URL of the results database (default: sqlite:///lobench-results/lobench.db)."),
    out: Path = typer.Option(None, "--out", "-o", help="Markdown file of the findings (default: "
                             "docs/reproduction.md; with --experiments, lobench-results/reproduction-N.md)."),
    experiments: list[str] = typer.Option(None, "--experiments", "-e", help="Only these experiments of "
                                          "examples/paper/, by number or name (7 or 7_edges), repeatable."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
) -> None:
    """Run the paper's experiments (examples/paper/) locally and write, for each of its
    conclusions, the claim, what was measured here and whether it held.
    """
    import shlex

    from lo_core.metrics import parse_metric
    from service.core.config import Settings
    from service.reproduce import ReproduceError
    from service.reproduce import reproduce as run_reproduction

    if metric is not None:
        try:
            parse_metric(metric)
        except ValueError as e:
            fail(f"--metric: {e}")
    settings = Settings(**({"database_url": database} if database else {}))
    command = ["lobench", "reproduce"]
    for pattern in sequences or []:
        command += ["--sequences", pattern]
    for name in experiments or []:
        command += ["--experiments", name]
    for option, value in (("--scans", scans), ("--workers", workers), ("--metric", metric), ("--out", out)):
        if value is not None:
            command += [option, str(value)]
    if out is None:  # a subset never overwrites the whole reproduction
        out = (Path("lobench-results") / f"reproduction-{'-'.join(experiments)}.md" if experiments
               else Path("docs/reproduction.md"))
    try:
        findings = run_reproduction(settings, out, shlex.join(command), sequences or None, scans, workers, metric,
                                    show_progress=not quiet, experiments=experiments or None)
    except ReproduceError as e:
        fail(str(e))
    table = Table(title=f"the paper's conclusions (measured, with intervals: {out})")
    for col in ("#", "claim", "verdict"):
        table.add_column(col)
    for f in findings:
        table.add_row(f.label, f.claim, f.verdict)
    Console().print(table)


token_app = typer.Typer(help="API tokens: create (shown once), list, revoke.", no_args_is_help=True)
app.add_typer(token_app, name="token")


@token_app.command("create")
def token_create(name: str = typer.Argument(..., help="Who or what the token is for.")) -> None:
    """Create a token and print it once; only its hash is stored."""
    from service.core.db import session_factory, upgrade
    from service.core.security import create_token

    upgrade()
    with session_factory()() as session:
        row, token = create_token(session, name)
    typer.echo(token)
    typer.echo(f"token {row.id} ({name}); store it now, it cannot be shown again", err=True)


@token_app.command("list")
def token_list() -> None:
    """List tokens (ids, names, prefixes, state); never the tokens themselves."""
    from sqlalchemy import select

    from service.core.db import session_factory
    from service.models import ApiToken

    table = Table()
    for col in ("id", "name", "prefix", "created", "revoked"):
        table.add_column(col)
    with session_factory()() as session:
        for t in session.scalars(select(ApiToken).order_by(ApiToken.id)):
            table.add_row(str(t.id), t.name, t.prefix + "...", str(t.created_at)[:19], str(t.revoked_at or "")[:19])
    Console().print(table)


@token_app.command("revoke")
def token_revoke(token_id: int = typer.Argument(..., help="Id from 'lobench token list'.")) -> None:
    """Revoke a token: requests carrying it are refused from now on."""
    from service.core.db import session_factory
    from service.core.security import revoke_token

    with session_factory()() as session:
        if not revoke_token(session, token_id):
            fail(f"no active token {token_id}")
    typer.echo(f"revoked token {token_id}")


db_app = typer.Typer(help="The results database schema (Alembic migrations).", no_args_is_help=True)
app.add_typer(db_app, name="db")


@db_app.command("upgrade")
def db_upgrade(revision: str = typer.Argument("head")) -> None:
    """Migrate the database (LOBENCH_DATABASE_URL) up to REVISION."""
    from service.core.db import upgrade

    upgrade(revision=revision)


@db_app.command("downgrade")
def db_downgrade(revision: str = typer.Argument(..., help="Target revision, e.g. base.")) -> None:
    """Migrate the database down to REVISION."""
    from service.core.db import downgrade

    downgrade(revision=revision)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
