"""``lobench odometry``: both pipelines, the trajectory header, and bad input."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import rendered
from lo_core.cli import app
from lo_core.config import PipelineConfig
from lo_core.kiss_icp_baseline import KissIcpPipeline
from lo_core.metrics import evaluate
from lo_core.odometry import run_odometry
from lo_core.pipeline import LidarOdometry
from lo_core.trajectory_files import read_trajectory

runner = CliRunner()
SHORT = "synthetic_short/indoor_handheld_xt32"


def test_cli_writes_the_same_trajectory_as_the_library(tmp_path):
    out = tmp_path / "run" / "traj.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "6", "--set", "dewarp.method=imu",
                                 "--set", "features.types=[planar]"])
    assert result.exit_code == 0, result.output
    traj = read_trajectory(out)
    seq = rendered(SHORT, 110)
    cfg = PipelineConfig.from_overrides(overrides={"dewarp.method": "imu", "features.types": ["planar"]})
    direct = run_odometry(seq, LidarOdometry(cfg, seq), limit=6).trajectory
    np.testing.assert_array_equal(traj.stamps_ns, direct.stamps_ns)
    np.testing.assert_allclose(traj.poses, direct.poses, atol=1e-9)
    header = traj.metadata
    assert header["type"] == "experiment" and header["status"] == "complete"
    assert header["pipeline"] == "lo_core" and header["sequence_length"] == 6
    params = header["pipeline_params"]
    assert params["dewarp"]["method"] == "imu" and params["features"]["types"] == ["planar"]
    lobench = params["lobench"]
    assert {"version", "scan_median_ms", "scan_p95_ms", "failed_scans", "sequence_digest"} <= set(lobench)
    assert header["total_elapsed"] > 0 and 0 < lobench["scan_median_ms"] <= lobench["scan_p95_ms"]


def test_kiss_icp_baseline_runs_on_the_same_sequence(tmp_path):
    seq = rendered(SHORT, 110)
    run = run_odometry(seq, KissIcpPipeline(seq.lidar, deskew=False, threads=1), limit=20)
    assert run.failed_scans == 0 and len(run.trajectory) == 20
    metrics = evaluate(run.trajectory, seq.ground_truth(), window="1")
    assert metrics["matched_poses"] == 20
    assert metrics["rte_trans_m"] < 0.2  # it tracks (scan-to-map, 12 cm steps)
    deskewed = KissIcpPipeline(seq.lidar, deskew=True, threads=1)
    assert deskewed.pose_offset_s == pytest.approx(seq.lidar.sweep_seconds)


def test_console_script_runs_kiss_icp_and_prints_json(tmp_path):
    out = tmp_path / "kiss.csv"
    done = subprocess.run(["lobench", "odometry", SHORT, "--pipeline", "kiss_icp", "--scans", "5", "--out", str(out),
                           "--json"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["failed_scans"] == 0 and summary["matched_poses"] == 5
    assert read_trajectory(out).metadata["pipeline"] == "kiss_icp"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "registration.epsilon=2"], "registration.epsilon"),
        (["--set", "registration.nope=1"], "registration.nope"),
        (["--set", "nonsense"], "expected key=value"),
        (["--pipeline", "loam"], "--pipeline must be one of"),
    ],
)
def test_bad_options_name_the_field_and_write_nothing(tmp_path, args, message):
    out = tmp_path / "traj.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "2", *args])
    assert result.exit_code == 2
    assert message in result.output
    assert not out.exists()


def test_unknown_sequence_lists_known_ones(tmp_path):
    result = runner.invoke(app, ["odometry", "synthetic/nope", "--out", str(tmp_path / "t.csv")])
    assert result.exit_code == 2 and "synthetic/campus_handheld_os1_64" in result.output


def test_config_file_is_read(tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("registration:\n  planar_residual: plane_to_plane\nfeatures:\n  types: [planar]\n")
    out = tmp_path / "t.csv"
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(out), "--scans", "3", "--config", str(cfg)])
    assert result.exit_code == 0, result.output
    assert read_trajectory(out).metadata["pipeline_params"]["registration"]["planar_residual"] == "plane_to_plane"
    cfg.write_text("registration: [1, 2]\n")
    result = runner.invoke(app, ["odometry", SHORT, "--out", str(tmp_path / "u.csv"), "--config", str(cfg)])
    assert result.exit_code == 2 and "registration" in result.output
