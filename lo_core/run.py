"""One odometry run, start to finish: the job the CLI, the local runner and the
workers all call, so a result means the same thing wherever it was computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from lo_core import __version__
from lo_core.config import PipelineConfig
from lo_core.metrics import evaluate
from lo_core.odometry import OdometryRun, run_odometry
from lo_core.sequence import Sequence
from lo_core.trajectory_files import experiment_header, write_trajectory

PIPELINES = ("lo_core", "kiss_icp")


@dataclass(frozen=True)
class RunSpec:
    pipeline: str = "lo_core"
    config: PipelineConfig = PipelineConfig()
    scans: int | None = None
    threads: int = 1
    kiss_deskew: bool = False

    def __post_init__(self) -> None:
        if self.pipeline not in PIPELINES:
            raise ValueError(f"pipeline must be one of {', '.join(PIPELINES)}, not {self.pipeline!r}")

    def params(self) -> dict:
        if self.pipeline == "kiss_icp":
            return {"deskew": self.kiss_deskew, "threads": self.threads}
        return self.config.model_dump(mode="json")


class NeedsGroundTruth(ValueError):
    """A configuration reads ground truth (an oracle) on a sequence that has none."""


def check_oracles(spec: RunSpec, sequence: Sequence) -> None:
    """Refuse, before any work, a configuration whose oracles need the ground truth ``sequence`` lacks."""
    if spec.pipeline != "lo_core" or sequence.has_ground_truth:
        return
    fields = spec.config.oracle_fields()
    if fields:
        raise NeedsGroundTruth(
            f"{sequence.name} has no ground truth, but the configuration reads it: {'; '.join(fields)}. "
            "Run without oracles, e.g. with the preset 'odometry' (constant velocity from the estimate), "
            "or give a ground-truth file"
        )


def create_pipeline(spec: RunSpec, sequence: Sequence):
    if spec.pipeline == "kiss_icp":
        from lo_core.kiss_icp_baseline import KissIcpPipeline

        return KissIcpPipeline(sequence.lidar, deskew=spec.kiss_deskew, threads=spec.threads)
    import numba

    from lo_core.pipeline import LidarOdometry

    numba.set_num_threads(max(1, min(spec.threads, numba.config.NUMBA_NUM_THREADS)))
    return LidarOdometry(spec.config, sequence)


def trajectory_header(sequence: Sequence, spec: RunSpec, pipeline, run: OdometryRun) -> dict:
    failures = [{"stamp_ns": r.stamp_ns, "reason": r.reason} for r in run.reports if not r.ok]
    timing = run.timing()
    return experiment_header(
        name=f"{spec.pipeline}-{sequence.name}",
        sequence=sequence.name,
        sequence_length=len(run.reports),
        pipeline=spec.pipeline,
        pipeline_version=getattr(pipeline, "version", __version__),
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
        },
    )


def run_and_write(
    sequence: Sequence,
    spec: RunSpec,
    out: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[OdometryRun, dict]:
    """Run the pipeline, write the trajectory file (if ``out``), and return the run and its metrics
    (None for a sequence without ground truth)."""
    check_oracles(spec, sequence)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)  # fail before hours of work, not after
    pipeline = create_pipeline(spec, sequence)
    run = run_odometry(sequence, pipeline, limit=spec.scans, progress=progress, should_stop=should_stop)
    run.trajectory.metadata = trajectory_header(sequence, spec, pipeline, run)
    if out is not None:
        write_trajectory(run.trajectory, Path(out), format="evalio")
    metrics = evaluate(run.trajectory, sequence.ground_truth(), window="10s") if sequence.has_ground_truth else None
    return run, metrics
