"""``lobench simulate``: write a catalogue sequence to a folder."""

from __future__ import annotations

from pathlib import Path

import typer

from lo_core.catalogue import UnknownSequenceError, open_sequence
from lo_core.cli import app, fail, scan_progress


@app.command()
def simulate(
    name: str = typer.Argument(..., help="Catalogue name, e.g. synthetic/campus_handheld_os1_64."),
    out: Path = typer.Option(..., "--out", help="Folder to create (must not exist or be empty)."),
    seconds: float = typer.Option(None, "--seconds", min=0.1, help="Only the first S seconds."),
    force: bool = typer.Option(False, "--force", help="Replace the folder if it exists."),
) -> None:
    """Write a sequence's scans, IMU and ground truth to a folder.

    The folder format is documented in lo_core/sources/lobench_folder.py and in
    the README; ground truth is an evalio trajectory CSV.
    """
    from lo_core.sources.lobench_folder import write_folder

    try:
        seq = open_sequence(name)
    except UnknownSequenceError as e:
        fail(str(e))
    limit = None if seconds is None else int(round(seconds * seq.lidar.rate_hz))
    total = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    with scan_progress(f"simulating {name}", total) as advance:
        try:
            write_folder(seq, out, limit=limit, progress=advance, replace=force)
        except FileExistsError as e:
            fail(str(e))
    typer.echo(f"wrote {total} scans of {name} to {out}")
