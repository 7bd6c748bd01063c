"""The ``lobench`` console command: lo_core's commands plus the service's (run, serve, worker, submit, token, db)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import typer
import yaml
from rich.console import Console
from rich.table import Table

from lo_core.cli import app, fail


def load_spec_file(path: Path):
    from service.ablation import SpecError, parse_spec

    try:
        text = path.read_text()
    except OSError as e:
        fail(f"{path}: {e.strerror}")
    try:
        data = yaml.safe_load(text)  # JSON is YAML too
    except yaml.YAMLError as e:
        fail(f"{path}: not valid YAML/JSON: {e}")
    try:
        return parse_spec(data)
    except SpecError as e:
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
    from service.local_runner import run_locally

    spec = load_spec_file(spec_file)
    settings = Settings(**({"database_url": database} if database else {}))
    try:
        expand(spec, settings.max_runs)  # refuse a bad spec before touching the database
        result = run_locally(spec, settings, workers=workers, show_progress=not quiet)
    except SpecError as e:
        fail(f"{spec_file}: {e}")
    console = Console()
    console.print(f"experiment {result.experiment_id}: {result.runs} runs "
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
    table = Table(title=f"leaderboard: mean {board['metric']} per dataset (rank)")
    table.add_column("#")
    table.add_column("configuration")
    for ds in board["datasets"]:
        table.add_column(ds)
    for e in board["entries"]:
        cells = [f"{_fmt(e['datasets'][ds]['mean'])} ({e['datasets'][ds]['rank']})" if ds in e["datasets"] else "-"
                 for ds in board["datasets"]]
        table.add_row(str(e["position"]), e["label"], *cells)
    console.print(table)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
