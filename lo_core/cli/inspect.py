"""``lobench inspect``: what a bag, a folder of scans or a lo-bench folder holds."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from lo_core.cli import app, fail


@app.command()
def inspect(
    path: Path = typer.Argument(..., help="A ROS bag (.bag, .mcap, .db3, ROS 2 bag directory), a folder of scans "
                                "or a lobench folder."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Summarise a recording: topics, message counts, rates, point fields, per-point time range, rings.

    Only the first messages of each topic are decoded, so it stays quick on long recordings. A bag's
    every message is read once against its index: a damaged bag is named as such, with exit code 1.
    """
    from lo_core.source_resolver import source_errors, summarise_source

    try:
        summary = summarise_source(path)
    except source_errors() as e:
        fail(str(e))
    if as_json:
        typer.echo(json.dumps(summary, default=str))
    elif summary.get("kind", "").endswith("bag"):
        _print_bag(summary)
    else:
        _print_mapping(summary)
    if summary.get("damaged"):
        for problem in summary["damaged"]:
            typer.echo(f"damaged: {problem}", err=True)
        raise typer.Exit(1)


def _print_bag(summary: dict) -> None:
    storage = f" ({', '.join(summary['storage'])})" if summary.get("storage") else ""
    typer.echo(f"{summary['kind']}{storage}: {', '.join(summary['paths'])}")
    typer.echo(f"  {summary['messages']} messages over {summary['duration_s']:.2f} s")
    width = max((len(t["topic"]) for t in summary["topics"]), default=5)
    type_width = max((len(t["type"] or "?") for t in summary["topics"]), default=4)
    typer.echo(f"  {'topic':<{width}}  {'type':<{type_width}}  {'messages':>8}  {'rate':>9}")
    for t in summary["topics"]:
        rate = f"{t['rate_hz']:.2f} Hz" if t["rate_hz"] else "-"
        typer.echo(f"  {t['topic']:<{width}}  {t['type'] or '?':<{type_width}}  {t['messages']:>8}  {rate:>9}")
    for t in summary["topics"]:
        cloud = t.get("cloud")
        if not cloud:
            continue
        layout = "organised" if cloud.get("organised") else "unorganised"
        typer.echo(f"{t['topic']}: {cloud['height']} x {cloud['width']} {layout}"
                   + (f", point_step {cloud['point_step']}, frame {cloud['frame_id']}" if "point_step" in cloud else ""))
        fields = ", ".join(f"{f['name']} {f['datatype']}" + (f"[{f['count']}]" if f["count"] > 1 else "") + f" @{f['offset']}"
                           for f in cloud["fields"])
        typer.echo(f"  fields: {fields}")
        if "error" in cloud:
            typer.echo(f"  unreadable: {cloud['error']}")
            continue
        typer.echo(f"  points per message: {', '.join(map(str, cloud['points_per_message']))} (first messages)")
        if cloud.get("time_field"):
            span = cloud.get("time_range_s")
            where = f", {span[0]:.6f} .. {span[1]:.6f} s" if span else ""
            typer.echo(f"  per-point time: {cloud.get('time', cloud['time_field'])}{where}")
        else:
            typer.echo("  per-point time: none (derived from azimuth when read)")
        if "rings" in cloud:
            typer.echo(f"  rings: {cloud['rings']} ({cloud['ring_field'] or 'rows of the organised cloud'}, "
                       f"{cloud['ring_range'][0]}..{cloud['ring_range'][1]})")
        else:
            typer.echo("  rings: none (recovered from elevation when read)")


def _print_mapping(summary: dict, indent: int = 0) -> None:
    pad = "  " * indent
    for key, value in summary.items():
        if isinstance(value, dict):
            typer.echo(f"{pad}{key}:")
            _print_mapping(value, indent + 1)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            typer.echo(f"{pad}{key}:")
            for item in value:
                typer.echo(f"{pad}  - " + ", ".join(f"{k}: {v}" for k, v in item.items()))
        else:
            typer.echo(f"{pad}{key}: {value}")
