"""``lobench pipelines``: the registered odometry pipelines and their parameters."""

from __future__ import annotations

import json
import typer

from lo_core.cli import app, fail
from lo_core.registry import (UnknownPipelineError, evalio_missing, flat_fields, get_pipeline,
                              pipeline_names)

pipelines_app = typer.Typer(help="The odometry pipelines a run or a spec may name: lo_core, kiss_icp, evalio/*.",
                            no_args_is_help=True)
app.add_typer(pipelines_app, name="pipelines")


@pipelines_app.command("list")
def list_(as_json: bool = typer.Option(False, "--json", help="Print JSON (with each one's parameters)."),
          ) -> None:
    """List every registered pipeline with its version (its parameters: ``--json``, or ``pipelines show``)."""
    rows = [get_pipeline(n).listing() for n in pipeline_names()]
    if as_json:
        typer.echo(json.dumps({"pipelines": rows, "evalio": evalio_missing() or "installed"}, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="lo-bench pipelines")
    table.add_column("name", no_wrap=True)
    table.add_column("version", no_wrap=True)
    table.add_column("fields", justify="right")
    table.add_column("what", overflow="fold")
    for r in rows:
        table.add_row(r["name"], r["version"], str(len(list(flat_fields(r["params"])))), r["summary"])
    console = Console()
    console.print(table)
    if evalio_missing():
        console.print(f"evalio/*: {evalio_missing()}")


@pipelines_app.command("show")
def show(name: str = typer.Argument(..., help="A registered pipeline, e.g. evalio/genz."),
         as_json: bool = typer.Option(False, "--json", help="Print JSON, with the JSON schema.")) -> None:
    """One pipeline's parameters and defaults: what ``--set key=value`` and a spec's fields may set."""
    try:
        entry = get_pipeline(name)
    except UnknownPipelineError as e:
        fail(str(e))
    row = entry.listing()
    if as_json:
        typer.echo(json.dumps(row, indent=2))
        return
    typer.echo(f"{entry.name} {row['version']}: {entry.summary}")
    if row["presets"]:
        typer.echo(f"presets: {', '.join(row['presets'])}")
    for path, value in flat_fields(row["params"]):
        typer.echo(f"  {path} = {json.dumps(value)}")

