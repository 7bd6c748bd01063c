"""``lobench odometry``: run lo_core or kiss-icp over a sequence, write its trajectory."""

from __future__ import annotations

from pathlib import Path

import typer
import yaml
from pydantic import ValidationError

from lo_core.catalogue import UnknownSequenceError, open_sequence
from lo_core.cli import app, echo_json, fail, scan_progress
from lo_core.config import PipelineConfig
from lo_core.run import PIPELINES, RunSpec, run_and_write
from lo_core.sequence import Sequence


def open_source(source: str) -> Sequence:
    """A catalogue name, or a folder written by ``lobench simulate``."""
    path = Path(source)
    if path.is_dir():
        from lo_core.sources.lobench_folder import FolderFormatError, FolderSequence

        try:
            return FolderSequence(path)
        except FolderFormatError as e:
            fail(str(e))
    try:
        return open_sequence(source)
    except UnknownSequenceError as e:
        fail(str(e))


def load_config(config_file: Path | None, assignments: list[str]) -> PipelineConfig:
    base = {}
    if config_file is not None:
        try:
            base = yaml.safe_load(config_file.read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            fail(f"{config_file}: {e}")
        if not isinstance(base, dict):
            fail(f"{config_file}: must hold a mapping of configuration sections")
    overrides = {}
    for item in assignments:
        key, sep, value = item.partition("=")
        if not sep or not key:
            fail(f"--set {item!r}: expected key=value, e.g. registration.epsilon=0.1")
        overrides[key.strip()] = yaml.safe_load(value)
    try:
        return PipelineConfig.from_overrides(base, overrides)
    except ValidationError as e:
        first = e.errors()[0]
        fail(f"configuration field {'.'.join(str(p) for p in first['loc'])}: {first['msg']}")
    except ValueError as e:
        fail(str(e))


@app.command()
def odometry(
    source: str = typer.Argument(..., help="Catalogue name (e.g. synthetic/campus_atv_os1_128) or a lobench folder."),
    out: Path = typer.Option(..., "--out", help="Trajectory file to write (evalio CSV)."),
    pipeline: str = typer.Option("lo_core", help=f"One of: {', '.join(PIPELINES)}."),
    config: Path = typer.Option(None, "--config", help="YAML/JSON file with a (partial) lo_core configuration."),
    set_: list[str] = typer.Option([], "--set", help="Override a configuration field: key=value (repeatable)."),
    scans: int = typer.Option(None, "--scans", min=1, help="Only the first N scans."),
    threads: int = typer.Option(1, "--threads", min=1, help="Threads for the pipeline."),
    deskew: bool = typer.Option(False, "--deskew/--no-deskew", help="kiss-icp only: its own deskewing."),
    as_json: bool = typer.Option(False, "--json", help="Print timing and metrics as JSON."),
) -> None:
    """Estimate a trajectory and write it in the ground truth's body frame at scan stamps."""
    if pipeline not in PIPELINES:
        fail(f"--pipeline must be one of {', '.join(PIPELINES)}, not {pipeline!r}")
    cfg = load_config(config, set_)
    sequence = open_source(source)
    spec = RunSpec(pipeline=pipeline, config=cfg, scans=scans, threads=threads, kiss_deskew=deskew)
    total = sequence.scan_count() if scans is None else min(scans, sequence.scan_count())
    with scan_progress(f"{pipeline} on {sequence.name}", total, disable=as_json) as advance:
        run, metrics = run_and_write(sequence, spec, out, progress=advance)
    summary = {"out": str(out), **run.timing(), "failed_scans": run.failed_scans, **metrics}
    if as_json:
        echo_json(summary)
        return
    typer.echo(
        f"wrote {out}: {len(run.reports)} scans, {run.failed_scans} failed, "
        f"median {summary['scan_median_ms']:.1f} ms/scan, RTE@10s {metrics['rte_trans_m']:.3f} m / {metrics['rte_rot_deg']:.2f} deg"
    )
