"""``lobench datasets``: what the catalogue holds."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from lo_core.catalogue import open_sequence, sequence_names
from lo_core.cli import app

datasets_app = typer.Typer(help="The sequence catalogue.", no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")


def describe(name: str) -> dict:
    seq = open_sequence(name)
    lidar = seq.lidar
    return {
        "name": name,
        "dataset": seq.dataset,
        "twin_of": getattr(getattr(seq, "spec", None), "twin_of", ""),
        "sensor": lidar.model,
        "rows": lidar.rows,
        "columns": lidar.columns,
        "rate_hz": lidar.rate_hz,
        "range_m": [lidar.min_range, lidar.max_range],
        "imu": seq.imu_noise.grade,
        "imu_rate_hz": seq.imu_noise.rate_hz,
        "scans": seq.scan_count(),
        "seconds": seq.scan_count() / lidar.rate_hz,
        "available": True,
    }


@datasets_app.command("list")
def list_(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")) -> None:
    """List every catalogue sequence."""
    rows = [describe(n) for n in sequence_names()]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    table = Table(title="lo-bench sequences")
    for col in ("name", "twin of", "sensor", "rows x cols", "scans", "seconds", "imu"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["name"], r["twin_of"], r["sensor"], f"{r['rows']} x {r['columns']}",
                      str(r["scans"]), f"{r['seconds']:.0f}", r["imu"])
    Console().print(table)
