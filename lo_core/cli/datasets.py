"""``lobench datasets``: what the catalogue holds, and whether its data is on this machine."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from lo_core.catalogue import UnknownSequenceError, open_sequence, sequence_names
from lo_core.cli import app, fail

datasets_app = typer.Typer(help="The sequence catalogue: synthetic twins, public datasets, evalio downloads.",
                           no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")


def _describe_opened(name: str) -> dict[str, Any]:
    """A sequence whose opening is cheap (simulated: nothing is rendered; evalio: parameters only)."""
    seq = open_sequence(name)
    lidar = seq.lidar
    # Only the simulator counts scans without reading data; evalio may have to read a whole bag.
    scans = seq.scan_count() if hasattr(seq, "spec") else None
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
        "scans": scans,
        "seconds": None if scans is None else scans / lidar.rate_hz,
        "status": "present",
        "available": True,
        "path": str(getattr(getattr(seq, "_seq", None), "folder", "")) or "(simulated)",
        "missing": [],
    }


def describe(name: str) -> dict[str, Any]:
    """One ``datasets list`` row; public-dataset rows only stat files, they never open them."""
    from lo_core.datasets import UnknownPublicSequence, describe as describe_public

    try:
        row = describe_public(name)
    except UnknownPublicSequence:
        return _describe_opened(name)
    row.update(twin_of="", scans=None, seconds=None, available=row["status"] == "present")
    return row


def _status_text(row: dict[str, Any]) -> str:
    if row["status"] == "present":
        return "[green]present[/green]"
    return f"[red]missing {len(row['missing'])} of {len(row['files'])} files[/red]"


@datasets_app.command("list")
def list_(
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
    dataset: str | None = typer.Option(None, "--dataset", help="Only this dataset's sequences, each one with "
                                       "where it was looked for, e.g. hilti_2022."),
) -> None:
    """List what can run first (the twins, the held-out worlds, what is downloaded), then what is not on
    this machine: one line per dataset, or per sequence with ``--dataset``."""
    rows = [describe(n) for n in sequence_names()]
    if dataset is not None:
        known = sorted({r["dataset"] for r in rows})
        rows = [r for r in rows if r["dataset"] == dataset]
        if not rows:
            fail(f"no sequences of dataset {dataset!r}; datasets: {', '.join(known)}")
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich import box
    from rich.console import Console
    from rich.table import Table

    console = Console()
    # downloaded recordings first, then the twins a first try runs on, then the rest
    first = {"synthetic_short": 1, "synthetic": 2}
    ready = sorted((r for r in rows if r["status"] == "present"),
                   key=lambda r: (0 if r["path"] != "(simulated)" else first.get(r["dataset"], 3), r["name"]))
    absent = [r for r in rows if r["status"] != "present"]
    console.print(f"[bold]lo-bench sequences[/bold]: {len(ready)} ready to run, {len(absent)} not on this machine")
    if ready:
        table = Table(box=box.SIMPLE_HEAD, pad_edge=False, title="ready to run", title_justify="left")
        table.add_column("name", no_wrap=True)
        table.add_column("sensor", no_wrap=True)
        table.add_column("beams", justify="right")
        table.add_column("secs", justify="right")
        for r in ready:
            seconds = "" if r["seconds"] is None else f"{r['seconds']:.0f}"
            table.add_row(r["name"], r["sensor"], str(r["rows"]), seconds)
        console.print(table)
    if absent and dataset is None:
        table = Table(box=box.SIMPLE_HEAD, pad_edge=False, title="not on this machine (--dataset NAME: each "
                      "sequence and its files)", title_justify="left")
        table.add_column("dataset", no_wrap=True)
        table.add_column("seqs", justify="right")
        table.add_column("looked in", overflow="fold")
        by_dataset: dict[str, list[dict[str, Any]]] = {}
        for r in absent:
            by_dataset.setdefault(r["dataset"], []).append(r)
        for name, group in by_dataset.items():
            places = sorted({str(Path(p).parent) for r in group for p in r["looked_at"]})
            table.add_row(name, str(len(group)), ", ".join(places))
        console.print(table)
    elif absent:
        table = Table(box=box.SIMPLE_HEAD, pad_edge=False, title="not on this machine", title_justify="left")
        table.add_column("name", no_wrap=True)
        table.add_column("status")
        table.add_column("looked in", overflow="fold")
        for r in absent:
            table.add_row(r["name"], _status_text(r), r["path"])
        console.print(table)


def _check_any(name: str) -> dict[str, Any]:
    """Open a non-public sequence and read what a run would: ground truth, IMU, a first scan."""
    seq = open_sequence(name)
    ground_truth = seq.ground_truth()
    first = next(iter(seq.scans(1)), None)
    if first is None:
        raise ValueError(f"{name}: sequence yields no scans")
    return {
        "name": name,
        "ground_truth": {"poses": len(ground_truth)},
        "imu_samples": len(seq.imu()),
        "first_scan": {"stamp_s": first.stamp_s, "points": len(first)},
    }


@datasets_app.command("check")
def check(
    name: str = typer.Argument(..., help="Catalogue name, e.g. hilti_2022/basement_2."),
    as_json: bool = typer.Option(False, "--json", help="Print the report as JSON."),
) -> None:
    """Validate one sequence: files present, topics and message counts, ground truth parses, a scan decodes."""
    from lo_core.datasets import UnknownPublicSequence, check as check_public

    try:
        try:
            report = check_public(name)
        except UnknownPublicSequence:
            if name not in sequence_names():
                raise UnknownSequenceError(name, sequence_names()) from None
            report = _check_any(name)
    except (LookupError, OSError, ValueError) as error:
        fail(str(error))
    if as_json:
        typer.echo(json.dumps(report, indent=2))
        return
    typer.echo(f"{name}: ok")
    if "path" in report:
        typer.echo(f"  files in {report['path']} ({report['root']})")
    for topic, count in report.get("topics", {}).items():
        typer.echo(f"  {topic}: {count} messages")
    gt = report["ground_truth"]
    span = f", {gt['start_s']:.3f}-{gt['end_s']:.3f} s" if "start_s" in gt else ""
    typer.echo(f"  ground truth: {gt['poses']} poses{span}")
    first = report["first_scan"]
    typer.echo(f"  first scan: {first['points']} points at {first['stamp_s']:.3f} s")
