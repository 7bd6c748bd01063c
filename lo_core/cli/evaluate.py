"""``lobench evaluate``: ATE and windowed RTE of a trajectory file against ground truth."""

from __future__ import annotations

import math
from enum import Enum
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from lo_core.cli import app, echo_json, fail
from lo_core.metrics import evaluate as evaluate_trajectories
from lo_core.metrics import parse_window
from lo_core.trajectory_files import TrajectoryFileError, read_trajectory
from lo_core.types import Trajectory


class Align(str, Enum):
    first = "first"
    umeyama = "umeyama"
    none = "none"


class Summary(str, Enum):
    rmse = "rmse"
    mean = "mean"
    median = "median"


class FileFormat(str, Enum):
    auto = "auto"
    evalio = "evalio"
    tum = "tum"
    kitti = "kitti"


@app.command()
def evaluate(
    trajectory: Path = typer.Argument(..., help="Estimated trajectory (evalio CSV, TUM or KITTI)."),
    gt: str = typer.Option(..., "--gt", help="Ground-truth trajectory file, or a catalogue name "
                           "(e.g. synthetic/campus_atv_os1_128) whose ground truth to use."),
    window: str = typer.Option(
        "10s", help="RTE window: 10s (seconds), 30m (metres of ground-truth path), 100 (scans)."
    ),
    align: Align = typer.Option(Align.first, help="How the estimate is aligned for ATE."),
    summary: Summary = typer.Option(Summary.rmse, help="How per-pose errors are summarised."),
    tolerance: float = typer.Option(0.05, help="Largest stamp gap (s) for a pose match."),
    format: FileFormat = typer.Option(FileFormat.auto, "--format", help="Format of TRAJECTORY."),
    gt_format: FileFormat = typer.Option(FileFormat.auto, "--gt-format", help="Format of --gt."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as one JSON object."),
) -> None:
    """Compute ATE and windowed RTE of TRAJECTORY against --gt."""
    try:
        parsed_window = parse_window(window)
    except ValueError as error:
        fail(str(error))
    estimate = _read(trajectory, format)
    ground_truth = _ground_truth(gt, gt_format)
    try:
        result = evaluate_trajectories(
            estimate, ground_truth, parsed_window, tolerance, align.value, summary.value
        )
    except ValueError as error:
        fail(str(error))
    if as_json:
        echo_json(result)
    else:
        _print_table(result, trajectory, Path(gt).name if Path(gt).exists() else gt)


def _ground_truth(gt: str, file_format: FileFormat) -> Trajectory:
    """The file ``gt``; where there is none, the ground truth of the catalogue sequence of that name."""
    if Path(gt).exists():
        return _read(Path(gt), file_format)
    from lo_core.catalogue import UnknownSequenceError, open_sequence

    try:
        sequence = open_sequence(gt)
    except UnknownSequenceError:
        fail(f"--gt {gt}: no such file, and no catalogue sequence of that name (lobench datasets list)")
    if not sequence.has_ground_truth:
        fail(f"--gt {gt}: the sequence has no ground truth")
    return sequence.ground_truth()


def _window_text(label: str) -> str:
    """``10s`` and ``30m`` read as they are; a bare number of scans says so."""
    return f"{label} scans" if parse_window(label).kind == "scans" else label


def _read(path: Path, file_format: FileFormat) -> Trajectory:
    try:
        return read_trajectory(path, file_format.value)
    except TrajectoryFileError as error:
        fail(str(error))
    except OSError as error:
        fail(f"{path}: {error.strerror or error}")


def _print_table(result: dict, trajectory: Path, gt_name: str) -> None:
    table = Table(title=f"{trajectory.name} vs {gt_name} ({result['summary']})")
    table.add_column("metric")
    table.add_column("translation (m)", justify="right")
    table.add_column("rotation (deg)", justify="right")
    table.add_row(
        f"ATE (align {result['align']})",
        _number(result["ate_trans_m"]),
        _number(result["ate_rot_deg"]),
    )
    table.add_row(
        f"RTE ({_window_text(result['window'])}, {result['rte_windows']} windows)",
        _number(result["rte_trans_m"]),
        _number(result["rte_rot_deg"]),
    )
    console = Console()
    console.print(table)
    console.print(
        f"matched {result['matched_poses']} poses within {result['tolerance_s']} s; "
        f"unmatched: {result['unmatched_estimate']} estimate, "
        f"{result['unmatched_ground_truth']} ground truth"
    )


def _number(value: float) -> str:
    return "n/a" if math.isnan(value) else f"{value:.4f}"
