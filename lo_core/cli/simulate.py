"""``lobench simulate``: write a catalogue sequence to a lo-bench folder or a ROS bag."""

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
    format_: str = typer.Option("folder", "--format", help="'folder' (lo-bench folder) or 'bag' (ROS bag)."),
    storage: str = typer.Option("sqlite3", "--storage", help="Bag storage: 'sqlite3' or 'mcap' (ROS 2), 'ros1'."),
) -> None:
    """Write a sequence's scans, IMU and ground truth to a lo-bench folder or a ROS bag.

    The folder format is documented in lo_core/sources/lobench_folder.py. A bag
    (``--format bag``) holds PointCloud2 in the Ouster driver's layout on
    /os_cloud_node/points, Imu on /os_cloud_node/imu and /tf_static; OUT is the
    ROS 2 bag directory (for ros1: OUT/recording.bag). Either way ground truth
    is OUT/ground_truth.csv, an evalio trajectory CSV.
    """
    from lo_core.sources.lobench_folder import write_folder
    from lo_core.sources.bag_writer import STORAGES, write_bag

    if format_ not in ("folder", "bag"):
        fail(f"--format must be 'folder' or 'bag', not {format_!r}")
    if storage not in STORAGES:
        fail(f"--storage must be one of {', '.join(STORAGES)}, not {storage!r}")
    try:
        seq = open_sequence(name)
    except UnknownSequenceError as e:
        fail(str(e))
    limit = None if seconds is None else int(round(seconds * seq.lidar.rate_hz))
    total = seq.scan_count() if limit is None else min(limit, seq.scan_count())
    with scan_progress(f"simulating {name}", total) as advance:
        try:
            if format_ == "bag":
                write_bag(seq, out, limit=limit, storage=storage, progress=advance, replace=force)
            else:
                write_folder(seq, out, limit=limit, progress=advance, replace=force)
        except FileExistsError as e:
            fail(str(e))
    what = f"a {'ROS 1' if storage == 'ros1' else f'ROS 2 ({storage})'} bag" if format_ == "bag" else "a lo-bench folder"
    typer.echo(f"wrote {total} scans of {name} to {out} as {what}")
