"""One odometry run, start to finish: the job the CLI, the local runner and the
workers all call, so a result means the same thing wherever it was computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel

from lo_core import __version__
from lo_core.metrics import evaluate
from lo_core.odometry import OdometryResult, Pipeline, estimate_trajectory
from lo_core.registry import SCAN_TIMEOUT_S, PipelineEntry, get_pipeline
from lo_core.sequence import Sequence
from lo_core.trajectory_files import experiment_header, write_trajectory


@dataclass(frozen=True)
class RunSpec:
    """One run of a registered pipeline: its name, its configuration (its defaults if left out)."""

    pipeline: str = "lo_core"
    config: BaseModel | None = None
    scans: int | None = None
    threads: int = 1
    #: seconds a pipeline in a process of its own may take over one scan before its run fails
    scan_timeout_s: float = SCAN_TIMEOUT_S

    def __post_init__(self) -> None:
        entry = get_pipeline(self.pipeline)  # an unknown name fails here, listing the known ones
        if self.config is None:
            object.__setattr__(self, "config", entry.config_model())
        elif not isinstance(self.config, entry.config_model):
            raise TypeError(f"{self.pipeline} takes a {entry.config_model.__name__}, not a {type(self.config).__name__}")

    @property
    def entry(self) -> PipelineEntry:
        return get_pipeline(self.pipeline)

    def params(self) -> dict:
        return self.config.model_dump(mode="json")


class NeedsGroundTruth(ValueError):
    """A configuration reads ground truth (an oracle) on a sequence that has none."""


def check_oracles(spec: RunSpec, sequence: Sequence) -> None:
    """Refuse, before any work, a configuration whose oracles need the ground truth ``sequence`` lacks."""
    if sequence.has_ground_truth:
        return
    fields = spec.entry.oracle_fields(spec.config)
    if fields:
        raise NeedsGroundTruth(
            f"{sequence.name} has no ground truth, but the configuration reads it: {'; '.join(fields)}. "
            "Run without oracles, e.g. with the preset 'odometry' (constant velocity from the estimate), "
            "or give a ground-truth file"
        )


def create_pipeline(spec: RunSpec, sequence: Sequence) -> Pipeline:
    return spec.entry.build(spec.config, sequence, spec.threads, spec.scan_timeout_s)


def trajectory_header(sequence: Sequence, spec: RunSpec, pipeline, run: OdometryResult) -> dict:
    failures = [{"stamp_ns": r.stamp_ns, "reason": r.reason} for r in run.reports if not r.ok]
    timing = run.timing()
    return experiment_header(
        name=f"{spec.pipeline}-{sequence.name}",
        sequence=sequence.name,
        sequence_length=len(run.reports),
        pipeline=spec.pipeline,
        pipeline_version=pipeline.version,
        params=spec.params(),
        status="complete",
        total_elapsed=timing["total_seconds"],
        max_elapsed=timing["scan_max_ms"] / 1000.0,
        extras={
            "lobench_version": __version__,
            "sequence_digest": sequence.digest(),
            "source_notes": sequence.source_notes(),
            "scan_median_ms": timing["scan_median_ms"],
            "scan_p95_ms": timing["scan_p95_ms"],
            "scans": len(run.reports),
            "failed_scans": len(failures),
            "failures": failures,
            "pose_frame": "world_T_imu (ground-truth body frame)" if sequence.has_ground_truth
            else "first_imu_T_imu (no ground truth: the first scan's IMU frame is the world)",
            "pose_offset_s": pipeline.pose_offset_s,
            "params_as_run": pipeline.params(),  # e.g. kiss-icp's voxel size, derived from the sensor's range
        },
    )


def compute_run(
    sequence: Sequence,
    spec: RunSpec,
    out: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    summary: bool = True,
) -> tuple[OdometryResult, dict | None]:
    """Run the pipeline, write the trajectory file (if ``out``), and return the run and, with ``summary``,
    its ATE and RTE over 10 s (:func:`~lo_core.metrics.evaluate`; None without ground truth). The service
    stores its own set of windows and asks for no summary."""
    check_oracles(spec, sequence)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)  # fail before hours of work, not after
    pipeline = create_pipeline(spec, sequence)
    try:
        run = estimate_trajectory(sequence, pipeline, limit=spec.scans, progress=progress, should_stop=should_stop)
        run.trajectory.metadata = trajectory_header(sequence, spec, pipeline, run)
    finally:
        pipeline.close()
    if out is not None:
        write_trajectory(run.trajectory, Path(out), format="evalio")
    if not summary or not sequence.has_ground_truth:
        return run, None
    return run, evaluate(run.trajectory, sequence.ground_truth(), window="10s")
