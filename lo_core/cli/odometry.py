"""``lobench odometry``: run a registered pipeline over a sequence, write its trajectory."""

from __future__ import annotations

from pathlib import Path

import typer
import yaml
from pydantic import BaseModel, ValidationError

from lo_core.cli import app, echo_json, fail, scan_progress
from lo_core.presets import merged, preset_names
from lo_core.registry import PipelineEntry, UnknownPipelineError, get_pipeline
from lo_core.run import NeedsGroundTruth, RunSpec, check_oracles, compute_run
from lo_core.sequence import Sequence
from lo_core.simulator.sensors import LIDARS
from lo_core.source_resolver import open_source, source_errors


def open_checked(source: str, **options) -> Sequence:
    """The sequence SOURCE names, its ground truth read (if it has one) so a bad file fails now."""
    try:
        sequence = open_source(source, **options)
        if sequence.has_ground_truth:
            sequence.ground_truth()
    except source_errors() as e:
        fail(str(e))
    return sequence


def load_config(entry: PipelineEntry, config_file: Path | None, assignments: list[str],
                preset: str | None = None) -> BaseModel:
    """``entry``'s configuration: ``--preset``, then ``--config`` over it field by field, then every ``--set``."""
    base = {}
    if preset is not None:
        if preset not in entry.preset_names():
            fail(f"--preset: {entry.name}'s presets are {', '.join(entry.preset_names()) or 'none'}, not {preset!r}")
        base = entry.load_preset(preset)
    if config_file is not None:
        try:
            loaded = yaml.safe_load(config_file.read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            fail(f"{config_file}: {e}")
        if not isinstance(loaded, dict):
            fail(f"{config_file}: must hold a mapping of configuration sections")
        base = merged(base, loaded)
    overrides = {}
    for item in assignments:
        key, sep, value = item.partition("=")
        if not sep or not key:
            fail(f"--set {item!r}: expected key=value, e.g. registration.epsilon=0.1")
        overrides[key.strip()] = yaml.safe_load(value)
    try:
        return entry.config(base, overrides)
    except ValidationError as e:
        first = e.errors()[0]
        fail(f"{entry.name} configuration field {'.'.join(str(p) for p in first['loc'])}: {first['msg']}")
    except ValueError as e:
        fail(str(e))


@app.command()
def odometry(
    source: str = typer.Argument(..., help="Catalogue name (e.g. synthetic/campus_atv_os1_128), a ROS bag "
                                 "(.bag, .mcap, .db3, ROS 2 bag directory), a folder of scans or a lobench folder."),
    out: Path = typer.Option(..., "--out", help="Trajectory file to write (evalio CSV)."),
    pipeline: str = typer.Option("lo_core", help="A registered pipeline (lobench pipelines list): lo_core, "
                                 "kiss_icp, evalio/loam ..."),
    preset: str = typer.Option(None, "--preset", help=f"A named lo_core configuration: {', '.join(preset_names())}; "
                               "'odometry' and 'odometry_imu' read no ground truth."),
    config: Path = typer.Option(None, "--config", help="YAML/JSON file with a (partial) configuration of the "
                                "pipeline (over --preset)."),
    set_: list[str] = typer.Option([], "--set", help="Override a field of the pipeline's configuration: key=value "
                                   "(repeatable), e.g. registration.epsilon=0.1, or deskew=true for kiss_icp."),
    scans: int = typer.Option(None, "--scans", min=1, help="Only the first N scans."),
    threads: int = typer.Option(1, "--threads", min=1, help="Threads for the pipeline."),
    as_json: bool = typer.Option(False, "--json", help="Print timing and metrics as JSON."),
    lidar_topic: str = typer.Option(None, "--lidar-topic", help="Bag: the PointCloud2 topic (needed if several)."),
    imu_topic: str = typer.Option(None, "--imu-topic", help="Bag: the Imu topic (needed if several)."),
    gt: Path = typer.Option(None, "--gt", help="Bag: ground-truth trajectory (evalio CSV, TUM, KITTI); "
                            "folder of scans: its poses file. Default: ground_truth.csv beside the bag."),
    imu_t_lidar: str = typer.Option(None, "--imu-T-lidar", help="Bag or folder of scans: extrinsic as 16 numbers "
                                    "(4x4 row-major) or 'x,y,z,qx,qy,qz,qw'. A bag's /tf_static takes precedence."),
    stamp_at: str = typer.Option(None, "--stamp-at", help="Bag or folder of scans: cloud stamps mark the 'start' "
                                 "(default) or 'end' of the sweep."),
    lidar_rows: int = typer.Option(None, "--lidar-rows", min=1, max=1024, help="Bag or folder of scans without a "
                                   "ring field: the number of beams (rings then come from elevation angles)."),
    sensor: str = typer.Option(None, "--sensor", help="Bag or folder of scans: the sensor's rows, columns, ranges "
                               f"and rate from a preset: {', '.join(sorted(LIDARS))}."),
) -> None:
    """Estimate a trajectory and write it in the ground truth's body frame at scan stamps
    (without ground truth: in the first scan's IMU frame, metrics skipped)."""
    try:
        entry = get_pipeline(pipeline)
    except UnknownPipelineError as e:
        fail(f"--pipeline: {e}")
    if stamp_at not in (None, "start", "end"):
        fail(f"--stamp-at must be 'start' or 'end', not {stamp_at!r}")
    cfg = load_config(entry, config, set_, preset)
    sequence = open_checked(source, lidar_topic=lidar_topic, imu_topic=imu_topic, ground_truth=gt,
                            imu_T_lidar=imu_t_lidar, stamp_at=stamp_at, lidar_rows=lidar_rows, sensor=sensor)
    spec = RunSpec(pipeline=pipeline, config=cfg, scans=scans, threads=threads)
    try:
        check_oracles(spec, sequence)
    except NeedsGroundTruth as e:
        fail(str(e))
    total = sequence.scan_count() if scans is None else min(scans, sequence.scan_count())
    with scan_progress(f"{pipeline} on {sequence.name}", total, disable=as_json) as advance:
        try:
            run, metrics = compute_run(sequence, spec, out, progress=advance)
        except source_errors() as e:  # a bad scan deep in a recording: the trajectory file is not written
            fail(str(e))
    summary = {"out": str(out), **run.timing(), "failed_scans": run.failed_scans, **(metrics or {})}
    if as_json:
        echo_json(summary)
        return
    if metrics is None:
        accuracy = "no ground truth: metrics skipped"
    elif metrics["rte_windows"] == 0:  # shorter than one window: say so, and give what there is
        accuracy = (f"ATE {metrics['ate_trans_m']:.3f} m / {metrics['ate_rot_deg']:.2f} deg "
                    "(no RTE: the run is shorter than a 10 s window; lobench evaluate --window 1s takes a shorter one)")
    else:
        accuracy = f"RTE@10s {metrics['rte_trans_m']:.3f} m / {metrics['rte_rot_deg']:.2f} deg"
    typer.echo(f"wrote {out}: {len(run.reports)} scans, {run.failed_scans} failed, "
               f"median {summary['scan_median_ms']:.1f} ms/scan, {accuracy}")
